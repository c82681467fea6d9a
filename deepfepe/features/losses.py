r"""SuperPoint training losses (detector cross-entropy and sparse descriptor hinge), as in DeepFEPE.

Conventions
-----------
* Images are ``(B, 1, H, W)`` with ``H`` and ``W`` divisible by :data:`CELL` (8);
  the coarse grid is ``Hc = H / 8`` by ``Wc = W / 8``.
* Keypoints are ``(x, y)`` pixel coordinates; integer values are pixel centres,
  so pixel ``(row y, col x)`` covers ``[x - 0.5, x + 0.5) x [y - 0.5, y + 0.5)``.
* Coarse cell ``(i, j)`` has its centre at pixel ``(8 j + 3.5, 8 i + 3.5)``.
* A homography ``H`` ``(B, 3, 3)`` maps image A to the warped image B:
  ``x_B ~ H x_A``.
* Detector logits are ``(B, 65, Hc, Wc)``: channel ``dy * 8 + dx`` is pixel
  ``(8 i + dy, 8 j + dx)`` of cell ``(i, j)``; channel 64 is the "no keypoint"
  dustbin. Coarse descriptors are ``(B, D, Hc, Wc)``, L2-normalised along ``D``.

Rules chosen here (the reference leaves them open)
--------------------------------------------------
* **Label map**: bilinear splat, clamp to ``[0, 1]``, then a sum-normalised
  Gaussian blur on the float map (zero padding, radius ``int(4 sigma + 0.5)``,
  like ``scipy.ndimage.gaussian_filter(mode="constant")``). The blur is a convex
  combination of values in ``[0, 1]``, so the result stays in ``[0, 1]``.
* **Dustbin**: ``max(0, 1 - m)`` where ``m`` is the cell's label mass, then each
  cell is normalised to sum 1. It is exactly 1 only in empty cells and 0 in any
  cell holding at least one whole keypoint; a cell holding a fraction of one
  (sub-pixel split or blur across a cell border) keeps that fraction as keypoint
  probability instead of turning a ``1e-6`` blur leak into a full keypoint.
* **Valid cells** (detector): a pixel is valid iff ``valid > 0.5``; by default a
  cell counts iff *all* of its 64 pixels are valid (``cell_rule="any"`` is
  available), since a partly invalid cell may hide keypoints of the true image.
* **Positives** (descriptor): every cell centre of A is warped into B; it is kept
  iff its warp is finite, it lies inside the hull of B's cell centres
  (``3.5 <= x <= W - 4.5``, same for ``y``) so that the bilinear sample is an
  interpolation, not an extrapolation, and the nearest pixel of ``valid_b`` is
  ``> 0.5``. Up to ``n_pos`` of them are drawn *per image*.
* **Negatives**: ``n_neg`` distinct cells of B drawn uniformly among those whose
  centre is farther than ``neg_min_dist`` (8 px: excludes the true cell and its
  4-neighbours; these also carry most of the bilinear weight of the positive)
  from the warped position. With fewer eligible cells than ``n_neg`` the missing
  ones are masked out.
"""
from __future__ import annotations

from typing import Any, Literal, Mapping, Sequence

import torch
import torch.nn.functional as F
from torch import Tensor

from deepfepe.fe_data.augment import gaussian_kernel1d
from deepfepe.fe_data.homography import warp_points
from deepfepe.features.keypoints import sample_descriptors

__all__ = [
    "CELL",
    "keypoint_label_map",
    "detector_targets",
    "detector_loss",
    "cell_centres",
    "sample_negative_cells",
    "descriptor_loss",
    "superpoint_loss",
]

CELL = 8
"""Side of a detector/descriptor cell in pixels."""

_CENTRE = (CELL - 1) / 2  # 3.5: pixel coordinate of a cell's centre within the cell


def keypoint_label_map(keypoints: Sequence[Tensor], height: int, width: int, sigma: float = 0.2) -> Tensor:
    """Soft keypoint label map of a batch: bilinear splat, clamp, Gaussian blur.

    Each keypoint ``(x, y)`` puts weight ``(1 - fx)(1 - fy)``, ``fx (1 - fy)``,
    ``(1 - fx) fy``, ``fx fy`` on pixels ``(x0, y0)``, ``(x0 + 1, y0)``,
    ``(x0, y0 + 1)``, ``(x0 + 1, y0 + 1)`` (``x0 = floor(x)``, ``fx = x - x0``);
    weight landing outside the image and non-finite keypoints are dropped.
    The splatted map is clamped to ``[0, 1]`` (coincident keypoints saturate)
    and then blurred with a sum-normalised Gaussian of std ``sigma`` pixels
    (zero padding). ``sigma = 0`` means no blur, so a keypoint on a pixel centre
    gives exactly 1 there; the output always stays within ``[0, 1]``.

    Args:
        keypoints: ``B`` tensors ``(K_b, 2)`` of ``(x, y)`` pixels (``K_b`` may be 0).
        height, width: image size ``H``, ``W``.
        sigma: blur std in pixels, ``>= 0``.

    Returns:
        ``(B, 1, H, W)`` float32 map (on the device of the first keypoint tensor).
    """
    if sigma < 0:
        raise ValueError(f"sigma must be >= 0, got {sigma}")
    device = keypoints[0].device if len(keypoints) else torch.device("cpu")
    out = torch.zeros(len(keypoints), height * width, dtype=torch.float32, device=device)
    for b, kp in enumerate(keypoints):
        kp = kp.detach().to(device=device, dtype=torch.float64).reshape(-1, 2)
        kp = kp[torch.isfinite(kp).all(dim=1)]
        x0, y0 = kp[:, 0].floor(), kp[:, 1].floor()
        fx, fy = kp[:, 0] - x0, kp[:, 1] - y0
        for ox, oy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
            xs, ys = x0 + ox, y0 + oy
            keep = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height) & (w > 0)
            idx = (ys[keep] * width + xs[keep]).long()
            out[b].index_put_((idx,), w[keep].float(), accumulate=True)
    out = out.clamp_(0.0, 1.0).view(len(keypoints), 1, height, width)
    if sigma > 0:
        r = int(4.0 * sigma + 0.5)  # scipy's truncation
        k = gaussian_kernel1d(2 * r + 1, sigma, torch.float64, device).to(out.dtype)
        out = F.conv2d(out, k.view(1, 1, 1, -1), padding=(0, r))  # along x
        out = F.conv2d(out, k.view(1, 1, -1, 1), padding=(r, 0))  # along y
        out = out.clamp_(0.0, 1.0)  # only removes float round-off
    return out


def detector_targets(label_map: Tensor) -> Tensor:
    """Per-cell target distributions over 64 pixel positions plus the dustbin.

    Args:
        label_map: ``(B, 1, H, W)`` soft labels in ``[0, 1]`` (:func:`keypoint_label_map`).

    Returns:
        ``(B, 65, Hc, Wc)``; channel ``dy * 8 + dx`` is pixel ``(dy, dx)`` of the
        cell, channel 64 the dustbin ``max(0, 1 - cell mass)``; each cell sums to 1
        (an empty cell is the pure dustbin).
    """
    cells = F.pixel_unshuffle(label_map.float(), CELL)  # (B, 64, Hc, Wc), channel dy * 8 + dx
    dustbin = (1.0 - cells.sum(dim=1, keepdim=True)).clamp_min(0.0)
    t = torch.cat([cells, dustbin], dim=1)
    return t / t.sum(dim=1, keepdim=True)  # the sum is max(mass, 1) >= 1: never a division by 0


def _valid_cells(valid: Tensor, rule: Literal["all", "any"]) -> Tensor:
    """``(B, 1, H, W)`` pixel mask -> ``(B, Hc, Wc)`` bool cell mask (pixel valid iff ``> 0.5``)."""
    px = F.pixel_unshuffle((valid > 0.5).float(), CELL)
    if rule == "all":
        return px.amin(dim=1) > 0
    if rule == "any":
        return px.amax(dim=1) > 0
    raise ValueError(f"cell_rule must be 'all' or 'any', got {rule!r}")


def detector_loss(
    logits: Tensor, label_map: Tensor, valid: Tensor | None = None, cell_rule: Literal["all", "any"] = "all"
) -> Tensor:
    """Cross-entropy between softmax(logits) over 65 channels and :func:`detector_targets`.

    Args:
        logits: ``(B, 65, Hc, Wc)`` detector head output.
        label_map: ``(B, 1, 8 Hc, 8 Wc)`` soft labels.
        valid: ``(B, 1, 8 Hc, 8 Wc)`` pixel mask (bool or float; valid iff ``> 0.5``), or None (all valid).
        cell_rule: a cell counts iff ``"all"`` (default) / ``"any"`` of its 64 pixels are valid.

    Returns:
        Scalar: ``-sum_c t_c log p_c`` averaged over valid cells (0, still
        attached to the graph, when no cell is valid).
    """
    b, c, hc, wc = logits.shape
    if c != CELL * CELL + 1 or label_map.shape != (b, 1, hc * CELL, wc * CELL):
        raise ValueError(f"logits {tuple(logits.shape)} and label_map {tuple(label_map.shape)} do not match")
    t = detector_targets(label_map).to(logits.device)
    z = logits.float()
    if valid is None:
        return -(t * F.log_softmax(z, dim=1)).sum(dim=1).mean()
    m = _valid_cells(valid.to(logits.device), cell_rule)
    # Zero ignored cells' logits before the softmax (not ce * m): an inf/NaN there
    # would otherwise reach the loss or its gradient as NaN.
    z = torch.where(m.unsqueeze(1), z, torch.zeros_like(z))
    ce = -(t * F.log_softmax(z, dim=1)).sum(dim=1)  # (B, Hc, Wc)
    return (ce * m).sum() / m.sum().clamp_min(1)


def cell_centres(hc: int, wc: int, device: torch.device | str | None = None, dtype: torch.dtype = torch.float32) -> Tensor:
    """Pixel ``(x, y)`` of all cell centres, row-major (cell ``(i, j)`` is row ``i * wc + j``): ``(hc * wc, 2)``."""
    ys, xs = torch.meshgrid(
        torch.arange(hc, device=device, dtype=dtype), torch.arange(wc, device=device, dtype=dtype), indexing="ij"
    )
    return torch.stack([xs.reshape(-1), ys.reshape(-1)], dim=1) * CELL + _CENTRE


def sample_negative_cells(
    points: Tensor, hc: int, wc: int, n_neg: int, min_dist: float, generator: torch.Generator
) -> tuple[Tensor, Tensor]:
    """Draw, for each position, ``n_neg`` distinct random cells whose centre is ``> min_dist`` px away.

    Uniform without replacement: the top-``k`` of i.i.d. uniform keys, with
    ineligible cells keyed below every eligible one.

    Args:
        points: ``(P, 2)`` pixel ``(x, y)`` of the true positions.
        hc, wc: coarse grid size.
        n_neg: negatives per position.
        min_dist: exclusion radius in pixels (strict: a cell exactly ``min_dist`` away is excluded).
        generator: source of randomness (its device is where the keys are drawn).

    Returns:
        ``idx`` ``(P, k)`` long flat cell indices (``i * wc + j``) and ``ok`` ``(P, k)``
        bool, False where fewer than ``k`` cells were eligible; ``k = min(n_neg, hc * wc)``.
    """
    n = hc * wc
    k = min(n_neg, n)
    keys = torch.rand(points.shape[0], n, generator=generator, device=generator.device).to(points.device)
    centres = cell_centres(hc, wc, points.device, points.dtype)
    far = torch.cdist(points, centres) > min_dist
    keys = torch.where(far, keys, torch.full_like(keys, -1.0))
    top, idx = keys.topk(k, dim=1)
    return idx, top >= 0


def descriptor_loss(
    desc_a: Tensor,
    desc_b: Tensor,
    H: Tensor,
    valid_b: Tensor | None,
    generator: torch.Generator,
    n_pos: int = 600,
    n_neg: int = 100,
    pos_margin: float = 1.0,
    neg_margin: float = 0.2,
    neg_min_dist: float = 8.0,
) -> tuple[Tensor, dict[str, Any]]:
    """Sparse hinge loss between coarse descriptors of A and of B at the warped cell centres.

    ``loss = mean(max(0, pos_margin - s_pos)) + sum(max(0, s_neg - neg_margin)) / (#non-zero + 1)``
    with ``s = d . d'``; positives/negatives are chosen as described in the module docstring.

    Args:
        desc_a, desc_b: ``(B, D, Hc, Wc)`` unit descriptors of A and of the warped image B.
        H: ``(B, 3, 3)`` homography, ``x_B ~ H x_A``.
        valid_b: ``(B, 1, 8 Hc, 8 Wc)`` valid pixels of B (``> 0.5``), or None.
        generator: the only source of randomness (positives subset, negatives).
        n_pos: positives drawn per image at most.
        n_neg: negatives per positive.
        pos_margin, neg_margin: hinge margins.
        neg_min_dist: negatives lie strictly farther than this (pixels) from the true position.

    Returns:
        Scalar loss (0, attached to the graph, when there is no positive) and stats:
        ``n_pos`` (int, whole batch), ``pos_term``, ``neg_term`` (floats),
        ``accuracy``: fraction of positives whose similarity beats every one of its
        negatives (NaN when ``n_pos == 0``).
    """
    bsz, d, hc, wc = desc_a.shape
    if desc_b.shape != desc_a.shape or H.shape != (bsz, 3, 3):
        raise ValueError(f"shapes do not match: desc_a {tuple(desc_a.shape)}, desc_b {tuple(desc_b.shape)}, H {tuple(H.shape)}")
    h, w = hc * CELL, wc * CELL
    dev = desc_a.device
    src = cell_centres(hc, wc, dev, torch.float64)
    flat_a = desc_a.reshape(bsz, d, hc * wc).transpose(1, 2)  # (B, N, D)
    flat_b = desc_b.reshape(bsz, d, hc * wc).transpose(1, 2)
    pos_s, neg_s, neg_ok = [], [], []
    for b in range(bsz):
        dst = warp_points(src, H[b].to(dev, torch.float64))  # (N, 2); inf / nan where sent to infinity
        inside = torch.isfinite(dst).all(dim=1)
        lo = _CENTRE
        inside &= (dst[:, 0] >= lo) & (dst[:, 0] <= w - 1 - lo) & (dst[:, 1] >= lo) & (dst[:, 1] <= h - 1 - lo)
        if valid_b is not None:
            # clamp first: dst of points not `inside` may be huge/NaN, and the index must stay legal
            px = dst.nan_to_num(0.0).round().clamp_(0, max(h, w)).long()
            px[:, 0].clamp_(max=w - 1)
            px[:, 1].clamp_(max=h - 1)
            inside &= valid_b[b, 0].to(dev)[px[:, 1], px[:, 0]] > 0.5
        cand = inside.nonzero().squeeze(1)
        if cand.numel() > n_pos:
            pick = torch.randperm(cand.numel(), generator=generator, device=generator.device)[:n_pos]
            cand = cand[pick.to(dev)]
        if cand.numel() == 0:
            continue
        p_b = dst[cand].to(desc_b.dtype)
        da = flat_a[b, cand]  # (P, D), exact: sources are cell centres
        db = sample_descriptors(desc_b[b:b + 1], [p_b], stride=CELL)[0]
        pos_s.append((da * db).sum(dim=1))
        idx, ok = sample_negative_cells(p_b, hc, wc, n_neg, neg_min_dist, generator)
        # Similarities to every cell of B, then the drawn ones: the same values as gathering the
        # (P, k, D) negative descriptors first, whose backward (an index_put over P k D entries)
        # was a third of a SuperPoint training step.
        neg_s.append((da @ flat_b[b].t()).gather(1, idx))
        neg_ok.append(ok)

    if not pos_s:
        zero = (desc_a.sum() + desc_b.sum()) * 0.0  # keeps backward() legal
        return zero, {"n_pos": 0, "pos_term": 0.0, "neg_term": 0.0, "accuracy": float("nan")}
    s_pos, s_neg, ok = torch.cat(pos_s), torch.cat(neg_s), torch.cat(neg_ok)
    pos_term = F.relu(pos_margin - s_pos).mean()
    hinge = torch.where(ok, F.relu(s_neg - neg_margin), torch.zeros_like(s_neg))
    neg_term = hinge.sum() / ((hinge > 0).sum() + 1)
    best_neg = torch.where(ok, s_neg, torch.full_like(s_neg, -torch.inf)).amax(dim=1)
    acc = (s_pos.detach() > best_neg.detach()).float().mean()
    stats = {
        "n_pos": int(s_pos.numel()),
        "pos_term": float(pos_term.detach()),
        "neg_term": float(neg_term.detach()),
        "accuracy": float(acc),
    }
    return pos_term + neg_term, stats


def superpoint_loss(
    out_a: Mapping[str, Tensor],
    out_b: Mapping[str, Tensor],
    labels_a: Tensor,
    labels_b: Tensor,
    valid_a: Tensor | None,
    valid_b: Tensor | None,
    H: Tensor,
    generator: torch.Generator,
    lambda_desc: float = 1.0,
    **desc_kwargs: Any,
) -> tuple[Tensor, dict[str, Any]]:
    """SuperPoint pair loss: ``det(A) + det(B) + lambda_desc * desc(A, B)``.

    Args:
        out_a, out_b: network outputs with ``"logits"`` ``(B, 65, Hc, Wc)`` and
            ``"desc_coarse"`` ``(B, D, Hc, Wc)`` for image A and warped image B.
        labels_a, labels_b: ``(B, 1, H, W)`` label maps (:func:`keypoint_label_map`).
        valid_a, valid_b: ``(B, 1, H, W)`` valid-pixel masks or None.
        H: ``(B, 3, 3)``, ``x_B ~ H x_A``.
        generator: randomness of the descriptor sampling.
        lambda_desc: descriptor loss weight.
        **desc_kwargs: forwarded to :func:`descriptor_loss` (n_pos, n_neg, margins, neg_min_dist).

    Returns:
        Total scalar and parts: ``det``, ``det_warp``, ``desc`` (detached tensors,
        ``total == det + det_warp + lambda_desc * desc``) plus the descriptor stats.
    """
    det = detector_loss(out_a["logits"], labels_a, valid_a)
    det_warp = detector_loss(out_b["logits"], labels_b, valid_b)
    desc, stats = descriptor_loss(out_a["desc_coarse"], out_b["desc_coarse"], H, valid_b, generator, **desc_kwargs)
    total = det + det_warp + lambda_desc * desc
    return total, {"det": det.detach(), "det_warp": det_warp.detach(), "desc": desc.detach(), **stats}
