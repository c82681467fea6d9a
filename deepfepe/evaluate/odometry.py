"""Trajectory evaluation: Umeyama Sim(3) alignment and the KITTI odometry metric.

The segment metric follows the KITTI odometry devkit (``evaluate_odometry.cpp``):

* ground-truth path distances ``dist[k]`` are the cumulative lengths of the
  straight lines between consecutive camera positions;
* every ``step``-th frame ``i`` (0, 10, 20, ...) starts segments; for each
  length ``L`` the segment ends at the first frame ``j`` with
  ``dist[j] > dist[i] + L`` (strictly greater, so a segment always covers a
  little more than ``L`` of path); lengths with no such frame are skipped;
* pose error ``E = inv(inv(est_i) est_j) @ (inv(gt_i) gt_j)`` (the devkit's
  order; its inverse ``inv(inv(gt_i) gt_j) @ (inv(est_i) est_j)`` has the
  same rotation angle and translation norm, so the numbers are identical);
* ``r_err = arccos(clip((trace(R_E) - 1) / 2, -1, 1)) / L`` [rad/m] and
  ``t_err = |t_E| / L`` [1/m];
* the reported sequence figures are plain means over all segments (every
  length pooled), ``t_err * 100`` [%] and ``r_err * 180/pi * 100`` [deg/100 m].

All poses are camera-to-world ``T_w_c`` (see `deepfepe.sequences.kitti_poses`).
The devkit works in float32; this module uses float64 throughout.
"""

from __future__ import annotations

from typing import Any, NamedTuple, Sequence

import numpy as np

from deepfepe.geometry.alignment import _apply_sim3, _as_poses, align_trajectory, umeyama_alignment
from deepfepe.sequences.kitti_poses import PathLike, chain_relative_poses, read_kitti_poses

__all__ = [
    "KITTI_LENGTHS",
    "SegmentError",
    "umeyama_alignment",
    "align_trajectory",
    "trajectory_distances",
    "kitti_segment_errors",
    "kitti_metric",
    "vo_trajectory",
    "kitti_metric_files",
]

#: Segment lengths [m] of the KITTI odometry benchmark.
KITTI_LENGTHS: tuple[float, ...] = (100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0, 800.0)


class SegmentError(NamedTuple):
    """Error of one KITTI segment."""

    first_frame: int
    length: float  # nominal segment length L [m]
    r_err: float  # rotation error per metre [rad/m]
    t_err: float  # translation error per metre [m/m]


def trajectory_distances(poses: np.ndarray) -> np.ndarray:
    """Cumulative path length along a trajectory.

    Args:
        poses: ``(N, 4, 4)`` camera-to-world poses.

    Returns:
        ``(N,)`` distances, ``dist[0] = 0`` and
        ``dist[k] = dist[k-1] + |p_k - p_{k-1}|``.
    """
    T = _as_poses(poses, "poses")
    steps = np.linalg.norm(np.diff(T[:, :3, 3], axis=0), axis=1)
    return np.concatenate([[0.0], np.cumsum(steps)])


def _rotation_angle(R: np.ndarray) -> float:
    # The devkit's formula, clipped because rounding can push it outside [-1, 1].
    c = 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0)
    return float(np.arccos(min(max(c, -1.0), 1.0)))


def _check_lengths_step(lengths: Sequence[float], step: int) -> tuple[float, ...]:
    lens = tuple(float(L) for L in lengths)
    if not lens:
        raise ValueError("lengths must not be empty")
    if not all(np.isfinite(L) and L > 0 for L in lens):
        raise ValueError(f"lengths must be positive and finite, got {lens}")
    if int(step) != step or step < 1:
        raise ValueError(f"step must be a positive integer, got {step}")
    return lens


def kitti_segment_errors(
    gt: np.ndarray,
    est: np.ndarray,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
) -> list[SegmentError]:
    """Per-segment errors exactly as the KITTI odometry devkit computes them.

    Args:
        gt: ``(N, 4, 4)`` ground-truth camera-to-world poses.
        est: ``(N, 4, 4)`` estimated poses (already aligned if desired).
        lengths: segment lengths L [m].
        step: first frames are ``0, step, 2*step, ...``.

    Returns:
        Records ordered by first frame, then by the order of ``lengths``;
        segments that would run past the last frame are omitted.
    """
    gt = _as_poses(gt, "gt")
    est = _as_poses(est, "est")
    if gt.shape != est.shape:
        raise ValueError(f"gt and est must have the same shape, got {gt.shape} and {est.shape}")
    lens = _check_lengths_step(lengths, step)

    dist = trajectory_distances(gt)
    inv_gt = np.linalg.inv(gt)  # general inverse, as the devkit does
    inv_est = np.linalg.inv(est)
    n = gt.shape[0]
    out: list[SegmentError] = []
    for i in range(0, n, int(step)):
        for L in lens:
            # dist is non-decreasing, so this is the devkit's linear search for
            # the first j >= i with dist[j] > dist[i] + L.
            j = int(np.searchsorted(dist, dist[i] + L, side="right"))
            if j >= n:
                continue
            delta_gt = inv_gt[i] @ gt[j]
            delta_est = inv_est[i] @ est[j]
            err = np.linalg.inv(delta_est) @ delta_gt
            r = _rotation_angle(err[:3, :3])
            tn = float(np.linalg.norm(err[:3, 3]))
            out.append(SegmentError(first_frame=i, length=L, r_err=r / L, t_err=tn / L))
    return out


def _summarise(errs: Sequence[SegmentError]) -> dict[str, Any]:
    if not errs:
        return {"t_err_percent": float("nan"), "r_err_deg_per_100m": float("nan"), "num_segments": 0}
    t = np.array([e.t_err for e in errs])
    r = np.array([e.r_err for e in errs])
    return {
        "t_err_percent": float(t.mean() * 100.0),
        "r_err_deg_per_100m": float(r.mean() * 180.0 / np.pi * 100.0),
        "num_segments": len(errs),
    }


def kitti_metric(
    gt: np.ndarray,
    est: np.ndarray,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
    align: bool = True,
) -> dict[str, Any]:
    """KITTI odometry translation/rotation error of one sequence.

    Args:
        gt: ``(N, 4, 4)`` ground-truth camera-to-world poses.
        est: ``(N, 4, 4)`` estimated camera-to-world poses.
        lengths: segment lengths L [m].
        step: frame step between segment starts.
        align: first Sim(3)-align ``est`` to ``gt`` (Umeyama on positions).

    Returns:
        ``{"t_err_percent": mean(t_err) * 100,
        "r_err_deg_per_100m": mean(r_err) * 180/pi * 100,
        "num_segments": int,
        "per_length": {L (float): {same three keys}},  # NaN / 0 where no segment
        "align_scale": s or None}``.
        Means are over all segments, every length pooled (devkit convention).

    Raises:
        ValueError: shape mismatch, or no segment fits because the ground-truth
            path does not exceed the smallest length.
    """
    gt = _as_poses(gt, "gt")
    est = _as_poses(est, "est")
    if gt.shape != est.shape:
        raise ValueError(f"gt and est must have the same shape, got {gt.shape} and {est.shape}")
    lens = _check_lengths_step(lengths, step)

    scale = None
    if align:
        s, R, t = umeyama_alignment(est[:, :3, 3], gt[:, :3, 3], with_scale=True)
        scale = s
        est = _apply_sim3(est, s, R, t)

    errs = kitti_segment_errors(gt, est, lens, step)
    if not errs:
        path_len = float(trajectory_distances(gt)[-1])
        raise ValueError(
            f"no KITTI segment fits: ground-truth path length {path_len:.6g} m does not exceed "
            f"the smallest segment length {min(lens):.6g} m"
        )
    result = _summarise(errs)
    result["per_length"] = {L: _summarise([e for e in errs if e.length == L]) for L in lens}
    result["align_scale"] = scale
    return result


def vo_trajectory(R_rel: np.ndarray, t_rel: np.ndarray) -> np.ndarray:
    """Visual-odometry trajectory from frame-to-frame estimates, unit step length.

    Args:
        R_rel: ``(M, 3, 3)`` rotations mapping camera-i to camera-(i+1) coordinates.
        t_rel: ``(M, 3)`` translations, same convention (any positive scale;
            each is normalised to unit length as in the DeepFEPE evaluation).

    Returns:
        ``(M+1, 4, 4)`` camera-to-world poses, identity first.

    Raises:
        ValueError: a zero-norm translation, bad shapes.
    """
    return chain_relative_poses(R_rel, t_rel, unit_translation=True)


def kitti_metric_files(
    gt_path: PathLike,
    est_path: PathLike,
    lengths: Sequence[float] = KITTI_LENGTHS,
    step: int = 10,
    align: bool = True,
) -> dict[str, Any]:
    """`kitti_metric` on two KITTI pose files.

    Raises:
        KittiFormatError: a file is missing or malformed.
        ValueError: the files hold different numbers of poses (both named),
            or no segment fits.
    """
    gt = read_kitti_poses(gt_path)
    est = read_kitti_poses(est_path)
    if gt.shape[0] != est.shape[0]:
        raise ValueError(
            f"pose count mismatch: ground truth {gt_path} has {gt.shape[0]} poses, "
            f"estimate {est_path} has {est.shape[0]}"
        )
    return kitti_metric(gt, est, lengths=lengths, step=step, align=align)
