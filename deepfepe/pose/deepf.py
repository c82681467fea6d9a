r"""DeepF: learned, iteratively re-weighted eight-point estimation of the fundamental matrix.

A point-wise network (PointNet-like, 1x1 ``Conv1d`` over the ``N`` correspondences) predicts one
logit per correspondence; a softmax over the *valid* correspondences turns the logits into weights
and :func:`deepfepe.geometry.weighted_eight_point` solves the weighted least-squares problem for
``F``. This is repeated ``D = iterations`` times; every pass after the first also sees the current
weights and the residuals of the current estimate, so the network can refine its weights (paper
Sec. "Pose Estimation"). All ``D`` estimates are returned for the losses.

Coordinates
    Pixels ``(x, y)`` with ``x`` the column. The network inputs and the residuals use coordinates
    normalised to ``[-1, 1]`` by the image size ``(h, w)``, exactly as the reference
    (``NormalizeAndExpand_HW``):

    .. math::  x_n = 2 x / w - 1, \qquad y_n = 2 y / h - 1

    i.e. :math:`[x_n, y_n, 1]^\top = T [x, y, 1]^\top` with
    ``T = [[2/w, 0, -1], [0, 2/h, -1], [0, 0, 1]]`` (:func:`normalization_matrix`); the same
    ``T`` for both images of a pair. A fundamental matrix in these coordinates is
    :math:`F_n = T^{-\top} F T^{-1}` (:func:`fundamental_to_normalized`). (The reference feeds
    ``(x_n + 1) / 2`` to the network; the first convolution is affine and followed by an instance
    norm, so the two are equivalent.)

Network (one per role, as in the reference: ``net_init`` for pass 1, ``net_iter`` shared by passes
2..D)
    ``Conv1d(C, 64) - IN - LReLU - Conv1d(64, 128) - IN - LReLU - Conv1d(128, 1024) - IN - LReLU -
    Conv1d(1024, 512) - IN - LReLU - Conv1d(512, 256) - IN - LReLU - Conv1d(256, 1)`` with kernel
    size 1, affine instance norm (IN) and LeakyReLU(0.01); every hidden width is multiplied by
    ``width``, rounded, and at least 8. The instance norm is the only place where points interact
    (it provides the global context); it is a :class:`MaskedInstanceNorm1d` whose statistics use the
    valid points only, and the network runs on the valid points alone (packed, see
    :class:`PointwiseWeightNet`), so padding rows (whatever their coordinates, NaN included) never
    change the valid outputs.

Input channels
    * pass 1 (``C = 4``, or 5 with ``score_input``): ``x1_n, y1_n, x2_n, y2_n`` and, with
      ``score_input``, the match score of the correspondence (the cache's ``score``, higher is
      better; DFE feeds such side information too, the paper does not);
    * passes 2..D (``C + 3``): the pass-1 channels, the current weight divided by its largest value
      over the sample's valid points (in ``[0, 1]``, see below), the symmetric epipolar distance of
      the current estimate (sum of both point-to-line distances,
      :func:`deepfepe.geometry.symmetric_epipolar_distance`) and the absolute algebraic residual
      :math:`|\hat x_{2}^\top F_n \hat x_{1}|`. Both residuals are computed in the ``[-1, 1]``
      coordinates, with :math:`F_n` rescaled to unit Frobenius norm (the algebraic residual depends
      on the scale of ``F``), as the reference computes its ``epi_res`` on ``[-1, 1]`` points.
      (The reference's second residual is the weighted, row-normalised design-matrix residual in
      Hartley coordinates; we use the unweighted algebraic residual because the weight is already a
      separate channel.)

    ``residual_features`` picks how the residuals are fed. ``"clamped"`` (the reference): the
    symmetric distance clamped at ``residual_clamp`` and the raw algebraic residual. ``"log"``: the
    logarithm of both, clamped at ``residual_clamp`` and floored at :data:`LOG_EPS`. Inliers sit at
    1e-3..1e-2 normalised units and outliers up to the clamp, so after the instance norm a linear
    feature separates a 0.3 px inlier from a 3 px outlier by hundredths of a standard deviation; the
    log separates them by about one.

    ``detach_passes`` decides where gradients flow. ``False`` (the reference): through the residual
    features and the weights into every earlier solve, a chain of ``D`` SVDs. ``True``: each pass
    takes the previous estimate as a constant and is trained to improve on it. On the default
    profile the full chain made the loss curve chaotic (a weight change in pass 1 moves the inputs
    of every later pass), and detaching made training converge within the step budget
    (``docs/learned-pipeline.md`` has the measurements).

    Why ``w / max(w)``: the softmax runs over the valid points only, so the raw weight scales like
    ``1 / N_valid``. Fed raw (the reference feeds it raw, but over a fixed N), a model trained on
    pairs with about 340 valid matches failed on pairs with 500 or 150: on the default profile's
    test split its median translation error was 3.3 deg at 350-400 matches and 37 deg above 500.
    Dividing by the maximum removes the ``N`` dependence and stays bounded; ``N w`` (and
    ``log1p(N w)``) is ``N``-free too but unbounded, and the instance norm turned its few large
    values into huge z-scores: the weights of a width-0.25 model collapsed onto one or two points
    within a few Adam steps on the synthetic outlier problem of ``tests/test_deepf.py``.

Solver
    Weights: masked softmax over the valid points (``-inf`` logits at invalid points, computed in
    float64 so that no valid weight underflows to zero), exactly 0 at invalid points and summing
    to 1 over the valid ones. ``F`` is solved by :func:`weighted_eight_point` on the **pixel**
    coordinates (weighted Hartley normalisation, guarded SVD backward, rank 2), so the returned
    ``F`` is the solver's output unchanged: unit Frobenius norm, largest-magnitude entry positive,
    :math:`x_2^\top F x_1 = 0` in pixels. Invalid rows are given the image centre as coordinates
    before the solve (weight 0, so they do not enter the solution, and non-finite padding cannot
    trip the solver's input checks). The solver is called with ``eps=0, rank_tol=0``: a weighting
    concentrated on a few points (which a network may produce during training) yields a poor but
    finite ``F`` (and finite, guarded gradients) instead of a ``GeometryError``; only exactly
    degenerate input (e.g. all valid points identical) still raises.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn.functional as nnf
from torch import Tensor, nn

from deepfepe.checkpoint_files import device, load_checkpoint
from deepfepe.geometry import algebraic_residual, symmetric_epipolar_distance, weighted_eight_point

__all__ = [
    "DeepF",
    "MaskedInstanceNorm1d",
    "PointwiseWeightNet",
    "REFERENCE_WIDTHS",
    "fundamental_to_normalized",
    "length_chunks",
    "masked_softmax",
    "normalization_matrix",
    "normalize_points",
    "scaled_widths",
]

# Hidden widths of the reference weight estimator (DeepF / DeepFEPE ``ErrorEstimator``) at width 1.0.
REFERENCE_WIDTHS: tuple[int, ...] = (64, 128, 1024, 512, 256)
MIN_POINTS = 8  # the eight-point solver needs at least 8 correspondences


INFERENCE_CHUNK = 16  # pairs per forward pass at inference (see length_chunks)


def length_chunks(n_valid: np.ndarray, size: int = INFERENCE_CHUNK) -> list[np.ndarray]:
    """Indices ``0..P-1`` in chunks of ``size`` pairs, by increasing valid count ``n_valid`` (P,).

    Each chunk is then trimmed to its own longest pair: the padding is small, and a chunk's
    activations stay in the CPU caches. On the SIFT test cache (up to 763 matches per pair) one
    forward pass over 256 pairs took 19 s, the same pairs in sorted chunks of 16 took 2.8 s.
    Every pair's output depends only on its own valid points (the masked norms), so the chunking
    changes nothing but float rounding.
    """
    order = np.argsort(np.asarray(n_valid), kind="stable")
    return [order[s:s + size] for s in range(0, len(order), size)]


# ----------------------------------------------------------------------------- normalisation


def _hw(image_size: Tensor, dtype: torch.dtype, device: torch.device) -> tuple[Tensor, Tensor]:
    """(B, 2) (h, w) int or float tensor -> (h, w), each (B,) in ``dtype``."""
    if not isinstance(image_size, Tensor) or image_size.dim() != 2 or image_size.shape[-1] != 2:
        shape = tuple(image_size.shape) if isinstance(image_size, Tensor) else type(image_size).__name__
        raise ValueError(f"image_size must be a (B, 2) tensor of (h, w), got {shape}")
    s = image_size.to(device=device, dtype=dtype)
    if not bool((s > 0).all()):
        raise ValueError("image_size must be positive")
    return s[:, 0], s[:, 1]


def normalization_matrix(image_size: Tensor, dtype: torch.dtype = torch.float32,
                         device: torch.device | None = None) -> Tensor:
    r"""Pixel -> ``[-1, 1]`` similarity of each pair: ``T = [[2/w, 0, -1], [0, 2/h, -1], [0, 0, 1]]``.

    Args:
        image_size: ``(B, 2)`` image ``(h, w)`` (int or float).
        dtype, device: of the result (device defaults to ``image_size``'s).

    Returns:
        ``T`` of shape ``(B, 3, 3)``; ``[x_n, y_n, 1]^T = T [x, y, 1]^T``.
    """
    device = image_size.device if device is None else device
    h, w = _hw(image_size, dtype, device)
    z, o = torch.zeros_like(h), torch.ones_like(h)
    return torch.stack([
        torch.stack([2.0 / w, z, -o], -1),
        torch.stack([z, 2.0 / h, -o], -1),
        torch.stack([z, z, o], -1),
    ], -2)


def normalize_points(pts: Tensor, image_size: Tensor) -> Tensor:
    """Pixels ``(B, N, 2)`` -> ``[-1, 1]`` coordinates ``(2x/w - 1, 2y/h - 1)``, shape ``(B, N, 2)``."""
    h, w = _hw(image_size, pts.dtype, pts.device)
    scale = torch.stack([2.0 / w, 2.0 / h], -1)[:, None, :]  # (B, 1, 2)
    return pts * scale - 1.0


def fundamental_to_normalized(F: Tensor, image_size: Tensor, unit: bool = True) -> Tensor:
    r"""Pixel fundamental(s) -> ``[-1, 1]`` coordinates: :math:`F_n = T^{-\top} F T^{-1}`.

    Args:
        F: ``(B, 3, 3)`` or ``(B, D, 3, 3)`` pixel fundamentals (:math:`x_2^\top F x_1 = 0`).
        image_size: ``(B, 2)`` (h, w), the same ``T`` for both images.
        unit: rescale the result to unit Frobenius norm (differentiably).

    Returns:
        ``F_n`` with the shape of ``F``, such that :math:`\hat x_2^\top F_n \hat x_1 = x_2^\top F x_1`
        (before the optional rescaling) for normalised points :math:`\hat x = T x`.
    """
    h, w = _hw(image_size, F.dtype, F.device)
    z, o = torch.zeros_like(h), torch.ones_like(h)
    T_inv = torch.stack([  # inverse of normalization_matrix: x = (x_n + 1) w / 2
        torch.stack([w / 2, z, w / 2], -1),
        torch.stack([z, h / 2, h / 2], -1),
        torch.stack([z, z, o], -1),
    ], -2)
    if F.dim() == 4:
        T_inv = T_inv[:, None]
    Fn = T_inv.transpose(-1, -2) @ F @ T_inv
    if unit:
        Fn = Fn / torch.linalg.matrix_norm(Fn, keepdim=True).clamp_min(torch.finfo(Fn.dtype).tiny)
    return Fn


def masked_softmax(logits: Tensor, valid: Tensor, dtype: torch.dtype = torch.float64) -> Tensor:
    """Softmax over the last dim restricted to ``valid`` (exact zeros elsewhere), computed in ``dtype``.

    Args:
        logits: ``(B, N)``.
        valid: ``(B, N)`` bool; every row needs at least one True.

    Returns:
        ``(B, N)`` weights in ``dtype``, summing to 1 over the valid entries of each row.
    """
    z = logits.to(dtype).masked_fill(~valid, float("-inf"))
    return torch.softmax(z, dim=-1)


# ----------------------------------------------------------------------------- network


class MaskedInstanceNorm1d(nn.Module):
    """Instance norm over the points of ``(B, C, N)`` features using only the valid points.

    Per sample and channel: ``(x - mean) / sqrt(var + eps)`` with the (biased) mean and variance of
    the valid points, then a learned per-channel affine map (as ``nn.InstanceNorm1d(C,
    affine=True)``, to which it reduces when every point is valid). Invalid rows of the output are
    exactly 0, so they stay finite and inert.
    """

    def __init__(self, channels: int, eps: float = 1e-5) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(channels))
        self.bias = nn.Parameter(torch.zeros(channels))

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        """x ``(B, C, N)``; mask ``(B, 1, N)`` bool. Returns ``(B, C, N)``."""
        m = mask.to(x.dtype)
        cnt = m.sum(-1, keepdim=True).clamp_min(1.0)
        mean = (x * m).sum(-1, keepdim=True) / cnt
        d = (x - mean).mul_(m)  # exactly 0 at invalid points (even where x is not finite, it was zeroed upstream)
        var = (d * d).sum(-1, keepdim=True) / cnt
        scale = torch.rsqrt(var + self.eps) * self.weight[:, None]  # (B, C, 1)
        # bias * m keeps invalid rows at exactly 0; one fused multiply-add over (B, C, N).
        return torch.addcmul(self.bias[:, None] * m, d, scale)

    def packed(self, x: Tensor, counts: Sequence[int]) -> Tensor:
        """The same norm on packed points: x ``(T, C)`` holds the valid points of every sample, sample
        after sample, ``counts[b]`` rows for sample ``b`` (``sum(counts) == T``). Returns ``(T, C)``.

        Each sample is a ``batch_norm`` over its rows (batch statistics, biased variance: the
        instance norm of its valid points), whose forward and backward are single fused kernels;
        the padded form's masked arithmetic made about 85 memory-bound passes over the
        ``(B, 256, N)`` activations and was most of a DeepF training step. A sample of one point is
        its own mean, so its output is the bias (as in the padded form).
        """
        segs = [nnf.batch_norm(s, None, None, self.weight, self.bias, True, 0.0, self.eps) if s.shape[0] > 1
                else self.bias.expand(s.shape[0], -1) for s in torch.split(x, list(counts))]
        return torch.cat(segs) if len(segs) > 1 else segs[0].contiguous()


def scaled_widths(width: float, base: Sequence[int] = REFERENCE_WIDTHS) -> list[int]:
    """Hidden widths ``round(width * c)``, at least 8 each."""
    if not width > 0:
        raise ValueError(f"width must be positive, got {width}")
    return [max(8, int(round(width * c))) for c in base]


class PointwiseWeightNet(nn.Module):
    """Per-correspondence logit network: 1x1 convolutions, masked instance norm, LeakyReLU.

    ``forward(x (B, C, N), valid (B, N) bool) -> logits (B, N)``; the logits at invalid points are
    0 and meaningless (the caller masks them).

    The parameters are 1x1 ``Conv1d`` layers (the reference's layout, so checkpoints keep their
    keys), but the forward pass packs the valid points of the batch into one ``(T, C)`` matrix:
    each layer is then one matrix product over real points only (no padding computed) and each
    norm a fused per-sample ``batch_norm`` (:meth:`MaskedInstanceNorm1d.packed`). On 8 pairs of
    up to 384 matches this is a third faster forward and backward than the padded masked form,
    which gives the same outputs up to float rounding (``tests/test_deepf.py``).
    """

    def __init__(self, in_channels: int, widths: Sequence[int]) -> None:
        super().__init__()
        self.in_channels = in_channels
        chans = [in_channels, *widths]
        self.convs = nn.ModuleList(nn.Conv1d(a, b, kernel_size=1) for a, b in zip(chans[:-1], chans[1:]))
        self.norms = nn.ModuleList(MaskedInstanceNorm1d(b) for b in chans[1:])
        self.head = nn.Conv1d(chans[-1], 1, kernel_size=1)

    def forward(self, x: Tensor, valid: Tensor) -> Tensor:
        b, _, n = x.shape
        h = x.transpose(1, 2)[valid]  # (T, C), sample after sample; padding (NaN/inf too) never enters
        counts = valid.sum(1).tolist()
        for conv, norm in zip(self.convs, self.norms):
            h = nnf.leaky_relu_(norm.packed(nnf.linear(h, conv.weight[:, :, 0], conv.bias), counts), 0.01)
        out = nnf.linear(h, self.head.weight[:, :, 0], self.head.bias)[:, 0]
        return out.new_zeros(b, n).masked_scatter(valid, out)

    def forward_padded(self, x: Tensor, valid: Tensor) -> Tensor:
        """The padded form of :meth:`forward` (masked norms over ``(B, C, N)``): the same logits at
        valid points up to float rounding; kept as the reference the packed form is tested against."""
        mask = valid[:, None, :]
        h = torch.where(mask, x, torch.zeros_like(x))  # padding may hold NaN/inf: never let it in
        for conv, norm in zip(self.convs, self.norms):
            h = nnf.leaky_relu(norm(conv(h), mask), 0.01)
        return self.head(h)[:, 0, :]


RESIDUAL_FEATURES = ("clamped", "log")
LOG_EPS = 1.0e-4  # floor of the log residual features, in [-1, 1] units (~0.02 px at 416 px width)
# Share of each sample's weight spread uniformly over its valid points. A softmax that puts all its
# mass on one point makes the weighted Hartley spread ~0 and its scale overflow (F comes back 0);
# 1e-6 of the mass keeps the spread of all the points in the statistics and moves a typical
# weighting (~1/300 per point) by a relative 1e-4.
UNIFORM_WEIGHT_SHARE = 1.0e-6


class DeepF(nn.Module):
    """DeepF fundamental-matrix estimator (see the module docstring for every design choice).

    Args:
        width: multiplier of the reference hidden widths 64-128-1024-512-256 (rounded, >= 8).
        iterations: number ``D`` of weight/solve passes (reference: 5).
        residual_clamp: clamp of the symmetric epipolar distance feature, in ``[-1, 1]``
            coordinates (reference: 0.5).
        score_input: also feed each correspondence's match score (higher is better; the cache's
            ``score``) to every pass, as DFE feeds its side information.
        residual_features: how passes 2..D see the residuals of the previous estimate:
            ``"clamped"`` (the reference: the symmetric distance clamped at ``residual_clamp`` and
            the raw algebraic residual) or ``"log"`` (the logarithm of both, each clamped at
            ``residual_clamp`` and floored at :data:`LOG_EPS`).
        detach_passes: passes 2..D take the previous estimate and weights as constants, so no
            gradient flows back through the earlier solves (each pass is trained to improve on its
            input; the reference backpropagates through the whole chain).
    """

    def __init__(self, width: float = 1.0, iterations: int = 5, residual_clamp: float = 0.5, score_input: bool = False,
                 residual_features: str = "clamped", detach_passes: bool = False) -> None:
        super().__init__()
        if int(iterations) < 1:
            raise ValueError(f"iterations must be >= 1, got {iterations}")
        if not residual_clamp > 0:
            raise ValueError(f"residual_clamp must be positive, got {residual_clamp}")
        if residual_features not in RESIDUAL_FEATURES:
            raise ValueError(f"residual_features must be one of {RESIDUAL_FEATURES}, got {residual_features!r}")
        self.width = float(width)
        self.iterations = int(iterations)
        self.residual_clamp = float(residual_clamp)
        self.score_input = bool(score_input)
        self.residual_features = residual_features
        self.detach_passes = bool(detach_passes)
        widths = scaled_widths(width)
        c = 4 + int(self.score_input)
        self.net_init = PointwiseWeightNet(c, widths)
        # Passes 2..D share one network (the reference's ``update_weights``); absent when D = 1.
        self.net_iter = PointwiseWeightNet(c + 3, widths) if self.iterations > 1 else None

    def _residuals(self, F_prev: Tensor, image_size: Tensor, x1n: Tensor, x2n: Tensor) -> tuple[Tensor, Tensor]:
        """(B, N) symmetric and algebraic residual features of the previous pixel estimate ``F_prev``
        (B, 3, 3) at the normalised points ``x1n, x2n`` (B, N, 2)."""
        Fn = fundamental_to_normalized(F_prev, image_size)
        sym = symmetric_epipolar_distance(Fn, x1n, x2n).clamp(max=self.residual_clamp)
        alg = algebraic_residual(Fn, x1n, x2n)
        if self.residual_features == "log":
            # Inliers sit at 1e-3..1e-2, outliers up to the clamp: a log spreads them apart where the
            # instance norm of a linear feature squeezed them into a few hundredths of a deviation.
            return torch.log(sym + LOG_EPS), torch.log(alg.clamp(max=self.residual_clamp) + LOG_EPS)
        return sym, alg

    def forward(self, pts1: Tensor, pts2: Tensor, valid: Tensor, image_size: Tensor, score: Tensor | None = None) -> dict[str, Tensor]:
        """Estimate ``F`` from correspondences.

        Args:
            pts1, pts2: ``(B, N, 2)`` pixel coordinates in images 1 and 2 (floating point).
            valid: ``(B, N)`` bool, False for padding (any coordinates there, even non-finite).
            image_size: ``(B, 2)`` image ``(h, w)``, float or int.
            score: ``(B, N)`` match scores, required when the model was built with ``score_input``
                (ignored otherwise).

        Returns:
            ``{"F": (B, D, 3, 3), "weights": (B, D, N), "logits": (B, D, N)}``: the pixel fundamental
            of each pass (unit Frobenius norm, largest-magnitude entry positive,
            :math:`x_2^\\top F x_1 = 0`), the weights it was solved with (0 at invalid points, summing
            to 1 over the valid ones), both in the dtype of ``pts1``, and the network's logits
            (meaningless at invalid points; for the weight loss).

        Raises:
            ValueError: bad shapes, a missing ``score``, or a sample with fewer than 8 valid
                correspondences; :class:`deepfepe.geometry.GeometryError` (a ``ValueError``) from the
                solver only for exactly degenerate input (e.g. all valid points identical);
                near-degenerate weightings return a poor but finite ``F``.
        """
        if pts1.dim() != 3 or pts1.shape[-1] != 2 or pts1.shape != pts2.shape:
            raise ValueError(f"pts1, pts2 must both be (B, N, 2), got {tuple(pts1.shape)}, {tuple(pts2.shape)}")
        B, N, _ = pts1.shape
        if tuple(valid.shape) != (B, N) or valid.dtype != torch.bool:
            raise ValueError(f"valid must be a (B, N) = ({B}, {N}) bool tensor, got {tuple(valid.shape)} {valid.dtype}")
        if tuple(image_size.shape) != (B, 2):
            raise ValueError(f"image_size must be (B, 2) = ({B}, 2), got {tuple(image_size.shape)}")
        if self.score_input and (score is None or tuple(score.shape) != (B, N)):
            got = "none" if score is None else tuple(score.shape)
            raise ValueError(f"this DeepF takes match scores (score_input): pass score of shape ({B}, {N}), got {got}")
        n_valid = valid.sum(-1)
        if bool((n_valid < MIN_POINTS).any()):
            bad = torch.nonzero(n_valid < MIN_POINTS).reshape(-1).tolist()
            raise ValueError(f"DeepF: batch element(s) {bad} have fewer than {MIN_POINTS} valid correspondences")
        dtype = pts1.dtype
        h, w = _hw(image_size, dtype, pts1.device)
        vmask = valid[..., None]

        # Padding: image centre in pixels (weight 0 in the solver), 0 in normalised coordinates.
        centre = torch.stack([w / 2, h / 2], -1)[:, None, :].expand(B, N, 2)
        p1 = torch.where(vmask, pts1, centre)
        p2 = torch.where(vmask, pts2, centre)
        x1n = torch.where(vmask, normalize_points(p1, image_size), torch.zeros_like(p1))
        x2n = torch.where(vmask, normalize_points(p2, image_size), torch.zeros_like(p2))
        inputs = [x1n, x2n]
        if self.score_input:
            inputs.append(torch.where(valid, score.to(dtype), torch.zeros_like(score, dtype=dtype))[..., None])
        coords = torch.cat(inputs, -1).transpose(1, 2)  # (B, 4 [+1], N)

        Fs: list[Tensor] = []
        Ws: list[Tensor] = []
        Ls: list[Tensor] = []
        logits = self.net_init(coords, valid)
        for d in range(self.iterations):
            if d > 0:
                F_prev, w_prev = (Fs[-1].detach(), Ws[-1].detach()) if self.detach_passes else (Fs[-1], Ws[-1])
                sym, alg = self._residuals(F_prev, image_size, x1n, x2n)
                # Weight relative to the sample's largest: free of N_valid (see the module docstring).
                w_rel = w_prev / w_prev.amax(-1, keepdim=True).clamp_min(torch.finfo(dtype).tiny)
                feats = torch.cat([coords, torch.stack([w_rel, sym, alg], 1)], 1)  # (B, 7 [+1], N)
                feats = torch.where(valid[:, None, :], feats, torch.zeros_like(feats))
                logits = self.net_iter(feats, valid)
            weights = masked_softmax(logits, valid)  # float64, exact zeros at padding
            weights = (1.0 - UNIFORM_WEIGHT_SHARE) * weights + UNIFORM_WEIGHT_SHARE * valid / n_valid[:, None]
            # eps=0, rank_tol=0: a peaky (near-degenerate) weighting gives a poor F, not an exception.
            F = weighted_eight_point(p1, p2, weights, eps=0.0, rank_tol=0.0)  # pixels, dtype of p1
            Fs.append(F)
            Ws.append(weights.to(dtype))
            Ls.append(logits)
        return {"F": torch.stack(Fs, 1), "weights": torch.stack(Ws, 1), "logits": torch.stack(Ls, 1)}


def trimmed_length(valid: torch.Tensor | np.ndarray) -> int:
    """Length N' such that columns N'.. of ``valid`` (B, N) are invalid in every row (at least 1)."""
    any_valid = np.asarray(valid).any(axis=0)
    idx = np.flatnonzero(any_valid)
    return int(idx[-1]) + 1 if len(idx) else 1


def make_model(cfg: Mapping[str, Any]) -> DeepF:
    """DeepF with the ``pe.model`` settings (width, passes, residual_clamp, score_input, residual_features)."""
    m = cfg["model"]
    return DeepF(width=float(m["width"]), iterations=int(m["passes"]), residual_clamp=float(m["residual_clamp"]),
                 score_input=bool(m["score_input"]), residual_features=str(m["residual_features"]),
                 detach_passes=bool(m["detach_passes"]))


def load_deepf(params: Mapping[str, Any], path: str | Path) -> tuple[DeepF, torch.device]:
    """A trained DeepF checkpoint (``pe.model`` settings) on the training device, in eval mode."""
    dev = device()
    m = make_model({"model": params["pe"]["model"]})
    load_checkpoint(path, m)
    return m.to(dev).eval(), dev
