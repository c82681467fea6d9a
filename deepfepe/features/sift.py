"""SIFT keypoints and ratio-test matching with the reference parameters (OpenCV)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import cv2
import numpy as np


@dataclass(frozen=True)
class Keypoints:
    """Detected features of one image: xy (K, 2) float32 pixels, desc (K, 128) float32."""

    xy: np.ndarray
    desc: np.ndarray


@dataclass(frozen=True)
class Matches:
    """Putative correspondences: pts1, pts2 (M, 2) pixels; ratio (M,) Lowe ratio d1/d2 (lower is better)."""

    pts1: np.ndarray
    pts2: np.ndarray
    ratio: np.ndarray


def to_gray(image: np.ndarray) -> np.ndarray:
    """(H, W) or (H, W, 3|4) uint8 RGB(A) -> (H, W) uint8 grey."""
    if image.ndim == 2:
        return image
    if image.ndim == 3 and image.shape[2] in (3, 4):
        return cv2.cvtColor(np.ascontiguousarray(image[..., :3]), cv2.COLOR_RGB2GRAY)
    raise ValueError(f"expected an (H, W) or (H, W, 3) image, got shape {image.shape}")


class Sift:
    """SIFT detector/descriptor plus 2-NN ratio-test matcher.

    Args:
        params: ``features.sift`` (n_features, contrast_threshold, edge_threshold, sigma, ratio).
    """

    def __init__(self, params: Mapping[str, Any]):
        self.ratio = float(params["ratio"])
        self.detector = cv2.SIFT_create(
            nfeatures=int(params["n_features"]),
            contrastThreshold=float(params["contrast_threshold"]),
            edgeThreshold=float(params["edge_threshold"]),
            sigma=float(params["sigma"]),
        )
        self.matcher = cv2.BFMatcher(cv2.NORM_L2)

    def detect(self, image: np.ndarray) -> Keypoints:
        """Detect and describe SIFT features of an RGB or grey uint8 image."""
        kps, desc = self.detector.detectAndCompute(to_gray(image), None)
        if desc is None or len(kps) == 0:
            return Keypoints(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32))
        xy = np.array([k.pt for k in kps], np.float32)
        return Keypoints(xy, desc.astype(np.float32))

    def match(self, a: Keypoints, b: Keypoints) -> Matches:
        """Lowe ratio test on the two nearest neighbours (a -> b); one match per keypoint of a."""
        if len(a.xy) < 2 or len(b.xy) < 2:
            z = np.zeros((0, 2), np.float32)
            return Matches(z, z, np.zeros(0, np.float32))
        knn = self.matcher.knnMatch(a.desc, b.desc, k=2)
        rows = [(m.queryIdx, m.trainIdx, m.distance / max(n.distance, 1e-12)) for m, n in knn if m.distance < self.ratio * n.distance]
        if not rows:
            z = np.zeros((0, 2), np.float32)
            return Matches(z, z, np.zeros(0, np.float32))
        qi, ti, r = map(np.array, zip(*rows))
        return Matches(a.xy[qi], b.xy[ti], r.astype(np.float32))


def fixed_size(m: Matches, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Crop (best ratio first) or pad matches to exactly ``n``.

    Returns:
        pts1, pts2 (n, 2) float32 (zeros where padded), score (n,) float32 (1 - ratio, so
        higher is better; 0 where padded), valid (n,) bool.
    """
    order = np.argsort(m.ratio, kind="stable")[:n]
    k = len(order)
    pts1 = np.zeros((n, 2), np.float32)
    pts2 = np.zeros((n, 2), np.float32)
    score = np.zeros(n, np.float32)
    valid = np.zeros(n, bool)
    pts1[:k], pts2[:k] = m.pts1[order], m.pts2[order]
    score[:k] = 1.0 - m.ratio[order]
    valid[:k] = True
    return pts1, pts2, score, valid
