"""Homography adaptation (SuperPoint): aggregate a detector's heatmaps over random warps of one image.

The detector runs on K warped copies of the image; each heatmap is masked to the part of the warped image
that shows the source, warped back with H^-1 and averaged per pixel over the warps that saw that pixel.
Detections that are not covariant with the warps (noise, orientation-dependent responses) average out;
repeatable ones add up. Warps follow :mod:`deepfepe.fe_data.homography` (x_B ~ H x_A, pixel centres at integers).
"""
from __future__ import annotations

from typing import Callable

import numpy as np
import torch

from deepfepe.fe_data.homography import valid_mask, warp_images
from deepfepe.features.keypoints import extract_keypoints

__all__ = ["homography_adaptation", "pseudo_labels"]

Detector = Callable[[torch.Tensor], torch.Tensor]


def homography_adaptation(
    detector: Detector,
    image: torch.Tensor,
    homographies: torch.Tensor | np.ndarray,
    batch_size: int = 16,
    erode: int = 3,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Average a detector's heatmap over homographic warps of one image.

    Args:
        detector: (b, 1, H, W) images in [0, 1] -> (b, 1, H, W) heatmap (run under ``torch.no_grad``).
        image: (1, 1, H, W) image.
        homographies: (K, 3, 3) source -> warped homographies; the first should be the identity so that every
            pixel is seen at least once (see ``sample_homographies(identity_first=True)``).
        batch_size: warped copies per detector call.
        erode: both validity masks are eroded by this many pixels: the warped-frame mask (pixels showing
            the source) against the detector's response to the content/zero-padding boundary, and the
            source-frame mask (pixels landing inside the warped image) against its response to the frame
            of its input.
    Returns:
        heatmap: (1, 1, H, W) sum of back-warped masked heatmaps / count (0 where count is 0);
        count: (1, 1, H, W) number of warps that saw each pixel (float).
    """
    if image.ndim != 4 or image.shape[:2] != (1, 1):
        raise ValueError(f"expected a (1, 1, H, W) image, got shape {tuple(image.shape)}")
    if batch_size < 1:
        raise ValueError("batch_size must be >= 1")
    height, width = image.shape[-2:]
    hs = torch.as_tensor(homographies, dtype=torch.float64, device=image.device)
    if hs.ndim != 3 or hs.shape[1:] != (3, 3):
        raise ValueError(f"expected (K, 3, 3) homographies, got shape {tuple(hs.shape)}")
    hs_inv = torch.linalg.inv(hs)
    total = torch.zeros(1, 1, height, width, dtype=image.dtype, device=image.device)
    count = torch.zeros_like(total)
    with torch.no_grad():
        for start in range(0, hs.shape[0], batch_size):
            h, h_inv = hs[start : start + batch_size], hs_inv[start : start + batch_size]
            warped = warp_images(image.expand(h.shape[0], -1, -1, -1), h)
            heat = detector(warped)
            if heat.shape != warped.shape:
                raise ValueError(f"detector returned shape {tuple(heat.shape)}, expected {tuple(warped.shape)}")
            # Keep only responses on the part of the warped image that shows the source (eroded: the detector
            # fires on the content/padding boundary) ...
            mask = valid_mask(h, height, width, erode).to(heat)
            # One grid for heatmap and mask.
            back, back_mask = warp_images(torch.cat([heat * mask, mask], 1), h_inv).split(1, dim=1)
            # ... count a source pixel only if all its bilinear taps were unmasked (else its value is
            # diluted by masked zeros) and it lies off the warped image's frame, eroded (border effects of
            # the detector at the frame of its input land inside the source image).
            taps_ok = back_mask > 1.0 - 1e-4
            seen = valid_mask(h_inv, height, width, erode).to(back) * taps_ok
            total += (back * seen).sum(0, keepdim=True)
            count += seen.sum(0, keepdim=True)
    heatmap = torch.where(count > 0, total / count.clamp_min(1.0), torch.zeros_like(total))
    return heatmap, count


def pseudo_labels(
    heatmap: torch.Tensor,
    nms_radius: int = 4,
    threshold: float = 0.015,
    top_k: int = 600,
    border: int = 4,
) -> torch.Tensor:
    """Keypoints from an (adapted) heatmap via :func:`deepfepe.features.keypoints.extract_keypoints`:
    threshold, greedy NMS, border removal, strongest ``top_k``.

    Args:
        heatmap: (1, 1, H, W) or (H, W) scores.
        nms_radius: suppression radius in pixels (Chebyshev).
        threshold: minimum score (inclusive; scores <= 0 are never keypoints).
        top_k: keep at most this many (<= 0: all).
        border: drop keypoints closer than this many pixels to the image edge.
    Returns:
        (K, 2) float32 (x, y) pixel coordinates, strongest first.
    """
    if not (heatmap.ndim == 2 or (heatmap.ndim == 4 and heatmap.shape[:2] == (1, 1))):
        raise ValueError(f"expected a (1, 1, H, W) or (H, W) heatmap, got shape {tuple(heatmap.shape)}")
    heat = heatmap.reshape(1, 1, *heatmap.shape[-2:])
    keypoints, _ = extract_keypoints(heat, nms_radius, threshold, border, top_k)
    return keypoints[0].to(torch.float32)
