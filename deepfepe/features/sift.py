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


def _empty(*shape: int) -> np.ndarray:
    z = np.zeros(shape, np.float32)
    z.flags.writeable = False  # shared by every empty result
    return z


NO_MATCHES = Matches(_empty(0, 2), _empty(0, 2), _empty(0))  # no keypoints to match, or none passed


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
        """Lowe ratio test on the two nearest neighbours (a -> b); one match per keypoint of a.

        The same matches as ``cv2.BFMatcher(NORM_L2).knnMatch(k=2)`` (:meth:`match_opencv`), to
        the bit, from one matrix product (:func:`two_nearest`) where the descriptors are whole
        numbers, as OpenCV's SIFT descriptors are: a 2-core job matches a pair in about a quarter of
        the time (15 ms against 4 ms for 1000 keypoints a frame)."""
        if len(a.xy) < 2 or len(b.xy) < 2:
            return NO_MATCHES
        if not (_whole(a.desc) and _whole(b.desc)):
            return self.match_opencv(a, b)
        ti, d1, d2 = two_nearest(a.desc, b.desc)
        m, n = d1.astype(np.float64), d2.astype(np.float64)  # OpenCV's float distances, compared as Python floats
        qi = np.nonzero(m < self.ratio * n)[0]
        return Matches(a.xy[qi], b.xy[ti[qi]], (m[qi] / np.maximum(n[qi], 1e-12)).astype(np.float32))

    def match_opencv(self, a: Keypoints, b: Keypoints) -> Matches:
        """:meth:`match` with OpenCV's brute-force 2-NN (the reference of :func:`two_nearest`)."""
        if len(a.xy) < 2 or len(b.xy) < 2:
            return NO_MATCHES
        knn = self.matcher.knnMatch(a.desc, b.desc, k=2)
        rows = [(m.queryIdx, m.trainIdx, m.distance / max(n.distance, 1e-12)) for m, n in knn if m.distance < self.ratio * n.distance]
        if not rows:
            return NO_MATCHES
        qi, ti, r = map(np.array, zip(*rows))
        return Matches(a.xy[qi], b.xy[ti], r.astype(np.float32))


# float32 holds every whole number up to 2^24 exactly; a squared distance of two 128-d descriptors
# with entries in [0, 255] is at most 128 * 255^2 (about 2^23), and so is each partial sum.
_EXACT_MAX = 255.0
_ROWS = 2048  # rows of the distance matrix at a time: 2048 x 2000 float32 is 16 MB


def _whole(desc: np.ndarray) -> bool:
    """Whether every entry is a whole number in [0, 255] (where :func:`two_nearest` is exact)."""
    return desc.dtype == np.float32 and bool(np.all((desc >= 0) & (desc <= _EXACT_MAX) & (desc == np.floor(desc))))


def two_nearest(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The nearest and second-nearest descriptor of ``b`` for each of ``a``, in L2 distance.

    Args:
        a (Q, 128), b (T, 128): float32 descriptors with whole-number entries in [0, 255], T >= 2.
    Returns:
        idx (Q,) int64 index into ``b`` of the nearest (the first one on ties), d1 (Q,) and d2 (Q,)
        float32 distances to the nearest and second nearest.

    ``|a|^2 + |b|^2 - 2 a.b`` in float32 is exact here: every product and partial sum is a whole
    number below 2^24, in whatever order the matrix product adds them. The square root of an exact
    squared distance, correctly rounded to float32, is what OpenCV's brute-force matcher returns.
    """
    sb = np.einsum("ij,ij->i", b, b, dtype=np.float32)[None, :]
    idx = np.empty(len(a), np.int64)
    d1 = np.empty(len(a), np.float32)
    d2 = np.empty(len(a), np.float32)
    for s in range(0, len(a), _ROWS):
        q = a[s:s + _ROWS]
        sq = np.einsum("ij,ij->i", q, q, dtype=np.float32)[:, None] + sb - np.float32(2.0) * (q @ b.T)  # (q, T)
        rows = np.arange(len(q))
        i = np.argmin(sq, axis=1)
        idx[s:s + len(q)], d1[s:s + len(q)] = i, sq[rows, i]
        sq[rows, i] = np.inf
        d2[s:s + len(q)] = sq.min(axis=1)
    return idx, np.sqrt(d1), np.sqrt(d2)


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
