r"""Training losses of the DeepF pose-estimation module: the F-loss and the pose-loss.

Conventions: ``X2 = R X1 + t``, ``E = [t]x R``, ``F = K2^-T E K1^-1``, ``x2^T F x1 = 0`` in pixels,
quaternions ``(w, x, y, z)`` with ``w >= 0`` (see :mod:`deepfepe.geometry`).

F-loss (paper Sec. "Existing Objective")
    :func:`virtual_correspondences` builds GT-exact matches: a ``grid x grid`` lattice at the cell
    centres, ``((i + 1/2) w / grid, (j + 1/2) h / grid)``, used as the initial point in *both*
    images (the reference uses ``(i / grid) w``, which puts a row and a column on the image border
    where half the snapped points would leave the image), each pair snapped onto the ground-truth
    epipolar geometry by the *optimal correction* (the pair :math:`(\hat x_1, \hat x_2)` closest in
    the sum of squared pixel distances with :math:`\hat x_2^\top F \hat x_1 = 0`, as
    ``cv2.correctMatches`` / Hartley-Sturm). It is computed by Kanatani's iterated first-order
    correction (each step solves the constraint linearised at the current estimate exactly; the
    first step is the Sampson correction; the fixed point satisfies the Lagrange conditions of the
    exact problem), 30 steps in float64. Pairs that do not converge, are non-finite, or leave the
    image ``[0, w] x [0, h]`` in either view are marked invalid (dropped, not zeroed as in the
    reference); their coordinates are the unsnapped lattice point (finite) and must be ignored.

    That lattice is nearly blind to translation: with no rotation, F is skew-symmetric and a pair
    ``(p, p)`` meets every translation direction's constraint, so the snapped pairs barely move and
    a 45 deg translation error costs less than a 0.5 deg rotation error.
    :func:`depth_virtual_correspondences` (``pe.f_loss.points: depths``) instead places the lattice of
    image 1 at several depths, moves the 3-D points by the true pose and projects them into image 2:
    the pairs are exact by construction and their disparity along the true epipolar lines makes any
    other translation direction cost in proportion to it.

    :func:`f_loss` is the mean over the ``D`` estimates and the valid virtual points of
    ``min(d, clamp)`` with ``d`` the paper's Eq. (1) distance (which the paper calls "Sampson"; it is
    the *symmetric epipolar distance*, the sum of the two point-to-epipolar-line distances):

    .. math:: d = |x_2^\top F x_1| \left(\frac{1}{\|(F x_1)_{1:2}\|} + \frac{1}{\|(F^\top x_2)_{1:2}\|}\right)

    (:func:`deepfepe.geometry.symmetric_epipolar_distance`), evaluated by default in the ``[-1, 1]``
    coordinates of :mod:`deepfepe.pose.deepf` with clamp 0.02 (the reference), or in pixels.

Pose-loss (paper Sec. "Geometry-based Pose Loss")
    :func:`pose_candidates` turns ``F`` into ``E = K2^T F K1`` (rescaled to unit Frobenius norm),
    decomposes it with a guarded SVD and returns the four ``(R, t)`` candidates;
    :func:`select_pose` picks one (rule ``"closest_to_gt"``, the reference code, default; or
    ``"cheirality"``, the paper's text); :func:`pose_loss` is
    ``min(|q - q_gt|, c_r) + lambda_rt * min(|t - t_gt|, c_t)`` averaged over estimates and batch.

SVD guard
    For an exact essential matrix :math:`s_1 = s_2`, and torch's SVD backward (which divides by
    :math:`s_j^2 - s_i^2`) returns NaN. Write :math:`\delta P = U^\top \delta E\, V`,
    :math:`\Omega_U = U^\top \delta U`, :math:`\Omega_V = V^\top \delta V` (skew); for :math:`i \ne j`:
    :math:`(\Omega_U + \Omega_V)_{ij} = (\delta P + \delta P^\top)_{ij} / (s_j - s_i)` and
    :math:`(\Omega_U - \Omega_V)_{ij} = (\delta P - \delta P^\top)_{ij} / (s_i + s_j)`. The backward
    of :class:`_GuardedSVD3` uses exactly this split: the second term is always finite (``s_i + s_j
    > 0`` for rank >= 2); the first, singular one multiplies :math:`(U^\top \bar U + V^\top \bar V)`
    antisymmetrised, which is the derivative of the loss along a *common* rotation of ``U`` and
    ``V`` in the plane of :math:`(u_i, u_j)`. The candidates ``U W V^T``, ``U W^T V^T`` and
    ``u_3`` are invariant under a common rotation of the first two singular pairs (``W`` commutes
    with it), so for the (1, 2) pair that numerator is exactly zero and clamping ``|s_j - s_i|``
    from below (at ``1e-8 s_1``) only tames rounding noise: the gradient stays exact for separated
    singular values (``gradcheck``) and finite at :math:`s_1 = s_2`.
"""
from __future__ import annotations

from typing import Any, Mapping, Optional, Sequence

import torch
from torch import Tensor

from deepfepe.geometry import (
    fundamental_from_pose,
    rotation_error_deg,
    rotation_to_quaternion,
    symmetric_epipolar_distance,
    translation_error_deg,
)

from .deepf import fundamental_to_normalized, normalize_points

__all__ = [
    "REFERENCE_CLAMP_SCHEDULE",
    "inlier_labels",
    "inlier_loss",
    "keypoint_epipolar_loss",
    "SELECTION_RULES",
    "clamp_schedule",
    "f_loss",
    "pose_candidates",
    "pose_loss",
    "select_pose",
    "VIRTUAL_POINTS",
    "depth_virtual_correspondences",
    "make_virtual_correspondences",
    "virtual_correspondences",
]

SELECTION_RULES = ("closest_to_gt", "cheirality")
VIRTUAL_POINTS = ("lattice", "depths")  # pe.f_loss.points: the reference's snapped lattice, or 3-D points projected
# The reference's pose-loss clamps: (c_r, c_t) = (0.1, 0.5), tightened after 3k and 6k iterations.
REFERENCE_CLAMP_SCHEDULE: tuple[dict, ...] = (
    {"from_step": 0, "c_r": 0.1, "c_t": 0.5},
    {"from_step": 3000, "c_r": 0.01, "c_t": 0.3},
    {"from_step": 6000, "c_r": 0.001, "c_t": 0.1},
)
CORRECTION_STEPS = 30  # iterations of the optimal correction (converges in a handful)
CORRECTION_TOL_PX = 1e-6  # a snapped pair must meet the constraint and be a fixed point to this many pixels
SVD_GAP_REL_TOL = 1e-8  # lower clamp of |s_i - s_j| / s_1 in the SVD backward
CHEIRALITY_MAX_DEPTH = 50.0  # as cv2.recoverPose: depths beyond 50 baselines are not counted


# ----------------------------------------------------------------------------- virtual matches


def _homog(x: Tensor) -> Tensor:
    return torch.cat([x, torch.ones_like(x[..., :1])], -1)


def _cell_lattice(image_size: Tensor, grid: int, device: torch.device) -> tuple[Tensor, Tensor, Tensor]:
    """Float64 h (B,), w (B,) and the cell centres ``((i + 1/2) w / grid, (j + 1/2) h / grid)``
    (B, grid**2, 2), row-major (x fastest)."""
    hw = image_size.to(device=device, dtype=torch.float64)
    h, w = hw[:, 0], hw[:, 1]
    c = (torch.arange(grid, dtype=torch.float64, device=device) + 0.5) / grid
    gy, gx = torch.meshgrid(c, c, indexing="ij")
    unit = torch.stack([gx.reshape(-1), gy.reshape(-1)], -1)  # (G, 2) in (0, 1)
    return h, w, unit[None] * torch.stack([w, h], -1)[:, None, :]


def _optimal_correction(F: Tensor, x1: Tensor, x2: Tensor, steps: int) -> tuple[Tensor, Tensor, Tensor]:
    """Kanatani's iterated correction; F (B,3,3), x (B,M,2) -> p1, p2 (B,M,2), last step length (B,M)."""
    p1, p2 = x1, x2
    step = torch.full(x1.shape[:-1], float("inf"), dtype=x1.dtype, device=x1.device)
    for _ in range(steps):
        l2 = _homog(p1) @ F.transpose(-1, -2)  # F p1: epipolar line in image 2
        l1 = _homog(p2) @ F  # F^T p2: epipolar line in image 1
        g = (_homog(p2) * l2).sum(-1)  # constraint value at the current estimate
        n1, n2 = l1[..., :2], l2[..., :2]  # gradients of the constraint w.r.t. p1, p2
        # Solve the constraint linearised at (p1, p2) for the point closest to the data (x1, x2).
        num = g + (n1 * (x1 - p1)).sum(-1) + (n2 * (x2 - p2)).sum(-1)
        lam = num / (n1.square().sum(-1) + n2.square().sum(-1))
        q1 = x1 - lam[..., None] * n1
        q2 = x2 - lam[..., None] * n2
        step = ((q1 - p1).square().sum(-1) + (q2 - p2).square().sum(-1)).sqrt()
        p1, p2 = q1, q2
    return p1, p2, step


@torch.no_grad()
def virtual_correspondences(K1: Tensor, K2: Tensor, R: Tensor, t: Tensor, image_size: Tensor,
                            grid: int = 10) -> tuple[Tensor, Tensor, Tensor]:
    """GT-exact virtual matches on a ``grid x grid`` lattice (see the module docstring).

    Args:
        K1, K2: ``(B, 3, 3)`` intrinsics.
        R, t: ``(B, 3, 3)``, ``(B, 3)`` ground-truth pose camera 1 -> camera 2 (``X2 = R X1 + t``).
        image_size: ``(B, 2)`` (h, w), int or float (the same for both images).
        grid: lattice size per axis; ``M = grid**2`` points, row-major (``x`` fastest).

    Returns:
        ``pts1, pts2`` ``(B, M, 2)`` pixels (dtype of ``R``) with :math:`x_2^\\top F_{gt} x_1 = 0`
        at the valid entries, and ``valid`` ``(B, M)`` bool. Not differentiable (ground truth).
    """
    if grid < 1:
        raise ValueError(f"grid must be >= 1, got {grid}")
    dt = torch.float64
    out_dtype = R.dtype if R.is_floating_point() else torch.float32
    F = fundamental_from_pose(R.to(dt), t.to(dt), K1.to(dt), K2.to(dt))
    F = F / torch.linalg.matrix_norm(F, keepdim=True).clamp_min(torch.finfo(dt).tiny)
    h, w, lattice = _cell_lattice(image_size, grid, R.device)
    p1, p2, step = _optimal_correction(F, lattice, lattice, CORRECTION_STEPS)
    dist = symmetric_epipolar_distance(F, p1, p2)

    def inside(p: Tensor) -> Tensor:
        return (p[..., 0] >= 0) & (p[..., 0] <= w[:, None]) & (p[..., 1] >= 0) & (p[..., 1] <= h[:, None])

    finite = torch.isfinite(p1).all(-1) & torch.isfinite(p2).all(-1) & torch.isfinite(dist)
    valid = finite & (dist <= CORRECTION_TOL_PX) & (step <= CORRECTION_TOL_PX) & inside(p1) & inside(p2)
    p1 = torch.where(valid[..., None], p1, lattice)
    p2 = torch.where(valid[..., None], p2, lattice)
    return p1.to(out_dtype), p2.to(out_dtype), valid


@torch.no_grad()
def depth_virtual_correspondences(K1: Tensor, K2: Tensor, R: Tensor, t: Tensor, image_size: Tensor,
                                  grid: int = 10, depth_range: Sequence[float] = (3.0, 60.0),
                                  levels: int = 3) -> tuple[Tensor, Tensor, Tensor]:
    """GT-exact virtual matches of 3-D points: the image-1 lattice at ``levels`` depths.

    Every cell centre of a ``grid x grid`` lattice over image 1 is back-projected with ``K1`` to
    each of ``levels`` depths spaced uniformly in inverse depth over ``depth_range`` (the units of
    ``t``: metres for the rendered and KITTI poses), moved by ``X2 = R X1 + t`` and projected with
    ``K2``. A pair is valid when the point lies in front of camera 2 and projects inside image 2.

    Args:
        K1, K2: ``(B, 3, 3)`` intrinsics.
        R, t: ``(B, 3, 3)``, ``(B, 3)`` ground-truth pose camera 1 -> camera 2.
        image_size: ``(B, 2)`` (h, w), the same for both images.
        grid: lattice size per axis.
        depth_range: ``(nearest, farthest)`` depth, both > 0.
        levels: depths per lattice point; ``M = levels * grid**2`` points, depth-major.

    Returns:
        ``pts1, pts2`` ``(B, M, 2)`` pixels (dtype of ``R``) and ``valid`` ``(B, M)`` bool; invalid
        entries hold finite coordinates that must be ignored. Not differentiable (ground truth).
    """
    if grid < 1 or levels < 1:
        raise ValueError(f"grid and levels must be >= 1, got grid={grid}, levels={levels}")
    near, far = (float(d) for d in depth_range)
    if not 0 < near <= far:
        raise ValueError(f"depth_range must be 0 < nearest <= farthest, got {tuple(depth_range)}")
    dt = torch.float64
    out_dtype = R.dtype if R.is_floating_point() else torch.float32
    K1, K2, R, t = K1.to(dt), K2.to(dt), R.to(dt), t.to(dt)
    h, w, lattice = _cell_lattice(image_size, grid, R.device)
    s = (torch.arange(levels, dtype=dt, device=R.device) + 0.5) / levels
    depth = 1.0 / (1.0 / far + s * (1.0 / near - 1.0 / far))  # (L,) inverse-depth strata
    rays = _homog(lattice) @ torch.linalg.inv(K1).transpose(-1, -2)  # (B, G, 3), z = 1
    X1 = (depth[None, :, None, None] * rays[:, None]).reshape(len(R), -1, 3)  # (B, L*G, 3)
    X2 = X1 @ R.transpose(-1, -2) + t[:, None, :]
    z2 = X2[..., 2]
    proj = X2 @ K2.transpose(-1, -2)
    p2 = proj[..., :2] / torch.where(z2 > 0, z2, torch.ones_like(z2))[..., None]
    p1 = lattice.repeat(1, levels, 1)
    inside = (p2[..., 0] >= 0) & (p2[..., 0] <= w[:, None]) & (p2[..., 1] >= 0) & (p2[..., 1] <= h[:, None])
    valid = (z2 > 1e-9 * far) & inside & torch.isfinite(p2).all(-1)
    p2 = torch.where(valid[..., None], p2, p1)
    return p1.to(out_dtype), p2.to(out_dtype), valid


def make_virtual_correspondences(K1: Tensor, K2: Tensor, R: Tensor, t: Tensor, image_size: Tensor,
                                 f_loss_params: Mapping[str, Any]) -> tuple[Tensor, Tensor, Tensor]:
    """The virtual matches that ``pe.f_loss`` asks for (``points``: ``lattice`` or ``depths``)."""
    kind = str(f_loss_params.get("points", "lattice"))
    grid = int(f_loss_params["grid"])
    if kind == "lattice":
        return virtual_correspondences(K1, K2, R, t, image_size, grid=grid)
    if kind == "depths":
        return depth_virtual_correspondences(K1, K2, R, t, image_size, grid=grid,
                                             depth_range=f_loss_params["depth_range"],
                                             levels=int(f_loss_params["depth_levels"]))
    raise ValueError(f"pe.f_loss.points must be one of {VIRTUAL_POINTS}, got {kind!r}")


# ----------------------------------------------------------------------------- F-loss


def f_loss(F: Tensor, pts1: Tensor, pts2: Tensor, valid: Tensor, image_size: Tensor, clamp: float = 0.02,
           coords: str = "normalized") -> Tensor:
    """Clamped symmetric epipolar distance of virtual matches, averaged over estimates and points.

    Args:
        F: ``(B, D, 3, 3)`` (or ``(B, 3, 3)``) pixel fundamentals, any scale/sign.
        pts1, pts2: ``(B, M, 2)`` pixel virtual matches; valid: ``(B, M)`` bool
            (:func:`virtual_correspondences`).
        image_size: ``(B, 2)`` (h, w).
        clamp: upper clamp of the per-point distance, in the units of ``coords``.
        coords: ``"normalized"`` (the ``[-1, 1]`` coordinates ``2x/w - 1, 2y/h - 1``; reference,
            clamp 0.02) or ``"pixel"``.

    Returns:
        scalar: for each sample and estimate the mean over its valid points of
        ``min(d, clamp)``, then the mean over estimates and over the samples with at least one
        valid point (0, still attached to the graph, if there is none).
    """
    if F.dim() == 3:
        F = F[:, None]
    if F.dim() != 4 or F.shape[-2:] != (3, 3):
        raise ValueError(f"F must be (B, D, 3, 3), got {tuple(F.shape)}")
    if coords == "normalized":
        Fc = fundamental_to_normalized(F, image_size)
        x1, x2 = normalize_points(pts1.to(F.dtype), image_size), normalize_points(pts2.to(F.dtype), image_size)
    elif coords == "pixel":
        # Unit norm keeps the distance's tiny-denominator guard scale-free.
        Fc = F / torch.linalg.matrix_norm(F, keepdim=True).clamp_min(torch.finfo(F.dtype).tiny)
        x1, x2 = pts1.to(F.dtype), pts2.to(F.dtype)
    else:
        raise ValueError(f"coords must be 'normalized' or 'pixel', got {coords!r}")
    d = symmetric_epipolar_distance(Fc, x1[:, None], x2[:, None]).clamp(max=clamp)  # (B, D, M)
    v = valid[:, None, :]
    d = torch.where(v, d, torch.zeros_like(d))
    per = d.sum(-1) / v.sum(-1).clamp_min(1).to(d.dtype)  # (B, D)
    has = valid.any(-1)
    if not bool(has.any()):
        return F.sum() * 0.0
    return per[has].mean()


# ----------------------------------------------------------------------------- inlier loss


@torch.no_grad()
def inlier_labels(pts1: Tensor, pts2: Tensor, valid: Tensor, K1: Tensor, K2: Tensor, R: Tensor, t: Tensor,
                  threshold_px: float) -> Tensor:
    """Ground-truth inlier labels of correspondences: symmetric epipolar distance (pixels, against
    ``F(R, t, K1, K2)``) below ``threshold_px``, False at invalid entries.

    Args:
        pts1, pts2: ``(B, N, 2)`` pixels; valid ``(B, N)`` bool; K1, K2, R ``(B, 3, 3)``; t ``(B, 3)``.
    Returns:
        ``(B, N)`` bool. Not differentiable (ground truth).
    """
    dt = torch.float64
    F = fundamental_from_pose(R.to(dt), t.to(dt), K1.to(dt), K2.to(dt))
    centre = torch.zeros((), dtype=dt, device=pts1.device)
    x1 = torch.where(valid[..., None], pts1.detach().to(dt), centre)
    x2 = torch.where(valid[..., None], pts2.detach().to(dt), centre)
    d = symmetric_epipolar_distance(F, x1, x2)
    return valid & (d < threshold_px)


def keypoint_epipolar_loss(pts1: Tensor, pts2: Tensor, valid: Tensor, K1: Tensor, K2: Tensor, R: Tensor, t: Tensor,
                           threshold_px: float) -> Tensor:
    """Mean symmetric epipolar distance (pixels, against the true ``F(R, t, K1, K2)``) of the
    matches within ``threshold_px`` of it: a direct geometric signal for the keypoint coordinates.

    End to end, the F- and pose-losses reach SuperPoint's keypoints only through DeepF's weighted
    solve; this term pulls each matched keypoint towards its true epipolar line (the one direction
    that changes the pose), and the threshold leaves wrong matches out (their distance is not a
    localisation error). Which matches count is decided without gradient.

    Args:
        pts1, pts2: ``(B, N, 2)`` pixels (differentiable); valid ``(B, N)`` bool; K1, K2, R
            ``(B, 3, 3)``; t ``(B, 3)``.
        threshold_px: matches at or beyond this distance are left out.
    Returns:
        scalar in pixels, in ``pts1``'s dtype; 0 (still connected to ``pts1``) when no match is within it.
    """
    dt = torch.float64
    F = fundamental_from_pose(R.to(dt), t.to(dt), K1.to(dt), K2.to(dt))
    # Padding may hold anything: replace it by (0, 0) (masked out below) so that it cannot make a NaN.
    centre = torch.zeros((), dtype=pts1.dtype, device=pts1.device)
    x1 = torch.where(valid[..., None], pts1, centre).to(dt)
    x2 = torch.where(valid[..., None], pts2, centre).to(dt)
    d = symmetric_epipolar_distance(F, x1, x2)
    keep = valid & (d.detach() < threshold_px)
    return ((d * keep).sum() / keep.sum().clamp_min(1)).to(pts1.dtype)


def inlier_loss(logits: Tensor, labels: Tensor, valid: Tensor) -> Tensor:
    """Binary cross-entropy of DeepF's per-pass logits against ground-truth inlier labels.

    The paper trains DeepF only through the solver (F- or pose-loss), which reached its accuracy
    after about 20k steps; this term supervises every correspondence's weight directly, as the
    classification loss of Yi et al. (CVPR 2018) does, so that a few hundred steps already separate
    inliers from outliers (see ``pe.inlier_loss`` in params.yaml).

    Args:
        logits: ``(B, D, N)`` DeepF logits (``DeepF.forward()["logits"]``).
        labels: ``(B, N)`` bool (:func:`inlier_labels`); valid: ``(B, N)`` bool.
    Returns:
        scalar: mean over passes and valid correspondences.
    """
    if logits.dim() != 3 or logits.shape[0] != labels.shape[0] or logits.shape[-1] != labels.shape[-1]:
        raise ValueError(f"logits must be (B, D, N) matching labels (B, N), got {tuple(logits.shape)} and {tuple(labels.shape)}")
    target = labels[:, None].expand_as(logits).to(logits.dtype)
    v = valid[:, None].expand_as(logits)
    lg = torch.where(v, logits, torch.zeros_like(logits))  # padding logits may be anything
    bce = torch.nn.functional.binary_cross_entropy_with_logits(lg, target, reduction="none")
    return (bce * v).sum() / v.sum().clamp_min(1)


# ----------------------------------------------------------------------------- decomposition


class _GuardedSVD3(torch.autograd.Function):
    """``A = U diag(S) V^T`` for (…, 3, 3) float64 with the guarded backward of the module docstring."""

    @staticmethod
    def forward(ctx, A: Tensor):  # type: ignore[override]
        U, S, Vh = torch.linalg.svd(A)
        V = Vh.transpose(-1, -2)
        ctx.save_for_backward(U, S, V)
        return U, S, V

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, gU: Tensor, gS: Tensor, gV: Tensor):  # type: ignore[override]
        U, S, V = ctx.saved_tensors
        J = U.transpose(-1, -2) @ gU
        K = V.transpose(-1, -2) @ gV
        ja, ka = J - J.transpose(-1, -2), K - K.transpose(-1, -2)
        si, sj = S[..., :, None], S[..., None, :]
        tol = SVD_GAP_REL_TOL * S[..., :1, None].clamp_min(torch.finfo(S.dtype).tiny)
        diff = sj - si  # s_j - s_i: <= 0 above the diagonal (descending S), >= 0 below
        upper = torch.ones(3, 3, dtype=torch.bool, device=S.device).triu(1)
        diff = torch.where(upper, torch.minimum(diff, -tol), torch.maximum(diff, tol))
        summ = (si + sj).clamp_min(tol)
        C = 0.5 * (ja + ka) / diff + 0.5 * (ja - ka) / summ  # zero on the diagonal (ja, ka skew)
        C = C + torch.diag_embed(gS)
        return U @ C @ V.transpose(-1, -2)


def _candidates_from_svd(U: Tensor, V: Tensor) -> tuple[Tensor, Tensor]:
    """Canonically ordered candidates from any SVD ``E = U S V^T``; (…,4,3,3), (…,4,3)."""
    U = U * torch.sign(torch.linalg.det(U.detach()))[..., None, None]
    V = V * torch.sign(torch.linalg.det(V.detach()))[..., None, None]
    W = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=U.dtype, device=U.device)
    Vt = V.transpose(-1, -2)
    R1, R2 = U @ W @ Vt, U @ W.T @ Vt
    t = U[..., :, 2]
    # LAPACK's signs are arbitrary and permute the candidates (flipping one singular pair swaps R1 and
    # R2 and negates t): order them canonically so the result is a continuous function of E.
    tr1 = R1.detach().diagonal(dim1=-2, dim2=-1).sum(-1)
    tr2 = R2.detach().diagonal(dim1=-2, dim2=-1).sum(-1)
    swap = (tr2 > tr1)[..., None, None]
    Ra, Rb = torch.where(swap, R2, R1), torch.where(swap, R1, R2)
    idx = t.detach().abs().argmax(-1, keepdim=True)
    s = torch.sign(t.detach().gather(-1, idx))
    t = t * torch.where(s == 0, torch.ones_like(s), s)
    return torch.stack([Ra, Ra, Rb, Rb], -3), torch.stack([t, -t, t, -t], -2)


def pose_candidates(F: Tensor, K1: Tensor, K2: Tensor) -> tuple[Tensor, Tensor]:
    r"""The four relative-pose candidates of ``E = K2^T F K1``, differentiable (guarded SVD).

    ``E`` is rescaled to unit Frobenius norm and decomposed as ``U diag(s) V^T`` (``U``, ``V``
    with det +1); with ``W = [[0,-1,0],[1,0,0],[0,0,1]]`` the rotations are ``U W V^T`` and
    ``U W^T V^T`` and the translation direction is ``u_3``. Order: ``(Ra, t), (Ra, -t), (Rb, t),
    (Rb, -t)`` with ``Ra`` the rotation of the smaller angle and ``t`` signed so that its
    largest-magnitude component is positive (a canonical order, so the outputs are continuous in
    ``F``; as a set they equal OpenCV's ``cv2.decomposeEssentialMat``'s). Computed in float64.

    Args:
        F: ``(…, 3, 3)`` pixel fundamentals, any scale/sign.
        K1, K2: ``(…, 3, 3)`` intrinsics, broadcastable against ``F``.

    Returns:
        ``Rc`` ``(…, 4, 3, 3)`` rotations and ``tc`` ``(…, 4, 3)`` unit translations, dtype of ``F``.
        Gradients are finite also at exact essential matrices (module docstring).
    """
    if F.shape[-2:] != (3, 3):
        raise ValueError(f"F must be (..., 3, 3), got {tuple(F.shape)}")
    dt = torch.float64
    E = K2.to(dt).transpose(-1, -2) @ F.to(dt) @ K1.to(dt)
    if not bool(torch.isfinite(E).all()):
        raise ValueError("pose_candidates: E = K2^T F K1 has non-finite entries")
    norm = torch.linalg.matrix_norm(E, keepdim=True)
    if bool((norm == 0).any()):
        raise ValueError("pose_candidates: E = K2^T F K1 is zero")
    U, _, V = _GuardedSVD3.apply(E / norm)
    Rc, tc = _candidates_from_svd(U, V)
    return Rc.to(F.dtype), tc.to(F.dtype)


# ----------------------------------------------------------------------------- selection


def _unit(v: Tensor) -> Tensor:
    return v / torch.linalg.vector_norm(v, dim=-1, keepdim=True).clamp_min(torch.finfo(v.dtype).tiny)


def _safe_norm(v: Tensor) -> Tensor:
    """Euclidean norm over the last dim with a zero (not NaN) gradient at 0."""
    sq = v.square().sum(-1)
    n = sq.clamp_min(torch.finfo(v.dtype).tiny).sqrt()
    return torch.where(sq > 0, n, torch.zeros_like(n))


@torch.no_grad()
def cheirality_counts(Rc: Tensor, tc: Tensor, pts1: Tensor, pts2: Tensor, valid: Tensor, K1: Tensor,
                      K2: Tensor, max_depth: float = CHEIRALITY_MAX_DEPTH) -> Tensor:
    """Number of valid matches triangulated in front of both cameras, per candidate.

    Each match is triangulated by least squares on ``z2 x̂2 = z1 R x̂1 + t`` (normalised rays
    ``x̂ = K^-1 [x, y, 1]``, unit ``t``); it counts when ``0 < z1, z2 < max_depth`` (as
    ``cv2.recoverPose`` with its distance threshold 50).

    Args:
        Rc, tc: ``(…, 4, 3, 3)``, ``(…, 4, 3)`` candidates.
        pts1, pts2: ``(…, N, 2)`` pixels; valid: ``(…, N)`` bool; K1, K2: ``(…, 3, 3)``; all
            broadcastable against the leading dims of ``Rc``.

    Returns:
        ``(…, 4)`` int64 counts.
    """
    dt = torch.float64
    r1 = _homog(pts1.to(dt)) @ torch.linalg.inv(K1.to(dt)).transpose(-1, -2)  # (…, N, 3)
    r2 = _homog(pts2.to(dt)) @ torch.linalg.inv(K2.to(dt)).transpose(-1, -2)
    a = (Rc.to(dt)[..., :, None, :, :] @ r1[..., None, :, :, None])[..., 0]  # R x̂1: (…, 4, N, 3)
    b = r2[..., None, :, :]
    tt = _unit(tc.to(dt))[..., :, None, :]
    aa, bb, ab = (a * a).sum(-1), (b * b).sum(-1), (a * b).sum(-1)
    at, bt = (a * tt).sum(-1), (b * tt).sum(-1)
    det = aa * bb - ab * ab
    # Normal equations of min |z1 a - z2 b + t|^2.
    z1 = (-bb * at + ab * bt) / det
    z2 = (-ab * at + aa * bt) / det
    ok = (z1 > 0) & (z2 > 0) & (z1 < max_depth) & (z2 < max_depth) & valid[..., None, :]
    return ok.sum(-1)


def select_pose(Rc: Tensor, tc: Tensor, R_gt: Optional[Tensor], t_gt: Optional[Tensor], rule: str,
                pts1: Optional[Tensor] = None, pts2: Optional[Tensor] = None, valid: Optional[Tensor] = None,
                K1: Optional[Tensor] = None, K2: Optional[Tensor] = None) -> tuple[Tensor, Tensor]:
    """Pick one pose out of the four candidates (the choice itself is not differentiated).

    Rules:
        * ``"closest_to_gt"`` (the reference code): the rotation among ``{Ra, Rb}`` whose
          quaternion (``w >= 0``) is closest to ``q(R_gt)`` and, independently, the sign of ``t``
          closest to the unit ``t_gt``.
        * ``"cheirality"`` (the paper): the candidate with the most valid matches in front of both
          cameras (:func:`cheirality_counts`; ties: the first in candidate order); needs
          ``pts1, pts2, valid, K1, K2``; ``R_gt, t_gt`` are unused (may be None).

    Args:
        Rc, tc: ``(…, 4, 3, 3)``, ``(…, 4, 3)`` from :func:`pose_candidates`.
        R_gt, t_gt: ``(…, 3, 3)``, ``(…, 3)`` ground truth, broadcastable to ``Rc.shape[:-3]``.
        pts1, pts2, valid, K1, K2: see :func:`cheirality_counts`.

    Returns:
        ``R`` ``(…, 3, 3)`` and unit ``t`` ``(…, 3)``, carrying the candidates' gradients.
    """
    lead = Rc.shape[:-3]
    if rule == "closest_to_gt":
        if R_gt is None or t_gt is None:
            raise ValueError("select_pose: rule 'closest_to_gt' needs R_gt and t_gt")
        with torch.no_grad():
            q_gt = rotation_to_quaternion(R_gt.to(Rc.dtype))
            da = torch.linalg.vector_norm(rotation_to_quaternion(Rc[..., 0, :, :]) - q_gt, dim=-1)
            db = torch.linalg.vector_norm(rotation_to_quaternion(Rc[..., 2, :, :]) - q_gt, dim=-1)
            t_u = _unit(t_gt.to(tc.dtype))
            dp = torch.linalg.vector_norm(tc[..., 0, :] - t_u, dim=-1)
            dm = torch.linalg.vector_norm(tc[..., 1, :] - t_u, dim=-1)
            use_b = (db < da).expand(lead)
            use_m = (dm < dp).expand(lead)
        R = torch.where(use_b[..., None, None], Rc[..., 2, :, :], Rc[..., 0, :, :])
        t = torch.where(use_m[..., None], tc[..., 1, :], tc[..., 0, :])
        return R, t
    if rule == "cheirality":
        if any(x is None for x in (pts1, pts2, valid, K1, K2)):
            raise ValueError("select_pose: rule 'cheirality' needs pts1, pts2, valid, K1 and K2")
        idx = cheirality_counts(Rc, tc, pts1, pts2, valid, K1, K2).argmax(-1).expand(lead)  # (…)
        R = Rc.gather(-3, idx[..., None, None, None].expand(*lead, 1, 3, 3))[..., 0, :, :]
        t = tc.gather(-2, idx[..., None, None].expand(*lead, 1, 3))[..., 0, :]
        return R, t
    raise ValueError(f"select_pose: rule must be one of {SELECTION_RULES}, got {rule!r}")


# ----------------------------------------------------------------------------- pose-loss


def pose_loss(F: Tensor, K1: Tensor, K2: Tensor, R_gt: Tensor, t_gt: Tensor, c_r: float = 0.1, c_t: float = 0.5,
              lambda_rt: float = 0.1, rule: str = "closest_to_gt", pts1: Optional[Tensor] = None,
              pts2: Optional[Tensor] = None, valid: Optional[Tensor] = None) -> tuple[Tensor, dict[str, float]]:
    """Pose-loss ``min(|q - q_gt|, c_r) + lambda_rt * min(|t - t_gt|, c_t)``, mean over estimates and batch.

    Args:
        F: ``(B, D, 3, 3)`` (or ``(B, 3, 3)``) pixel fundamentals.
        K1, K2: ``(B, 3, 3)``; R_gt ``(B, 3, 3)``; t_gt ``(B, 3)`` (any norm; normalised here).
        c_r, c_t: clamps of the rotation and translation terms; lambda_rt: translation weight.
        rule: :func:`select_pose` rule; ``"cheirality"`` needs ``pts1, pts2`` ``(B, N, 2)`` pixels
            and ``valid`` ``(B, N)``.

    Returns:
        ``(loss, stats)``: scalar loss; stats (floats): ``loss_rot``, ``loss_trans`` (clamped terms,
        means), ``rot_err_deg``, ``trans_err_deg`` (mean angular errors of the selected poses over
        all estimates), and ``rot_err_deg_last``, ``trans_err_deg_last`` (last estimate only).
    """
    if F.dim() == 3:
        F = F[:, None]
    if F.dim() != 4 or F.shape[-2:] != (3, 3):
        raise ValueError(f"F must be (B, D, 3, 3), got {tuple(F.shape)}")
    K1b, K2b = K1[:, None].to(F.dtype), K2[:, None].to(F.dtype)
    R_gt_b, t_gt_b = R_gt[:, None].to(F.dtype), t_gt[:, None].to(F.dtype)
    Rc, tc = pose_candidates(F, K1b, K2b)
    sel = dict(pts1=None if pts1 is None else pts1[:, None], pts2=None if pts2 is None else pts2[:, None],
               valid=None if valid is None else valid[:, None], K1=K1b, K2=K2b)
    R, t = select_pose(Rc, tc, R_gt_b, t_gt_b, rule, **sel)
    q, q_gt = rotation_to_quaternion(R), rotation_to_quaternion(R_gt_b)
    l_rot = _safe_norm(q - q_gt).clamp(max=c_r)  # (B, D)
    l_trans = _safe_norm(t - _unit(t_gt_b)).clamp(max=c_t)
    loss = (l_rot + lambda_rt * l_trans).mean()
    with torch.no_grad():
        er = rotation_error_deg(R, R_gt_b)
        et = translation_error_deg(t, t_gt_b.expand_as(t))
        stats = {
            "loss_rot": float(l_rot.mean()),
            "loss_trans": float(l_trans.mean()),
            "rot_err_deg": float(er.mean()),
            "trans_err_deg": float(et.mean()),
            "rot_err_deg_last": float(er[:, -1].mean()),
            "trans_err_deg_last": float(et[:, -1].mean()),
        }
    return loss, stats


def clamp_schedule(step: int, schedule: Sequence[dict]) -> tuple[float, float]:
    """The ``(c_r, c_t)`` active at ``step``: the entry with the largest ``from_step <= step``.

    Args:
        step: training iteration (>= 0).
        schedule: entries ``{"from_step": int, "c_r": float, "c_t": float}`` in any order, e.g.
            :data:`REFERENCE_CLAMP_SCHEDULE` (0.1/0.5, then 0.01/0.3 from 3000, 0.001/0.1 from 6000).

    Raises:
        ValueError: empty schedule, missing keys, duplicate ``from_step``, or no entry with
            ``from_step <= step``.
    """
    if not schedule:
        raise ValueError("clamp_schedule: empty schedule")
    for e in schedule:
        missing = {"from_step", "c_r", "c_t"} - set(e)
        if missing:
            raise ValueError(f"clamp_schedule: entry {e} lacks {sorted(missing)}")
    starts = [int(e["from_step"]) for e in schedule]
    if len(set(starts)) != len(starts):
        raise ValueError(f"clamp_schedule: duplicate from_step in {starts}")
    active = [e for e in schedule if int(e["from_step"]) <= step]
    if not active:
        raise ValueError(f"clamp_schedule: no entry applies at step {step} (first from_step {min(starts)})")
    e = max(active, key=lambda x: int(x["from_step"]))
    return float(e["c_r"]), float(e["c_t"])
