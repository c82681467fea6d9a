r"""Rotations, quaternions and pose errors.

Conventions:

* Relative pose ``(R, t)`` maps camera-1 coordinates to camera-2 coordinates,
  :math:`X_2 = R X_1 + t` (as in :mod:`deepfepe.geometry.epipolar`).
* Quaternions are ``(w, x, y, z)`` (scalar first; scipy uses ``(x, y, z, w)``),
  unit norm, canonicalised to ``w >= 0``.
* Angles are returned in **degrees**.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import Tensor

from .errors import GeometryError

__all__ = [
    "rotation_to_quaternion",
    "rotation_angle",
    "rotation_error_deg",
    "translation_error_deg",
    "pose_errors",
]

_RAD2DEG = 180.0 / math.pi


def _check_last(x: Tensor, shape: tuple[int, ...], name: str, func: str) -> None:
    if not isinstance(x, Tensor):
        raise GeometryError(f"{func}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() < len(shape) or tuple(x.shape[-len(shape):]) != shape:
        dims = ", ".join(str(s) for s in shape)
        raise GeometryError(f"{func}: {name} must have shape (..., {dims}), got {tuple(x.shape)}")


def _safe_norm(v: Tensor) -> Tensor:
    """Euclidean norm over the last dim with a zero (not NaN) gradient at v = 0."""
    sq = v.square().sum(-1)
    n = sq.clamp_min(torch.finfo(v.dtype).tiny).sqrt()
    return torch.where(sq > 0, n, torch.zeros_like(n))


def rotation_to_quaternion(R: Tensor) -> Tensor:
    r"""Rotation matrix to unit quaternion ``(w, x, y, z)`` with ``w >= 0``.

    Shepperd's method: of the four algebraically equivalent formulas, the one
    whose pivot :math:`(1 + \mathrm{tr} R,\ 1 + 2R_{ii} - \mathrm{tr} R)` is
    largest is used, so no division by a small number happens (the pivot is
    always >= 1 for a rotation). The result is normalised to unit length and
    multiplied by ``sign(w)``; for an exact 180-degree rotation (``w = 0``) the
    sign is the one of the selected branch (its pivot component positive).
    Differentiable (all branches are evaluated with clamped square roots, so
    no NaN leaks through the unselected ones). ``R`` is assumed orthonormal;
    it is not re-projected.

    Args:
        R: rotation matrices, shape ``(..., 3, 3)``.

    Returns:
        quaternions, shape ``(..., 4)``, ``(w, x, y, z)``.
    """
    _check_last(R, (3, 3), "R", "rotation_to_quaternion")
    r00, r01, r02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    r10, r11, r12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    r20, r21, r22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    tr = r00 + r11 + r22
    tiny = torch.finfo(R.dtype).eps

    def half_sqrt(a: Tensor) -> Tensor:
        return 0.5 * a.clamp_min(tiny).sqrt()

    # Branch 0: w is the pivot.
    w0 = half_sqrt(1.0 + tr)
    q0 = torch.stack([w0, (r21 - r12) / (4 * w0), (r02 - r20) / (4 * w0), (r10 - r01) / (4 * w0)], -1)
    # Branch 1: x is the pivot.
    x1 = half_sqrt(1.0 + r00 - r11 - r22)
    q1 = torch.stack([(r21 - r12) / (4 * x1), x1, (r01 + r10) / (4 * x1), (r02 + r20) / (4 * x1)], -1)
    # Branch 2: y is the pivot.
    y2 = half_sqrt(1.0 - r00 + r11 - r22)
    q2 = torch.stack([(r02 - r20) / (4 * y2), (r01 + r10) / (4 * y2), y2, (r12 + r21) / (4 * y2)], -1)
    # Branch 3: z is the pivot.
    z3 = half_sqrt(1.0 - r00 - r11 + r22)
    q3 = torch.stack([(r10 - r01) / (4 * z3), (r02 + r20) / (4 * z3), (r12 + r21) / (4 * z3), z3], -1)

    branch = torch.stack([tr, r00, r11, r22], -1).argmax(-1)  # (...)
    cands = torch.stack([q0, q1, q2, q3], -2)  # (..., 4 branches, 4)
    idx = branch[..., None, None].expand(*branch.shape, 1, 4)
    q = cands.gather(-2, idx).squeeze(-2)
    q = q / torch.linalg.vector_norm(q, dim=-1, keepdim=True)
    sign = torch.where(q[..., :1] < 0, -torch.ones_like(q[..., :1]), torch.ones_like(q[..., :1]))
    return q * sign


def rotation_angle(R: Tensor) -> Tensor:
    r"""Rotation angle of rotation matrices, in degrees, in ``[0, 180]``.

    :math:`\theta = \operatorname{atan2}\big(\tfrac12 \|\mathrm{vee}(R - R^\top)\|,\
    \tfrac12(\mathrm{tr} R - 1)\big)`, accurate over the whole range (unlike
    ``arccos`` of the trace near 0 and 180 degrees). Differentiable; at the
    identity the gradient is the zero subgradient.

    Args:
        R: rotation matrices, shape ``(..., 3, 3)``.

    Returns:
        angles in degrees, shape ``(...)``.
    """
    _check_last(R, (3, 3), "R", "rotation_angle")
    cos = 0.5 * (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0)
    vee = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1)
    sin = 0.5 * _safe_norm(vee)
    return torch.atan2(sin, cos) * _RAD2DEG


def rotation_error_deg(R_est: Tensor, R_gt: Tensor) -> Tensor:
    r"""Angular distance between rotations, degrees: angle of :math:`R_{est} R_{gt}^\top`.

    Args:
        R_est: estimated rotations, shape ``(..., 3, 3)``.
        R_gt: reference rotations, shape ``(..., 3, 3)`` (broadcastable).

    Returns:
        errors in degrees, shape ``(...)``, in ``[0, 180]``.
    """
    _check_last(R_est, (3, 3), "R_est", "rotation_error_deg")
    _check_last(R_gt, (3, 3), "R_gt", "rotation_error_deg")
    return rotation_angle(R_est @ R_gt.transpose(-1, -2))


def translation_error_deg(t_est: Tensor, t_gt: Tensor) -> Tensor:
    r"""Angle between translation directions, degrees, in ``[0, 180]``.

    :math:`\operatorname{atan2}(\|a \times b\|, a \cdot b)`; scale-invariant but
    **sign-sensitive**: ``t`` and ``-t`` are 180 degrees apart. (Take
    ``min(err, 180 - err)`` yourself if the sign of ``t`` is unobservable.)
    Differentiable.

    Args:
        t_est: estimated translations, shape ``(..., 3)``.
        t_gt: reference translations, shape ``(..., 3)`` (broadcastable).

    Returns:
        angles in degrees, shape ``(...)``.

    Raises:
        GeometryError: (a ``ValueError``) if any vector has zero norm (its
            direction is undefined) or non-finite entries.
    """
    func = "translation_error_deg"
    _check_last(t_est, (3,), "t_est", func)
    _check_last(t_gt, (3,), "t_gt", func)
    for name, v in (("t_est", t_est), ("t_gt", t_gt)):
        if not bool(torch.isfinite(v).all()):
            raise GeometryError(f"{func}: {name} contains non-finite values (NaN or inf)")
        zero = (v == 0).all(-1)
        if bool(zero.any()):
            idx = torch.nonzero(zero.reshape(-1)).reshape(-1).tolist()
            raise GeometryError(
                f"{func}: {name} has zero norm at (flattened) index/indices {idx[:10]}; its direction is undefined",
                idx,
            )
    a, b = torch.broadcast_tensors(t_est, t_gt)
    # Normalise first so that the cross/dot products are O(1) whatever the scale.
    a = a / torch.linalg.vector_norm(a, dim=-1, keepdim=True)
    b = b / torch.linalg.vector_norm(b, dim=-1, keepdim=True)
    sin = _safe_norm(torch.linalg.cross(a, b, dim=-1))
    cos = (a * b).sum(-1)
    return torch.atan2(sin, cos) * _RAD2DEG


def pose_errors(R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray, ok: np.ndarray | None = None,
                failure_error_deg: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation-direction errors in degrees of estimated poses, the one scoring of
    evaluation, validation and the diagnostic: R (P, 3, 3), t (P, 3) against R_gt, t_gt -> (P,), (P,).

    With ``ok`` (P,) bool, pairs that are not ok (no pose was recovered) score ``failure_error_deg``.
    """
    as_t = lambda a: torch.from_numpy(np.array(a, np.float64))
    r = rotation_error_deg(as_t(R_est), as_t(R_gt)).numpy()
    t = translation_error_deg(as_t(t_est), as_t(t_gt)).numpy()
    if ok is not None:
        if failure_error_deg is None:
            raise ValueError("pose_errors(ok=...) needs failure_error_deg, the error a failed pair scores")
        ok = np.asarray(ok, bool)
        r, t = np.where(ok, r, float(failure_error_deg)), np.where(ok, t, float(failure_error_deg))
    return r, t
