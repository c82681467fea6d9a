r"""Small linear-algebra helpers with numerically guarded gradients.

:func:`smallest_right_singular_vector` returns, for a batch of matrices ``A``,
the right singular vector of the smallest singular value (the least-squares
solution of :math:`\min \|A v\|` s.t. :math:`\|v\| = 1`, i.e. the eigenvector of
the smallest eigenvalue of :math:`A^\top A`), with a custom backward pass.

* **Forward**: an SVD of ``A`` itself (not an eigen-decomposition of
  :math:`A^\top A`, which squares the condition number and costs digits that
  matter for finite-difference checks and for ill-conditioned designs).
* **Backward**: ``torch.linalg.svd``/``eigh`` backward passes form
  :math:`1/(s_i^2 - s_j^2)` over *all* pairs of singular values; when any two
  coincide (even two the loss does not depend on) the result can be
  ``inf``/``NaN`` (and near-coincident ones cause catastrophic cancellation).
  The derivative of the smallest singular vector only involves the gaps to the
  smallest one:

  .. math::

      \delta v_0 = -\sum_{j \geq 1} v_j
          \frac{v_j^\top (\delta A^\top A + A^\top \delta A) v_0}{s_j^2 - s_0^2}

  and each gap :math:`s_j^2 - s_0^2` is clamped from below at
  ``n * finfo(dtype).eps * s_max^2``, so the gradient is always finite. For a
  well-posed problem (simple smallest singular value) the clamp is inactive and
  the gradient is exact; coincident *larger* singular values never matter.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .errors import GeometryError

__all__ = ["smallest_right_singular_vector"]


class _SmallestRightSingularVector(torch.autograd.Function):
    @staticmethod
    def forward(ctx, A: Tensor):  # type: ignore[override]
        m, n = A.shape[-2], A.shape[-1]
        if m < n:  # zero rows do not change A^T A but give a full set of right singular vectors
            pad = A.new_zeros(*A.shape[:-2], n - m, n)
            A_full = torch.cat([A, pad], dim=-2)
        else:
            A_full = A
        _, S, Vh = torch.linalg.svd(A_full, full_matrices=False)
        lam = S.flip(-1).square()  # eigenvalues of A^T A, ascending
        V = Vh.flip(-2).transpose(-1, -2)  # columns: matching eigenvectors
        ctx.save_for_backward(A, lam, V)
        ctx.mark_non_differentiable(lam)
        return V[..., :, 0].contiguous(), lam

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad_v: Tensor, grad_lam: Tensor):  # type: ignore[override]
        A, lam, V = ctx.saved_tensors
        if grad_v is None:
            return None
        n = lam.shape[-1]
        scale = lam[..., -1:].clamp_min(torch.finfo(lam.dtype).tiny)
        tol = n * torch.finfo(lam.dtype).eps * scale
        gaps = (lam[..., 1:] - lam[..., :1]).clamp_min(tol)  # (..., n-1)
        v0 = V[..., :, 0]
        rest = V[..., :, 1:]
        coeff = -(rest.transpose(-1, -2) @ grad_v.unsqueeze(-1)).squeeze(-1) / gaps
        w = (rest @ coeff.unsqueeze(-1)).squeeze(-1)  # (..., n)
        gM = w.unsqueeze(-1) * v0.unsqueeze(-2)  # gradient w.r.t. M = A^T A
        gM = gM + gM.transpose(-1, -2)  # d<gM, dA^T A + A^T dA> = <A (gM + gM^T), dA>
        return A @ gM


def smallest_right_singular_vector(A: Tensor, return_eigenvalues: bool = False):
    r"""Unit right singular vector of the smallest singular value of ``A``.

    Equivalently the eigenvector of the smallest eigenvalue of :math:`A^\top A`
    (also for ``m < n``, where it spans part of the null space). Differentiable
    w.r.t. ``A`` with a guarded backward that stays finite when singular values
    coincide (see module docstring). The sign of the vector is whatever the
    LAPACK/cuSOLVER routine returns (unspecified): make the caller invariant to
    it or fix it. First-order gradients only (no double backward; not
    ``torch.func``-transformable).

    Args:
        A: matrices, shape ``(..., m, n)``.
        return_eigenvalues: also return the eigenvalues of :math:`A^\top A`
            (squared singular values, padded with zeros if ``m < n``) in
            ascending order, shape ``(..., n)``; not differentiable.

    Returns:
        ``v`` of shape ``(..., n)``, or ``(v, eigenvalues)``.
    """
    if not isinstance(A, Tensor) or A.dim() < 2:
        shape = tuple(A.shape) if isinstance(A, Tensor) else type(A).__name__
        raise GeometryError(f"smallest_right_singular_vector: A must have shape (..., m, n), got {shape}")
    v, lam = _SmallestRightSingularVector.apply(A)
    return (v, lam) if return_eigenvalues else v
