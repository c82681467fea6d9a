"""Aligning an estimated trajectory to ground truth: Umeyama's least-squares Sim(3) / SE(3) fit of
the camera positions, applied to whole camera-to-world poses (numpy, float64)."""
from __future__ import annotations

import numpy as np


def _as_points(x: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def _as_poses(x: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (4, 4):
        raise ValueError(f"{name} must have shape (N, 4, 4), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains non-finite values")
    return arr


def umeyama_alignment(
    src: np.ndarray, dst: np.ndarray, with_scale: bool = True
) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity (or rigid) transform between point sets (Umeyama 1991).

    Minimises ``sum_k |dst[k] - (s R src[k] + t)|^2`` over ``R`` in SO(3),
    ``t`` and (if ``with_scale``) ``s > 0``; otherwise ``s = 1``.  When the
    best orthogonal matrix would be a reflection the sign of the smallest
    singular direction is flipped, so ``det(R) = +1`` always.

    Args:
        src: ``(N, 3)`` points to be transformed.
        dst: ``(N, 3)`` target points, corresponding row by row.
        with_scale: estimate the scale (Sim(3)) or fix it to 1 (SE(3)).

    Returns:
        ``(s, R, t)``: float scale, ``(3, 3)`` rotation, ``(3,)`` translation.
        For collinear points the rotation about the line is not determined;
        a valid minimiser is returned.

    Raises:
        ValueError: shape mismatch, N < 3, non-finite input, or a degenerate
            set (all ``src`` points, or all ``dst`` points, equal).
    """
    src = _as_points(src, "src")
    dst = _as_points(dst, "dst")
    if src.shape != dst.shape:
        raise ValueError(f"src and dst must have the same shape, got {src.shape} and {dst.shape}")
    n = src.shape[0]
    if n < 3:
        raise ValueError(f"Umeyama alignment needs at least 3 points, got {n}")

    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    xs = src - mu_s
    xd = dst - mu_d
    # Relative threshold so that far-from-origin but spread-out data is accepted.
    for name, pts, centred in (("src", src, xs), ("dst", dst, xd)):
        spread = np.abs(centred).max()
        if spread <= 1e-12 * max(1.0, float(np.abs(pts).max())):
            raise ValueError(f"degenerate alignment: all {name} points are (numerically) equal")

    var_s = float((xs**2).sum()) / n
    cov = xd.T @ xs / n  # Sigma_xy in Umeyama's notation (dst x src)
    U, D, Vt = np.linalg.svd(cov)
    S = np.ones(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0.0:
        S[2] = -1.0  # reflection: flip the least significant direction
    R = (U * S) @ Vt
    s = float((D * S).sum() / var_s) if with_scale else 1.0
    t = mu_d - s * (R @ mu_s)
    return s, R, t


def align_trajectory(est: np.ndarray, gt: np.ndarray, with_scale: bool = True) -> np.ndarray:
    """Sim(3)-align an estimated trajectory to ground truth by its positions.

    ``(s, R, t) = umeyama_alignment(est positions, gt positions)`` and every
    pose becomes ``[R @ R_k | s R @ p_k + t]`` (rotations are rotated, not
    scaled), as in the KITTI evaluation tools' 7-DoF alignment.

    Args:
        est: ``(N, 4, 4)`` estimated camera-to-world poses.
        gt: ``(N, 4, 4)`` ground-truth camera-to-world poses.
        with_scale: Sim(3) if True, SE(3) otherwise.

    Returns:
        ``(N, 4, 4)`` aligned estimate.
    """
    est = _as_poses(est, "est")
    gt = _as_poses(gt, "gt")
    if est.shape != gt.shape:
        raise ValueError(f"est and gt must have the same shape, got {est.shape} and {gt.shape}")
    s, R, t = umeyama_alignment(est[:, :3, 3], gt[:, :3, 3], with_scale=with_scale)
    return _apply_sim3(est, s, R, t)


def _apply_sim3(poses: np.ndarray, s: float, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    out = np.zeros_like(poses)
    out[:, :3, :3] = R @ poses[:, :3, :3]
    out[:, :3, 3] = s * poses[:, :3, 3] @ R.T + t
    out[:, 3, 3] = 1.0
    return out
