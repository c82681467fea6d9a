r"""Differentiable (weighted) normalised eight-point algorithm.

Convention: the returned ``F`` satisfies :math:`x_2^\top F x_1 \approx 0` for
pixel homogeneous points (see :mod:`deepfepe.geometry.epipolar`).

Algorithm of :func:`weighted_eight_point`, per batch element:

1. Hartley normalisation of each image's points (:func:`hartley_normalization`),
   by default **weighted** by the same weights as the solver, so that
   zero-weight outliers do not move the normalising similarity. (The DeepFEPE
   reference code normalised with unweighted statistics over all points; pass
   ``weighted_normalization=False`` to reproduce that.)
2. Design rows :math:`a_i = [x_2 x_1, x_2 y_1, x_2, y_2 x_1, y_2 y_1, y_2, x_1, y_1, 1]`
   (normalised coordinates), each scaled by its weight :math:`w_i`, so the
   solution minimises :math:`\sum_i w_i^2 (x_2^\top F x_1)^2` subject to
   :math:`\|F\|_F = 1` (``f`` is ``F`` flattened row-major).
3. ``f`` = right singular vector of the smallest singular value of the
   weighted ``N x 9`` design (the eigenvector of the smallest eigenvalue of
   :math:`A^\top \mathrm{diag}(w)^2 A`), computed by
   :func:`deepfepe.geometry.linalg.smallest_right_singular_vector`: forward by
   an SVD of the design itself (accurate), backward by a custom formula that
   only involves the gaps between the smallest squared singular value and the
   others, clamped from below, so gradients are finite even when singular
   values coincide (torch's own SVD backward returns NaN/inf there). The whole
   solver runs in float64 internally and the result is cast back to the input
   dtype.
4. Rank 2: with ``u`` the left singular vector of the smallest singular value
   of ``F_n`` (same guarded function applied to :math:`F_n^\top`),
   :math:`F_n \leftarrow (I - u u^\top) F_n`, which is exactly "zero the
   smallest singular value" without the unstable SVD backward at
   :math:`s_1 = s_2` (which happens e.g. for essential-like matrices).
5. De-normalisation :math:`F = T_2^\top F_n T_1`.
6. **Output scale/sign convention:** ``F`` is rescaled to unit Frobenius norm
   and its sign is chosen so that its entry of largest magnitude is positive.
   (Piecewise constant sign, hence differentiable almost everywhere.)

Degenerate input raises :class:`~deepfepe.geometry.errors.GeometryError`
(a ``ValueError``) naming the problem and the batch element(s): non-finite
points or weights, negative weights, all-zero weights, fewer than 8
correspondences with positive weight, coincident points, or a rank-deficient
weighted design (second-smallest eigenvalue of :math:`A^\top W^2 A` at or
below ``rank_tol * largest``, e.g. all points collinear), whose solution would be an
arbitrary member of a null space of dimension > 1.
"""

from __future__ import annotations

import math
from typing import Optional

import torch
from torch import Tensor

from .errors import GeometryError, _check_finite, _raise_if_any
from .linalg import smallest_right_singular_vector

__all__ = ["hartley_normalization", "weighted_eight_point"]


def _check_points(x: Tensor, name: str, func: str) -> None:
    if not isinstance(x, Tensor):
        raise GeometryError(f"{func}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if x.dim() != 3 or x.shape[-1] != 2:
        raise GeometryError(f"{func}: {name} must have shape (B, N, 2), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise GeometryError(f"{func}: {name} must be a floating-point tensor, got {x.dtype}")


def _check_weights(weights: Tensor, B: int, N: int, func: str) -> None:
    if not isinstance(weights, Tensor):
        raise GeometryError(f"{func}: weights must be a torch.Tensor, got {type(weights).__name__}")
    if tuple(weights.shape) != (B, N):
        raise GeometryError(f"{func}: weights must have shape (B, N) = ({B}, {N}), got {tuple(weights.shape)}")
    _check_finite(weights, "weights", func)
    _raise_if_any((weights < 0).any(-1), func, "weights must be non-negative")
    _raise_if_any((weights == 0).all(-1), func, "all weights are zero")


def _hartley(x: Tensor, w: Tensor, func: str) -> tuple[Tensor, Tensor]:
    """Core of :func:`hartley_normalization`; ``w`` (B,N) already validated, sum > 0."""
    wsum = w.sum(-1, keepdim=True)  # (B,1)
    c = (w.unsqueeze(-1) * x).sum(-2) / wsum  # (B,2)
    d = x - c.unsqueeze(-2)
    # Safe norm: zero gradient (instead of NaN) for a point exactly at the centroid.
    dist = d.square().sum(-1).clamp_min(torch.finfo(x.dtype).tiny).sqrt()
    dist = torch.where(d.square().sum(-1) > 0, dist, torch.zeros_like(dist))
    mean_dist = (w * dist).sum(-1) / wsum.squeeze(-1)  # (B,)
    _raise_if_any(
        ~(mean_dist > 0),
        func,
        "all points with positive weight coincide (zero spread); the normalisation is undefined",
    )
    s = math.sqrt(2.0) / mean_dist  # (B,)
    x_norm = s[:, None, None] * d
    T = torch.stack(
        [
            torch.stack([s, torch.zeros_like(s), -s * c[:, 0]], -1),
            torch.stack([torch.zeros_like(s), s, -s * c[:, 1]], -1),
            torch.stack([torch.zeros_like(s), torch.zeros_like(s), torch.ones_like(s)], -1),
        ],
        dim=-2,
    )
    return x_norm, T


def hartley_normalization(x: Tensor, weights: Optional[Tensor] = None) -> tuple[Tensor, Tensor]:
    r"""Hartley (isotropic) normalisation of 2D points.

    Finds the similarity ``T`` that moves the (weighted) centroid to the origin
    and scales the (weighted) mean distance to the origin to :math:`\sqrt 2`:

    .. math::

        c = \frac{\sum_i w_i x_i}{\sum_i w_i}, \quad
        s = \sqrt{2} \, \frac{\sum_i w_i}{\sum_i w_i \|x_i - c\|}, \quad
        T = \begin{bmatrix} s & 0 & -s c_x \\ 0 & s & -s c_y \\ 0 & 0 & 1 \end{bmatrix}

    With ``weights=None`` all weights are 1 (classic unweighted Hartley). The
    weighted version is what :func:`weighted_eight_point` uses by default; the
    DeepFEPE reference implementation used the unweighted one. Differentiable
    w.r.t. ``x`` and ``weights``.

    Args:
        x: points, shape ``(B, N, 2)``.
        weights: non-negative weights, shape ``(B, N)``, or ``None``.

    Returns:
        ``(x_norm, T)``: normalised points ``(B, N, 2)`` with
        ``[x_norm, 1]^T = T [x, 1]^T``, and ``T`` of shape ``(B, 3, 3)``.

    Raises:
        GeometryError: (a ``ValueError``) for non-finite input, negative or
            all-zero weights, or zero spread (all weighted points coincide).
    """
    func = "hartley_normalization"
    _check_points(x, "x", func)
    _check_finite(x, "x", func)
    B, N, _ = x.shape
    if weights is None:
        w = torch.ones(B, N, dtype=x.dtype, device=x.device)
    else:
        _check_weights(weights, B, N, func)
        w = weights.to(x.dtype)
    return _hartley(x, w, func)


def _design_matrix(x1: Tensor, x2: Tensor) -> Tensor:
    """Rows ``[x2x1, x2y1, x2, y2x1, y2y1, y2, x1, y1, 1]``, shape (B, N, 9)."""
    u1, v1 = x1.unbind(-1)
    u2, v2 = x2.unbind(-1)
    one = torch.ones_like(u1)
    return torch.stack([u2 * u1, u2 * v1, u2, v2 * u1, v2 * v1, v2, u1, v1, one], dim=-1)


def _enforce_rank2(F: Tensor) -> Tensor:
    """Zero the smallest singular value of ``F`` (B,3,3) with a guarded gradient."""
    u = smallest_right_singular_vector(F.transpose(-1, -2))  # (B,3), left singular vector of s_min
    return F - u.unsqueeze(-1) * (u.unsqueeze(-2) @ F)


def _normalize_sign_scale(F: Tensor) -> Tensor:
    """Unit Frobenius norm; entry of largest magnitude made positive."""
    flat = F.reshape(F.shape[0], 9)
    flat = flat / torch.linalg.vector_norm(flat, dim=-1, keepdim=True)
    idx = flat.detach().abs().argmax(-1, keepdim=True)
    sign = torch.sign(flat.detach().gather(-1, idx))
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    return (flat * sign).reshape(F.shape)


def weighted_eight_point(
    x1: Tensor,
    x2: Tensor,
    weights: Optional[Tensor] = None,
    eps: float = 1e-10,
    rank_tol: float = 1e-13,
    weighted_normalization: bool = True,
) -> Tensor:
    r"""Weighted normalised eight-point estimate of the fundamental matrix.

    See the module docstring for the algorithm. Differentiable w.r.t. ``x1``,
    ``x2`` and ``weights`` (gradients are guarded against coincident
    eigen/singular values and pass ``torch.autograd.gradcheck`` in float64;
    first-order only: no double backward).
    The result is invariant to a global rescaling of ``weights``.

    Args:
        x1: pixel points in image 1, shape ``(B, N, 2)``, ``N >= 8``.
        x2: pixel points in image 2, shape ``(B, N, 2)``.
        weights: non-negative per-correspondence weights, shape ``(B, N)``;
            ``None`` means uniform weights (plain normalised 8-point).
        eps: a correspondence counts as supporting the solution (for the
            "at least 8" check) when its weight exceeds ``eps * max(weights)``
            of its batch element.
        rank_tol: the weighted design is rank-deficient when the second
            smallest eigenvalue of :math:`A^\top W^2 A` is at most
            ``rank_tol`` times its largest (eigenvalues are squared singular
            values, so this is a singular-value ratio of ``sqrt(rank_tol)``).
        weighted_normalization: use weighted Hartley statistics (default) or
            unweighted ones over all points as in the DeepFEPE reference.

    Returns:
        fundamental matrices, shape ``(B, 3, 3)``, dtype of ``x1``, rank 2,
        unit Frobenius norm, largest-magnitude entry positive, with
        :math:`x_2^\top F x_1 \approx 0`.

    Raises:
        GeometryError: (a ``ValueError``) naming the batch element(s) for
            non-finite input, negative / all-zero weights, fewer than 8
            supporting correspondences, coincident points or a rank-deficient
            design (e.g. collinear points).
    """
    func = "weighted_eight_point"
    _check_points(x1, "x1", func)
    _check_points(x2, "x2", func)
    if x1.shape != x2.shape:
        raise GeometryError(f"{func}: x1 and x2 must have the same shape, got {tuple(x1.shape)} and {tuple(x2.shape)}")
    B, N, _ = x1.shape
    if B == 0:
        raise GeometryError(f"{func}: empty batch")
    if N < 8:
        raise GeometryError(f"{func}: at least 8 correspondences are required, got N = {N}")
    _check_finite(x1, "x1", func)
    _check_finite(x2, "x2", func)
    out_dtype = x1.dtype
    dt = torch.float64
    x1d, x2d = x1.to(dt), x2.to(dt)
    if weights is None:
        w = torch.ones(B, N, dtype=dt, device=x1.device)
    else:
        _check_weights(weights, B, N, func)
        w = weights.to(dt)
    n_support = (w > eps * w.detach().amax(-1, keepdim=True)).sum(-1)
    if bool((n_support < 8).any()):
        bad = n_support < 8
        counts = n_support[bad].tolist()
        _raise_if_any(
            bad,
            func,
            f"fewer than 8 correspondences with positive weight (counts {counts}); "
            "the eight-point algorithm needs at least 8",
        )
    w = w / w.sum(-1, keepdim=True)  # result is scale-invariant; this keeps the design well scaled

    w_norm = w if weighted_normalization else torch.ones_like(w)
    x1n, T1 = _hartley(x1d, w_norm, func)
    x2n, T2 = _hartley(x2d, w_norm, func)

    A = _design_matrix(x1n, x2n) * w.unsqueeze(-1)  # (B,N,9)
    f, evals = smallest_right_singular_vector(A, return_eigenvalues=True)  # evals of A^T A
    lam_max = evals[:, -1].clamp_min(torch.finfo(dt).tiny)
    ratio = evals[:, 1] / lam_max
    if bool((ratio <= rank_tol).any()):
        bad = ratio <= rank_tol
        _raise_if_any(
            bad,
            func,
            "rank-deficient weighted design matrix: the correspondences do not determine F uniquely "
            "(e.g. all points collinear, too few distinct points, or a degenerate configuration); "
            f"second-smallest/largest eigenvalue ratio(s) {[f'{r:.1e}' for r in ratio[bad].tolist()]} "
            f"<= rank_tol={rank_tol:g}",
        )
    Fn = _enforce_rank2(f.reshape(B, 3, 3))
    F = T2.transpose(-1, -2) @ Fn @ T1
    return _normalize_sign_scale(F).to(out_dtype)
