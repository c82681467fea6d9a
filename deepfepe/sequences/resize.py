"""Resizing a frame together with its camera: the pixel-centre convention (integer coordinates
are pixel centres) is kept, so the scaled intrinsics describe the resized image exactly."""
from __future__ import annotations

import cv2
import numpy as np


def scale_intrinsics(K: np.ndarray, src_hw: tuple[int, int], dst_hw: tuple[int, int]) -> np.ndarray:
    """K of an image resized from ``src_hw`` to ``dst_hw`` (h, w), pixel centres at integers:
    x' = (x + 0.5) s_x - 0.5, so fx' = s_x fx and cx' = (cx + 0.5) s_x - 0.5 (likewise y)."""
    sy, sx = dst_hw[0] / src_hw[0], dst_hw[1] / src_hw[1]
    S = np.array([[sx, 0.0, 0.5 * sx - 0.5], [0.0, sy, 0.5 * sy - 0.5], [0.0, 0.0, 1.0]])
    return S @ np.asarray(K, np.float64)


def resize_image(img: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Resize to (h, w) with the pixel-centre mapping of :func:`scale_intrinsics`: a Gaussian
    anti-aliasing blur along each axis shrunk by more than 1.5x, then bilinear interpolation
    (cv2.INTER_AREA shifts content by about 0.06 px at non-integer factors)."""
    if img.shape[:2] == tuple(hw):
        return img
    sy, sx = img.shape[0] / hw[0], img.shape[1] / hw[1]
    sig = [0.5 * np.sqrt(s * s - 1.0) if s > 1.5 else 0.0 for s in (sx, sy)]
    if max(sig) > 0:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=max(sig[0], 1e-3), sigmaY=max(sig[1], 1e-3))
    return cv2.resize(img, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)
