"""Relative pose from an estimated fundamental matrix, as the evaluation scores DeepF variants:
E = K2^T F K1 projected onto singular values (1, 1, 0), then cv2.recoverPose (cheirality) on all
valid matches, exactly like the reference RANSAC baseline after its F."""
from __future__ import annotations

import numpy as np

from deepfepe.pose.classical import FAILED, MIN_MATCHES, PoseEstimate, _normalise, _recover, project_essential


def pose_from_fundamental(F: np.ndarray, pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> PoseEstimate:
    """F (3, 3) pixel fundamental (x2^T F x1 = 0), matches (M, 2) pixels -> PoseEstimate (t unit, X2 = R X1 + t)."""
    if len(pts1) < MIN_MATCHES or not np.isfinite(F).all() or np.abs(F).max() == 0:
        return FAILED
    E = project_essential(K2.T @ F @ K1)
    return _recover(E, _normalise(pts1, K1), _normalise(pts2, K2), None)


def poses_from_fundamentals(F: np.ndarray, pts1: np.ndarray, pts2: np.ndarray, valid: np.ndarray, K1: np.ndarray,
                            K2: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched :func:`pose_from_fundamental`: F (P, 3, 3), pts (P, N, 2), valid (P, N), K (P, 3, 3)
    -> R (P, 3, 3), t (P, 3), ok (P,) bool (False where the pose could not be recovered)."""
    R, t, ok = [], [], []
    for i in range(len(F)):
        m = valid[i].astype(bool)
        e = pose_from_fundamental(F[i], pts1[i][m].astype(np.float64), pts2[i][m].astype(np.float64), K1[i], K2[i])
        R.append(e.R)
        t.append(e.t)
        ok.append(e.ok)
    return np.stack(R), np.stack(t), np.array(ok, bool)
