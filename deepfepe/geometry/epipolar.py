r"""Epipolar geometry: essential / fundamental matrices and epipolar distances.

Conventions (shared by the whole :mod:`deepfepe.geometry` package):

* **Relative pose.** ``(R, t)`` maps camera-1 coordinates to camera-2
  coordinates: :math:`X_2 = R X_1 + t`. ``t`` is therefore the position of the
  camera-1 centre expressed in camera 2 (the camera-2 centre in camera 1 is
  :math:`-R^\top t`).
* **Essential matrix.** :math:`E = [t]_\times R`, so that
  :math:`\hat x_2^\top E \hat x_1 = 0` for normalised homogeneous image
  coordinates :math:`\hat x_i = K_i^{-1} x_i`.
* **Fundamental matrix.** :math:`F = K_2^{-\top} E K_1^{-1}`; the epipolar
  constraint is :math:`x_2^\top F x_1 = 0` with *pixel* homogeneous coordinates
  :math:`x_i = (u_i, v_i, 1)`. ``F x1`` is the epipolar line in image 2 and
  ``F^T x2`` the epipolar line in image 1. This is the same convention as
  OpenCV (``cv2.findFundamentalMat(pts1, pts2)``) and kornia
  (``sampson_epipolar_distance(pts1, pts2, Fm)``).
* Matrices built here are **not rescaled** (``F`` keeps the scale implied by
  ``R, t, K``); all distances below are invariant to the scale and sign of ``F``.
* Points are given in pixels as ``(..., N, 2)`` tensors; ``(..., 3, 3)``
  matrices broadcast against the leading dimensions of the points.

All functions are differentiable (the distances are differentiable wherever the
epipolar lines are non-degenerate; see ``eps``).
"""

from __future__ import annotations

import torch
from torch import Tensor

from .errors import GeometryError

__all__ = [
    "skew",
    "essential_from_pose",
    "fundamental_from_pose",
    "fundamental_from_essential",
    "algebraic_residual",
    "symmetric_epipolar_distance",
]


def _check_last(x: Tensor, shape: tuple[int, ...], name: str, func: str) -> None:
    if not isinstance(x, Tensor):
        raise GeometryError(f"{func}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if tuple(x.shape[-len(shape):]) != shape or x.dim() < len(shape):
        dims = ", ".join(str(s) for s in shape)
        raise GeometryError(f"{func}: {name} must have shape (..., {dims}), got {tuple(x.shape)}")


def skew(v: Tensor) -> Tensor:
    r"""Cross-product (skew-symmetric) matrix :math:`[v]_\times`.

    :math:`[v]_\times w = v \times w` for every ``w``.

    Args:
        v: vectors, shape ``(..., 3)``.

    Returns:
        skew-symmetric matrices, shape ``(..., 3, 3)``:
        ``[[0, -v_z, v_y], [v_z, 0, -v_x], [-v_y, v_x, 0]]``.
    """
    _check_last(v, (3,), "v", "skew")
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    rows = [
        torch.stack([o, -z, y], dim=-1),
        torch.stack([z, o, -x], dim=-1),
        torch.stack([-y, x, o], dim=-1),
    ]
    return torch.stack(rows, dim=-2)


def essential_from_pose(R: Tensor, t: Tensor) -> Tensor:
    r"""Essential matrix :math:`E = [t]_\times R` of the relative pose ``(R, t)``.

    ``(R, t)`` maps camera-1 to camera-2 coordinates (:math:`X_2 = R X_1 + t`),
    so that :math:`\hat x_2^\top E \hat x_1 = 0` for normalised coordinates.

    Args:
        R: rotations, shape ``(B, 3, 3)`` (any leading dims).
        t: translations, shape ``(B, 3)``; not normalised (E scales with ``|t|``).

    Returns:
        essential matrices, shape ``(B, 3, 3)``.
    """
    _check_last(R, (3, 3), "R", "essential_from_pose")
    _check_last(t, (3,), "t", "essential_from_pose")
    return skew(t) @ R


def fundamental_from_essential(E: Tensor, K1: Tensor, K2: Tensor) -> Tensor:
    r"""Fundamental matrix :math:`F = K_2^{-\top} E K_1^{-1}`.

    Args:
        E: essential matrices, shape ``(B, 3, 3)``.
        K1: intrinsics of camera 1, shape ``(B, 3, 3)`` (or broadcastable).
        K2: intrinsics of camera 2, shape ``(B, 3, 3)`` (or broadcastable).

    Returns:
        fundamental matrices, shape ``(B, 3, 3)``, not rescaled.
    """
    for name, m in (("E", E), ("K1", K1), ("K2", K2)):
        _check_last(m, (3, 3), name, "fundamental_from_essential")
    K1_inv = torch.linalg.inv(K1)
    K2_inv = torch.linalg.inv(K2)
    return K2_inv.transpose(-1, -2) @ E @ K1_inv


def fundamental_from_pose(R: Tensor, t: Tensor, K1: Tensor, K2: Tensor) -> Tensor:
    r"""Fundamental matrix :math:`F = K_2^{-\top} [t]_\times R K_1^{-1}`.

    Pixel points then satisfy :math:`x_2^\top F x_1 = 0`.

    Args:
        R: rotations camera 1 -> camera 2, shape ``(B, 3, 3)``.
        t: translations camera 1 -> camera 2, shape ``(B, 3)``.
        K1: intrinsics of camera 1, shape ``(B, 3, 3)`` (or broadcastable).
        K2: intrinsics of camera 2, shape ``(B, 3, 3)`` (or broadcastable).

    Returns:
        fundamental matrices, shape ``(B, 3, 3)``, not rescaled.
    """
    return fundamental_from_essential(essential_from_pose(R, t), K1, K2)


def _lines_and_residual(F: Tensor, x1: Tensor, x2: Tensor, func: str) -> tuple[Tensor, Tensor, Tensor]:
    """Epipolar lines ``l2 = F x1`` (…,N,3), ``l1 = F^T x2`` (…,N,3) and residual ``x2^T F x1`` (…,N)."""
    _check_last(F, (3, 3), "F", func)
    _check_last(x1, (2,), "x1", func)
    _check_last(x2, (2,), "x2", func)
    if x1.dim() < 2 or x1.shape != x2.shape:
        raise GeometryError(
            f"{func}: x1 and x2 must both have shape (..., N, 2), got {tuple(x1.shape)} and {tuple(x2.shape)}"
        )
    x1h = torch.cat([x1, torch.ones_like(x1[..., :1])], dim=-1)
    x2h = torch.cat([x2, torch.ones_like(x2[..., :1])], dim=-1)
    l2 = x1h @ F.transpose(-1, -2)  # rows: (F x1_i)^T
    l1 = x2h @ F  # rows: (F^T x2_i)^T
    r = (x2h * l2).sum(-1)
    return l1, l2, r


def algebraic_residual(F: Tensor, x1: Tensor, x2: Tensor) -> Tensor:
    r"""Absolute algebraic epipolar residual :math:`|x_2^\top F x_1|`.

    Depends on the scale of ``F`` (unlike the geometric distances).

    Args:
        F: fundamental matrices, shape ``(B, 3, 3)``.
        x1: pixel points in image 1, shape ``(B, N, 2)``.
        x2: pixel points in image 2, shape ``(B, N, 2)``.

    Returns:
        residuals, shape ``(B, N)``.
    """
    _, _, r = _lines_and_residual(F, x1, x2, "algebraic_residual")
    return r.abs()


def symmetric_epipolar_distance(F: Tensor, x1: Tensor, x2: Tensor, eps: float = 1e-12) -> Tensor:
    r"""Symmetric epipolar distance: the **sum** of the two point-to-line distances.

    .. math::

        d = d(x_2, F x_1) + d(x_1, F^\top x_2)
          = \frac{|x_2^\top F x_1|}{\sqrt{(F x_1)_1^2 + (F x_1)_2^2}}
          + \frac{|x_2^\top F x_1|}{\sqrt{(F^\top x_2)_1^2 + (F^\top x_2)_2^2}}

    in pixels, **not squared**. (Beware: kornia's
    ``symmetrical_epipolar_distance`` returns the sum of the *squared*
    distances; the sum here equals kornia's
    ``left_to_right_epipolar_distance + right_to_left_epipolar_distance``.)
    Invariant to the scale and sign of ``F``.

    Args:
        F: fundamental matrices, shape ``(B, 3, 3)``.
        x1: pixel points in image 1, shape ``(B, N, 2)``.
        x2: pixel points in image 2, shape ``(B, N, 2)``.
        eps: absolute lower clamp of the squared line-normal norms (avoids
            division by zero for a point on an epipole).

    Returns:
        distances in pixels, shape ``(B, N)``.
    """
    l1, l2, r = _lines_and_residual(F, x1, x2, "symmetric_epipolar_distance")
    n2 = l2[..., :2].square().sum(-1).clamp_min(eps).sqrt()
    n1 = l1[..., :2].square().sum(-1).clamp_min(eps).sqrt()
    a = r.abs()
    return a / n2 + a / n1
