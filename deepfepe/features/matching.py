"""Mutual nearest-neighbour matching and a SuperPoint extractor with the Sift duck-type.

:class:`SuperPointExtractor` offers ``detect(image) -> Keypoints`` and ``match(a, b) -> Matches``
like :class:`deepfepe.features.sift.Sift`, so the correspondence cache can use either. For
SuperPoint, ``Matches.ratio`` holds the descriptor distance divided by 2,
sqrt(2 - 2 d1.d2) / 2 in [0, 1] (lower is better), so ``fixed_size`` keeps the closest matches and
its score 1 - ratio lies in [0, 1].
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from deepfepe.features.keypoints import extract_keypoints, sample_descriptors, softargmax_refine
from deepfepe.features.scaling import resize_images, scaled_pixels, scaled_size, to_frame
from deepfepe.features.sift import NO_MATCHES, Keypoints, Matches, to_gray
from deepfepe.features.superpoint import CELL, InferenceSuperPoint, SuperPoint, heatmap_from_logits


def descriptor_distance(desc1: torch.Tensor, desc2: torch.Tensor) -> torch.Tensor:
    """Euclidean distance of unit descriptors, sqrt(2 - 2 d1.d2): (K1, D), (K2, D) -> (K1, K2)."""
    return torch.sqrt((2.0 - 2.0 * desc1 @ desc2.t()).clamp_min(0.0))


def mutual_nn_match(
    desc1: torch.Tensor,
    desc2: torch.Tensor,
    max_distance: float = 1.0,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Two-way nearest neighbours of L2-normalised descriptors.

    Pair (i, j) is kept if j is the nearest neighbour of i in desc2, i is the nearest neighbour of
    j in desc1 (ties: lowest index) and sqrt(2 - 2 d1_i.d2_j) < max_distance.

    Args:
        desc1: (K1, D) unit descriptors.
        desc2: (K2, D) unit descriptors.
        max_distance: strict upper bound on the distance (in [0, 2] for unit vectors).

    Returns:
        idx1 (M,), idx2 (M,) long indices sorted by idx1, dist (M,) their distances.
    """
    if desc1.ndim != 2 or desc2.ndim != 2 or desc1.shape[1] != desc2.shape[1]:
        raise ValueError(f"expected (K1, D) and (K2, D) descriptors, got {tuple(desc1.shape)}, {tuple(desc2.shape)}")
    device = desc1.device
    if len(desc1) == 0 or len(desc2) == 0:
        empty = torch.zeros(0, dtype=torch.long, device=device)
        return empty, empty.clone(), torch.zeros(0, dtype=desc1.dtype, device=device)
    dist = descriptor_distance(desc1, desc2)  # (K1, K2)
    nn12 = dist.argmin(dim=1)  # (K1,)
    nn21 = dist.argmin(dim=0)  # (K2,)
    idx1 = torch.arange(len(desc1), device=device)
    d = dist[idx1, nn12]
    keep = (nn21[nn12] == idx1) & (d < max_distance)
    return idx1[keep], nn12[keep], d[keep]


def shift_averaged_heatmap(
    network: nn.Module,
    images: torch.Tensor,
    shifts: Sequence[Sequence[int]] = (),
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """SuperPoint's keypoint heatmap of ``images``, averaged with that of copies shifted within a cell.

    A stride-8 detector places a corner within its cell differently depending on where the cell
    grid falls on it, so a small motion between two frames changes the sub-pixel position it
    reports. Averaging the heatmaps of copies shifted by part of a cell (e.g. ``[[4, 4]]``: half a
    cell along both axes) evens that out, at one more forward pass per shift.

    Each image is padded at the bottom/right by edge replication up to a multiple of 8; a shifted
    copy is also padded by ``dy`` rows at the top and ``dx`` columns at the left, and its heatmap
    is cropped back onto the image's own pixels. Differentiable w.r.t. the network.

    Args:
        network: returns ``logits`` (B, 65, Hc, Wc) and ``desc_coarse`` (B, D, Hc, Wc).
        images: (B, 1, H, W) images (already at the extraction scale).
        shifts: extra copies as (dy, dx) pixel offsets, each in [0, 8); empty: the image alone.

    Returns:
        heat (B, 1, H, W), the mean of the 1 + len(shifts) heatmaps; and the network's output for
        the unshifted images (its ``desc_coarse`` is on the images' own cell grid).
    """
    h, w = images.shape[-2:]

    def heat_of(dy: int, dx: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        if not (0 <= dy < CELL and 0 <= dx < CELL):
            raise ValueError(f"a shift must lie in [0, {CELL}) along each axis, got ({dy}, {dx})")
        pad = (dx, -(w + dx) % CELL, dy, -(h + dy) % CELL)  # left, right, top, bottom
        x = F.pad(images, pad, mode="replicate") if any(pad) else images
        out = network(x)
        return heatmap_from_logits(out["logits"])[..., dy:dy + h, dx:dx + w], out

    heat, out = heat_of(0, 0)
    for dy, dx in shifts:
        heat = heat + heat_of(int(dy), int(dx))[0]
    return heat / (1 + len(shifts)), out


class SuperPointExtractor:
    """Keypoints and mutual-NN matches from a SuperPoint model (same interface as ``Sift``).

    The network sees the image resized by ``scale`` (:mod:`deepfepe.features.scaling`; NMS radius
    and border, given in the image's own pixels, are scaled with it) and the keypoints are mapped
    back, so coordinates are always those of the input image. A resized image whose H or W is not
    divisible by 8 is padded at the bottom/right by edge replication up to the next multiple of 8
    before the forward pass; the heatmap is cropped back before keypoint extraction, so ``border``
    is measured from the image's sides. Descriptors are sampled from the coarse map of the padded
    image (the padding is bottom/right only, so the pixel-to-cell mapping is unchanged). With
    ``shifts`` the heatmap is averaged with those of shifted copies (:func:`shift_averaged_heatmap`).

    Args:
        model: a :class:`~deepfepe.features.superpoint.SuperPoint`, run as its
            :class:`~deepfepe.features.superpoint.InferenceSuperPoint` copy (or any module returning
            ``logits`` (B, 65, Hc, Wc) and ``desc_coarse`` (B, D, Hc, Wc)); it is put in eval mode.
        params: nms_radius (int), threshold (float), border (int), top_k (int, <= 0 for all),
            max_distance (float, descriptor distance bound of the matcher), softargmax (bool,
            refine keypoints with a 5x5 soft-argmax), scale (float, optional, default 1: the
            extraction scale), shifts (optional, default none: (dy, dx) offsets of the extra
            copies whose heatmaps are averaged, :func:`shift_averaged_heatmap`), device
            (optional, default "cpu").
    """

    def __init__(self, model: nn.Module, params: Mapping[str, Any]):
        self.nms_radius = int(params["nms_radius"])
        self.threshold = float(params["threshold"])
        self.border = int(params["border"])
        self.top_k = int(params["top_k"])
        self.max_distance = float(params["max_distance"])
        self.softargmax = bool(params["softargmax"])
        self.scale = float(params.get("scale", 1.0))
        self.shifts = [tuple(int(v) for v in s) for s in params.get("shifts", [])]
        self.device = torch.device(params.get("device", "cpu"))
        # A SuperPoint is run as its BatchNorm-folded, channels-last copy (same outputs, faster).
        model = InferenceSuperPoint(model) if isinstance(model, SuperPoint) else model
        self.model = model.to(self.device).eval()

    @torch.no_grad()
    def detect(self, image: np.ndarray) -> Keypoints:
        """(H, W) or (H, W, 3) uint8 RGB image -> Keypoints(xy (K, 2) float32, desc (K, D) float32)."""
        grey = to_gray(image)
        frame_hw = grey.shape
        x = torch.from_numpy(np.ascontiguousarray(grey)).to(self.device, torch.float32).div_(255.0)[None, None]
        hw = scaled_size(*frame_hw, self.scale)
        heat, out = shift_averaged_heatmap(self.model, resize_images(x, hw), self.shifts)  # (1, 1, H', W')
        kps, _ = extract_keypoints(heat, scaled_pixels(self.nms_radius, self.scale), self.threshold,
                                   scaled_pixels(self.border, self.scale), self.top_k)
        if self.softargmax:
            kps = softargmax_refine(heat, kps, patch=5)
        desc = sample_descriptors(out["desc_coarse"], kps, stride=CELL)[0]
        xy = to_frame(kps[0], frame_hw, hw)
        return Keypoints(
            xy.cpu().numpy().astype(np.float32).reshape(-1, 2),
            desc.cpu().numpy().astype(np.float32).reshape(len(kps[0]), -1),
        )

    @torch.no_grad()
    def match(self, a: Keypoints, b: Keypoints) -> Matches:
        """Mutual nearest neighbours a <-> b; ratio = descriptor distance / 2 (lower is better)."""
        if len(a.xy) == 0 or len(b.xy) == 0:
            return NO_MATCHES
        d1 = F.normalize(torch.from_numpy(np.ascontiguousarray(a.desc, np.float32)), dim=1)
        d2 = F.normalize(torch.from_numpy(np.ascontiguousarray(b.desc, np.float32)), dim=1)
        i1, i2, dist = mutual_nn_match(d1, d2, self.max_distance)
        i1, i2 = i1.numpy(), i2.numpy()
        return Matches(
            a.xy[i1].astype(np.float32),
            b.xy[i2].astype(np.float32),
            (dist.numpy() / 2.0).astype(np.float32),
        )
