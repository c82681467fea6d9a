"""Keypoints from a SuperPoint heatmap: NMS, extraction, soft-argmax refinement, descriptor sampling.

Conventions: heatmaps are (B, 1, H, W); keypoints are (x, y) pixel coordinates (x = column) with
integer values at pixel centres; per-image results are lists of length B.
"""
from __future__ import annotations

from typing import Optional, Sequence

import cv2
import numpy as np
import torch
import torch.nn.functional as F


def _running_max(x: torch.Tensor, dim: int, radius: int) -> torch.Tensor:
    """Max over [i - radius, i + radius] along ``dim`` (clipped at the ends), by doubling: windows
    of width 1, 2, 4, ... w <= 2 radius + 1, then two overlapping width-w windows cover the rest."""
    n, k = x.shape[dim], 2 * radius + 1
    pad = [0, 0] * (x.ndim - 1 - dim) + [radius, radius]
    m = F.pad(x, pad, value=float("-inf"))  # (.., n + 2 radius, ..)
    w = 1
    while 2 * w <= k:
        length = m.shape[dim] - w
        m = torch.maximum(m.narrow(dim, 0, length), m.narrow(dim, w, length))
        w *= 2
    return torch.maximum(m.narrow(dim, 0, n), m.narrow(dim, k - w, n))


def window_max(x: torch.Tensor, radius: int) -> torch.Tensor:
    """Max over the (2 radius + 1)^2 window around each pixel (windows clipped at the border) of a
    floating-point (B, C, H, W) tensor; equals ``F.max_pool2d(x, 2 radius + 1, 1, radius)``.

    Separable and by doubling because torch's CPU max_pool2d is slow for large kernels: 0.13 ms
    instead of 6 ms for radius 4 on 128 x 416 (benchmarks/bench_nms.py), and NMS was the largest
    share of SuperPoint extraction.
    """
    return _running_max(_running_max(x, 3, radius), 2, radius)


def nms(heatmap: torch.Tensor, radius: int) -> torch.Tensor:
    """Exact greedy non-maximum suppression.

    Result equals the classic greedy NMS: visit pixels by decreasing score (ties broken by raster
    index, lower index first), keep a pixel unless a kept pixel lies within Chebyshev distance
    ``radius`` (|dx| <= radius and |dy| <= radius), and suppress it otherwise. Pixels with a value
    <= 0 are background: never kept and never suppress anything.

    Implementation: scores are replaced by their unique per-image rank so ties cannot occur. Each
    round keeps every undecided pixel that is the maximum among undecided pixels in its window
    (all higher pixels nearby are already suppressed, so greedy keeps it too), then marks every
    undecided pixel within radius of a newly kept one as suppressed. The best undecided pixel is
    always kept, so the loop terminates; each round is two window maxima. CPU tensors run it image
    by image with OpenCV's dilation (:func:`_greedy_kept_cpu`), other devices batched in torch
    (:func:`_greedy_kept_torch`); both keep the same pixels.

    Guarantees: kept pixels are pairwise more than ``radius`` apart, and every suppressed pixel
    has a kept pixel of higher or equal score within ``radius``.

    Args:
        heatmap: (B, 1, H, W) scores.
        radius: suppression radius in pixels (0 keeps every positive pixel).

    Returns:
        (B, 1, H, W): the heatmap at kept pixels, 0 elsewhere.
    """
    if heatmap.ndim != 4 or heatmap.shape[1] != 1:
        raise ValueError(f"expected a (B, 1, H, W) heatmap, got shape {tuple(heatmap.shape)}")
    if radius < 0:
        raise ValueError(f"radius must be >= 0, got {radius}")
    heat = heatmap.detach()
    if radius == 0 or heat.numel() == 0:
        return torch.where(heat > 0, heatmap, torch.zeros_like(heatmap))
    # OpenCV's dilation takes float32 / float64 maps; anything else keeps the torch path.
    on_cpu = heat.device.type == "cpu" and heat.dtype in (torch.float32, torch.float64)
    kept = _greedy_kept_cpu(heat, radius) if on_cpu else _greedy_kept_torch(heat, radius)
    return torch.where(kept, heatmap, torch.zeros_like(heatmap))


def _greedy_kept_torch(heat: torch.Tensor, radius: int) -> torch.Tensor:
    """(B, 1, H, W) bool: the pixels :func:`nms` keeps, on any device (rounds of window maxima)."""
    b, _, h, w = heat.shape
    n = h * w
    candidate = heat > 0
    # Unique rank per image among its candidates: m for the best of its m candidates down to 1
    # (stable sort: lower raster index wins ties); other pixels never enter a comparison. Sorting
    # only the candidates (a few thousand of 213k pixels on 256 x 832) is most of the NMS saved.
    flat = heat.reshape(b, n)
    rank_dtype = torch.float32 if n < 2**24 else torch.float64  # integers stay exact
    key = torch.zeros((b, n), device=heat.device, dtype=rank_dtype)
    for i in range(b):
        idx = torch.nonzero(flat[i] > 0, as_tuple=True)[0]  # ascending raster index
        order = torch.argsort(flat[i, idx], descending=True, stable=True)
        key[i, idx[order]] = torch.arange(len(idx), 0, -1, device=heat.device, dtype=rank_dtype)
    key = key.reshape(b, 1, h, w)
    background = torch.full_like(key, -1.0)

    undecided = candidate.clone()
    kept = torch.zeros_like(candidate)
    while bool(undecided.any()):
        k = torch.where(undecided, key, background)
        new = undecided & (window_max(k, radius) == k)
        kept |= new
        undecided &= window_max(new.to(rank_dtype), radius) <= 0  # drops the new ones too
    return kept


def _greedy_kept_cpu(heat: torch.Tensor, radius: int) -> torch.Tensor:
    """:func:`_greedy_kept_torch` for CPU tensors, image by image in NumPy with OpenCV's dilation as
    the window maximum (the same rounds on the same ranks, so the same pixels: 3-4x faster per
    256 x 832 map, where NMS was a sixth of a SuperPoint extraction). ``cv2.dilate`` with a
    constant -inf border takes the maximum over the window clipped at the image border, as
    :func:`window_max` does; on the 0/1 map of newly kept pixels it marks their neighbourhoods."""
    b, _, h, w = heat.shape
    n = h * w
    rank_dtype = np.float32 if n < 2**24 else np.float64
    window = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    maps = heat.reshape(b, h, w).numpy()
    kept = np.zeros((b, h, w), bool)
    for i in range(b):
        flat = maps[i].reshape(-1)
        idx = np.flatnonzero(flat > 0)  # ascending raster index
        order = np.argsort(-flat[idx], kind="stable")  # decreasing score, lower raster index first on ties
        key = np.full(n, -1.0, rank_dtype)  # -1: background, never the maximum of a window with a candidate
        key[idx[order]] = np.arange(len(idx), 0, -1, dtype=rank_dtype)
        key = key.reshape(h, w)
        undecided = key > 0
        while undecided.any():
            k = np.where(undecided, key, rank_dtype(-1.0))
            new = undecided & (cv2.dilate(k, window, borderType=cv2.BORDER_CONSTANT, borderValue=-np.inf) == k)
            kept[i] |= new
            undecided &= cv2.dilate(new.view(np.uint8), window, borderType=cv2.BORDER_CONSTANT, borderValue=0) == 0
    return torch.from_numpy(kept).reshape(b, 1, h, w)


def extract_keypoints(
    heatmap: torch.Tensor,
    radius: int,
    threshold: float,
    border: int,
    top_k: Optional[int],
) -> tuple[list[torch.Tensor], list[torch.Tensor]]:
    """Keypoints of each image: threshold, NMS, border removal, top-k.

    Pixels with score < ``threshold`` (or <= 0) are dropped before NMS, which gives the same result
    as dropping them after (a dropped pixel could only suppress lower-scored pixels, also dropped).
    Border pixels take part in NMS and are removed afterwards: a keypoint is kept only if
    border <= x < W - border and border <= y < H - border.

    Args:
        heatmap: (B, 1, H, W) scores.
        radius: NMS radius (Chebyshev, see :func:`nms`).
        threshold: minimum score (inclusive).
        border: number of pixels removed at each image side.
        top_k: keep at most this many highest scores; None or <= 0 keeps all.

    Returns:
        keypoints: list of B float tensors (K_b, 2), (x, y) integer-valued pixel coordinates, sorted
            by decreasing score (ties by raster index); scores: list of B tensors (K_b,).
    """
    if heatmap.ndim != 4 or heatmap.shape[1] != 1:
        raise ValueError(f"expected a (B, 1, H, W) heatmap, got shape {tuple(heatmap.shape)}")
    heat = heatmap.detach()
    _, _, h, w = heat.shape
    heat = torch.where(heat >= threshold, heat, torch.zeros_like(heat))
    heat = nms(heat, radius)
    if border > 0:
        mask = torch.zeros_like(heat, dtype=torch.bool)
        mask[..., border:h - border, border:w - border] = True
        heat = torch.where(mask, heat, torch.zeros_like(heat))

    keypoints, scores = [], []
    for hb in heat[:, 0]:  # one iteration per image, not per point
        flat = hb.reshape(-1)
        idx = torch.nonzero(flat > 0, as_tuple=True)[0]
        s = flat[idx]
        order = torch.argsort(s, descending=True, stable=True)
        if top_k is not None and top_k > 0:
            order = order[:top_k]
        idx, s = idx[order], s[order]
        xy = torch.stack([idx % w, torch.div(idx, w, rounding_mode="floor")], dim=1)
        keypoints.append(xy.to(torch.float32))
        scores.append(s)
    return keypoints, scores


def softargmax_refine(
    heatmap: torch.Tensor,
    keypoints: Sequence[torch.Tensor],
    patch: int = 5,
) -> list[torch.Tensor]:
    """Sub-pixel refinement: heatmap-weighted centroid of the patch x patch window of each keypoint.

    For a keypoint at integer pixel (x, y) the window holds pixels (x + dx, y + dy) with
    dx, dy in [-(patch // 2), patch // 2]; the result is (x, y) + sum(w * (dx, dy)) / sum(w), w the
    heatmap values. Windows crossing the image border are zero padded (outside pixels get weight
    0), so results stay inside the image. An all-zero window returns the integer point.
    Differentiable w.r.t. the heatmap (gather by advanced indexing).

    Args:
        heatmap: (B, 1, H, W) non-negative scores.
        keypoints: B tensors (K_b, 2) of (x, y) coordinates; they are rounded to integers.
        patch: odd window size.

    Returns:
        B tensors (K_b, 2) of refined (x, y), dtype of the heatmap.
    """
    if patch < 1 or patch % 2 == 0:
        raise ValueError(f"patch must be a positive odd integer, got {patch}")
    if heatmap.ndim != 4 or heatmap.shape[1] != 1 or len(keypoints) != heatmap.shape[0]:
        raise ValueError("expected a (B, 1, H, W) heatmap and B keypoint tensors")
    r = patch // 2
    padded = F.pad(heatmap[:, 0], (r, r, r, r))  # (B, H + 2r, W + 2r), zero padding
    d = torch.arange(-r, r + 1, device=heatmap.device)
    dy, dx = torch.meshgrid(d, d, indexing="ij")
    dx, dy = dx.reshape(-1), dy.reshape(-1)  # (P,), P = patch^2
    offsets = torch.stack([dx, dy], dim=1).to(heatmap.dtype)  # (P, 2)

    refined = []
    for b, kp in enumerate(keypoints):
        xy = torch.round(kp.to(heatmap.device)).long()  # (K, 2)
        # Padded coordinates of the window pixels: (K, P).
        cols = xy[:, :1] + r + dx[None, :]
        rows = xy[:, 1:] + r + dy[None, :]
        wgt = padded[b][rows, cols]  # (K, P)
        mass = wgt.sum(dim=1, keepdim=True)  # (K, 1)
        shift = (wgt @ offsets) / mass.clamp_min(torch.finfo(heatmap.dtype).tiny)
        refined.append(xy.to(heatmap.dtype) + shift)
    return refined


def sample_descriptors(
    desc_coarse: torch.Tensor,
    keypoints: Sequence[torch.Tensor],
    stride: int = 8,
) -> list[torch.Tensor]:
    """Bilinearly interpolated, L2-normalised descriptors at pixel positions.

    Mapping: coarse cell i covers pixels stride*i .. stride*i + stride - 1, so its centre is pixel
    u = stride*i + (stride - 1) / 2 (3.5 for stride 8); a pixel coordinate x therefore sits at the
    coarse coordinate (x - (stride - 1) / 2) / stride. With W = stride * Wc this is exactly
    grid_sample(align_corners=False) at the normalised coordinate (2 x + 1) / W - 1. Positions
    beyond the outermost cell centres are clamped to them (padding_mode="border").

    Args:
        desc_coarse: (B, D, Hc, Wc).
        keypoints: B tensors (K_b, 2) of (x, y) pixel coordinates (sub-pixel allowed).
        stride: pixels per coarse cell.

    Returns:
        B tensors (K_b, D), unit L2 norm.
    """
    if desc_coarse.ndim != 4 or len(keypoints) != desc_coarse.shape[0]:
        raise ValueError("expected (B, D, Hc, Wc) descriptors and B keypoint tensors")
    _, d, hc, wc = desc_coarse.shape
    size = torch.tensor([stride * wc, stride * hc], dtype=desc_coarse.dtype, device=desc_coarse.device)
    out = []
    for b, kp in enumerate(keypoints):
        if len(kp) == 0:
            out.append(desc_coarse.new_zeros((0, d)))
            continue
        grid = (2.0 * kp.to(desc_coarse) + 1.0) / size - 1.0  # (K, 2) in [-1, 1], (x, y) order
        s = F.grid_sample(
            desc_coarse[b:b + 1], grid[None, None], mode="bilinear", padding_mode="border", align_corners=False
        )  # (1, D, 1, K)
        out.append(F.normalize(s[0, :, 0].t(), p=2, dim=1))
    return out


def detection_scores(pred: np.ndarray, truth: np.ndarray, tol: float) -> tuple[int, int, int]:
    """(true positives, predictions, truths): a prediction is correct within ``tol`` px of a true point."""
    if len(pred) == 0 or len(truth) == 0:
        return 0, len(pred), len(truth)
    d = np.linalg.norm(pred[:, None] - truth[None], axis=-1)
    tp_pred = int((d.min(1) <= tol).sum())
    found = int((d.min(0) <= tol).sum())
    return min(tp_pred, found), len(pred), len(truth)
