"""The extraction scale: SuperPoint sees frames resized by a factor, keypoints come back in the
frame's own pixels.

At the default profile's 128 x 416 frames a stride-8 network has 16 x 52 cells, one keypoint per
cell at most, and its 1-5 px localisation errors are large against the motion between frames.
Running it on frames upsampled by ``scale`` (2: 256 x 832) gives it finer cells; the keypoints
are mapped back, so the correspondence cache, DeepF and the evaluation never see the scale.

Pixel convention (integer coordinates at pixel centres, as everywhere in the package): resizing
an ``H x W`` image to ``H' x W'`` maps ``x' = (x + 0.5) s_x - 0.5`` with ``s_x = W' / W``
(likewise ``y``), which is what ``torch.nn.functional.interpolate(align_corners=False)`` and
``cv2.resize`` sample. :func:`to_frame` inverts it.
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["scaled_size", "resize_images", "to_frame", "to_scaled", "scaled_pixels"]


def scaled_size(height: int, width: int, scale: float) -> tuple[int, int]:
    """(H', W') = (round(H scale), round(W scale)), at least 1 each."""
    if not scale > 0:
        raise ValueError(f"scale must be positive, got {scale}")
    return max(1, int(round(height * scale))), max(1, int(round(width * scale)))


def resize_images(images: Tensor, size: tuple[int, int]) -> Tensor:
    """Bilinear resize of (B, C, H, W) images to ``size`` = (H', W') with the pixel-centre map of the
    module docstring (differentiable; anti-aliased when shrinking). The same tensor when the size is unchanged."""
    if images.ndim != 4:
        raise ValueError(f"expected (B, C, H, W) images, got shape {tuple(images.shape)}")
    if tuple(images.shape[-2:]) == tuple(size):
        return images
    shrink = size[0] < images.shape[-2] or size[1] < images.shape[-1]
    return F.interpolate(images, size=size, mode="bilinear", align_corners=False, antialias=shrink)


def _factors(frame_hw: tuple[int, int], scaled_hw: tuple[int, int], like: Tensor) -> Tensor:
    """(2,) per-axis factors (s_x, s_y) of a resize from ``frame_hw`` to ``scaled_hw`` (both (h, w))."""
    return torch.tensor([scaled_hw[1] / frame_hw[1], scaled_hw[0] / frame_hw[0]], dtype=like.dtype, device=like.device)


def to_frame(xy: Tensor, frame_hw: tuple[int, int], scaled_hw: tuple[int, int]) -> Tensor:
    """(..., 2) (x, y) pixels of the resized image -> pixels of the frame: ``x = (x' + 0.5) / s_x - 0.5``.
    Differentiable; the identity when the sizes agree."""
    if tuple(frame_hw) == tuple(scaled_hw):
        return xy
    return (xy + 0.5) / _factors(frame_hw, scaled_hw, xy) - 0.5


def to_scaled(xy: Tensor, frame_hw: tuple[int, int], scaled_hw: tuple[int, int]) -> Tensor:
    """(..., 2) (x, y) pixels of the frame -> pixels of the resized image (inverse of :func:`to_frame`)."""
    if tuple(frame_hw) == tuple(scaled_hw):
        return xy
    return (xy + 0.5) * _factors(frame_hw, scaled_hw, xy) - 0.5


def scaled_pixels(pixels: int, scale: float) -> int:
    """A distance given in frame pixels (NMS radius, border) in pixels of the resized image, rounded."""
    return int(round(pixels * scale))
