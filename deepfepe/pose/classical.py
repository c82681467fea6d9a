"""Classical robust pose estimators on correspondences (OpenCV).

Both return the relative pose (R, t) mapping camera-1 to camera-2 coordinates (X2 = R X1 + t),
with unit-norm t whose sign comes from the cheirality check of cv2.recoverPose.

- ``ransac``: the DeepFEPE reference baseline. cv2.findFundamentalMat(FM_RANSAC) in pixels,
  E = K2^T F K1 projected onto singular values (1, 1, 0), cv2.recoverPose.
- ``magsac``: cv2.findEssentialMat(USAC_MAGSAC) with the threshold in pixels, then cv2.recoverPose.
  OpenCV's essential-matrix estimators assume one camera; pairs from two different cameras are
  first normalised by their own intrinsics (threshold divided by the mean focal length).

Each estimator's inlier threshold may differ per feature type (:func:`estimator_settings`).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any, Callable, Mapping

import cv2
import numpy as np

ESTIMATORS = ("ransac", "magsac")
MIN_MATCHES = 8
# A PoseEstimate's R (row-major) and t as the columns of the per-pair CSV files.
POSE_COLUMNS = [f"R{i}{j}" for i in range(3) for j in range(3)] + ["t0", "t1", "t2"]


@dataclass(frozen=True)
class PoseEstimate:
    """R (3, 3), t (3,) unit; inliers: count; ok: False when the estimator failed (R, t unset);
    mask: (M,) bool, the robust estimator's inlier set over the M matches it was given (None when
    it produced none; set even when the pose itself failed)."""

    R: np.ndarray
    t: np.ndarray
    inliers: int
    ok: bool
    mask: np.ndarray | None = None


# Placeholder pose of a failure (no motion guess is made here; evaluation scores failures apart).
FAILED = PoseEstimate(np.eye(3), np.array([0.0, 0.0, -1.0]), 0, False)


def _normalise(pts: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(M, 2) pixels -> (M, 2) normalised image coordinates K^-1 x."""
    h = np.hstack([pts, np.ones((len(pts), 1))]) @ np.linalg.inv(K).T
    return h[:, :2] / h[:, 2:]


def project_essential(E: np.ndarray) -> np.ndarray:
    """Closest essential matrix (singular values (1, 1, 0)) to a 3x3 matrix."""
    U, _, Vt = np.linalg.svd(E)
    return U @ np.diag([1.0, 1.0, 0.0]) @ Vt


def _recover(E: np.ndarray, n1: np.ndarray, n2: np.ndarray, mask: np.ndarray | None) -> PoseEstimate:
    m = None if mask is None else mask.astype(np.uint8).reshape(-1, 1).copy()
    args = (E, n1.astype(np.float64), n2.astype(np.float64), np.eye(3))
    n_good, R, t, _ = cv2.recoverPose(*args, mask=m) if m is not None else cv2.recoverPose(*args)
    t = t.ravel()
    if n_good <= 0 or not np.isfinite(R).all() or np.linalg.norm(t) < 1e-12:
        return FAILED
    return PoseEstimate(R, t / np.linalg.norm(t), int(n_good), True)


def ransac_fundamental(pts1: np.ndarray, pts2: np.ndarray, p: Mapping[str, Any]) -> tuple[np.ndarray | None, np.ndarray | None]:
    """cv2.findFundamentalMat(FM_RANSAC) on (M, 2) pixel matches with ``estimators.ransac`` settings:
    F (3, 3) or None when it fails, and its inlier mask (M,) bool or None."""
    F, mask = cv2.findFundamentalMat(pts1.astype(np.float64), pts2.astype(np.float64), cv2.FM_RANSAC,
                                     float(p["threshold_px"]), float(p["confidence"]), int(p["max_iters"]))
    if F is None or F.shape != (3, 3):
        return None, None
    return F, None if mask is None else mask.ravel().astype(bool)


def estimate_ransac(pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray, p: Mapping[str, Any]) -> PoseEstimate:
    """Reference RANSAC baseline on (M, 2) pixel matches; p = ``estimators.ransac``."""
    if len(pts1) < MIN_MATCHES:
        return FAILED
    F, mask = ransac_fundamental(pts1, pts2, p)
    if F is None:
        return FAILED
    E = project_essential(K2.T @ F @ K1)
    return replace(_recover(E, _normalise(pts1, K1), _normalise(pts2, K2), mask), mask=mask)


def estimate_magsac(pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray, p: Mapping[str, Any]) -> PoseEstimate:
    """MAGSAC++ essential matrix on (M, 2) pixel matches; p = ``estimators.magsac``."""
    if len(pts1) < MIN_MATCHES:
        return FAILED
    n1, n2 = _normalise(pts1, K1), _normalise(pts2, K2)
    if np.allclose(K1, K2):
        # Pixel coordinates: USAC's sampling and scoring are tuned for them (seen to be more accurate).
        x1, x2, K, thr = pts1.astype(np.float64), pts2.astype(np.float64), K1, float(p["threshold_px"])
    else:
        f = 0.25 * (K1[0, 0] + K1[1, 1] + K2[0, 0] + K2[1, 1])
        x1, x2, K, thr = n1, n2, np.eye(3), float(p["threshold_px"]) / f
    E, mask = cv2.findEssentialMat(x1, x2, K, method=cv2.USAC_MAGSAC, prob=float(p["confidence"]),
                                   threshold=thr, maxIters=int(p["max_iters"]))
    if E is None or E.shape != (3, 3):  # several solutions stack to (3k, 3): keep the first
        if E is None or E.shape[0] % 3 or E.shape[1] != 3:
            return FAILED
        E = E[:3]
    return _recover(E, n1, n2, mask)


def estimator_settings(p: Mapping[str, Any], features: str) -> dict[str, Any]:
    """``estimators.<name>`` (p) for matches of ``features``: its ``feature_threshold_px`` entry for
    them, when there is one, replaces ``threshold_px`` (keypoints localised less precisely than
    SIFT's need a wider inlier band)."""
    out = {k: v for k, v in p.items() if k != "feature_threshold_px"}
    out["threshold_px"] = float(p.get("feature_threshold_px", {}).get(features, p["threshold_px"]))
    return out


def get_estimator(name: str) -> Callable[..., PoseEstimate]:
    """The estimator function for a variant's ``pose`` value."""
    table = {"ransac": estimate_ransac, "magsac": estimate_magsac}
    if name not in table:
        raise ValueError(f"unknown classical estimator {name!r}; available: {ESTIMATORS}")
    return table[name]
