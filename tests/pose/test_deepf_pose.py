"""Relative pose from a DeepF fundamental matrix (deepfepe.pose.deepf_pose), as the evaluation and
the trainers' validation score every DeepF variant.

References: the ground-truth (R, t) of a synthetic two-view scene with two different cameras
(K1 != K2: focal lengths and principal points), its closed-form F = K2^-T [t]x R K1^-1, scipy
rotation angles and cv2.recoverPose on the ground-truth essential matrix.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from deepfepe.pose.deepf_pose import pose_from_fundamental, poses_from_fundamentals
from tests.pose import synthetic_two_view as S

# Camera 2 differs from camera 1 (K_KITTI: f = 241, c = (207.5, 63.5)) in both focal lengths and
# in the principal point, so that F^T, a K1 / K2 swap or K1 used twice give a wrong pose.
K2_OTHER = np.array([[200.0, 0.0, 201.0], [0.0, 203.0, 61.0], [0.0, 0.0, 1.0]])
SEEDS = range(6)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between two directions (sign-sensitive) by atan2, accurate near 0 (arccos is not)."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.rad2deg(np.arctan2(np.linalg.norm(np.cross(a, b)), a @ b)))


def _two_camera_scene(seed: int) -> S.TwoView:
    """Exact matches (no noise, no outliers) of points in front of two different cameras."""
    return S.make_scene(seed, n=200, noise_px=0.0, outlier_frac=0.0, K1=S.K_KITTI, K2=K2_OTHER)


@pytest.mark.parametrize("seed", SEEDS)
def test_true_fundamental_of_two_cameras_gives_the_true_pose(seed: int):
    """The closed-form F of (R, t, K1, K2), at any scale and sign, gives R and t / |t| to 1e-6
    degrees. F^T instead of F, K1 and K2 swapped, or one camera used for both views fail this."""
    sc = _two_camera_scene(seed)
    F = S.fundamental(sc.R, sc.t, sc.K1, sc.K2)
    # The scene and its F are what the test claims: x2^T F x1 = 0 and the two cameras differ.
    h1, h2 = np.c_[sc.x1, np.ones(len(sc.x1))], np.c_[sc.x2, np.ones(len(sc.x2))]
    assert np.abs((h2 @ F * h1).sum(1)).max() < 1e-12
    assert abs(sc.K1[0, 0] - sc.K2[0, 0]) > 10 and np.abs(sc.K1[:2, 2] - sc.K2[:2, 2]).min() > 1
    for scale in (1.0, -3.7e-4):
        e = pose_from_fundamental(scale * F, sc.x1, sc.x2, sc.K1, sc.K2)
        assert e.ok
        assert S.rotation_error_deg(e.R, sc.R) < 1e-6
        assert _angle_deg(e.t, sc.t) < 1e-6
        assert e.inliers == len(sc.x1)  # every exact match is in front of both cameras
        assert np.linalg.norm(e.t) == pytest.approx(1.0, abs=1e-12)
    # Independent check of the expected answer: cv2.recoverPose on the true E and the same matches.
    n_good, R_cv, t_cv, _ = cv2.recoverPose(S.skew(sc.t) @ sc.R, cv2.undistortPoints(sc.x1[:, None], sc.K1, None),
                                            cv2.undistortPoints(sc.x2[:, None], sc.K2, None), np.eye(3))
    assert n_good == len(sc.x1)
    np.testing.assert_allclose(e.R, R_cv, atol=1e-9)
    np.testing.assert_allclose(e.t, t_cv.ravel(), atol=1e-9)
    # The bound is informative: the inverse motion (R^T, what F^T means for one camera) is >= 1 deg off.
    assert S.rotation_error_deg(sc.R.T, sc.R) > 0.9


def test_batched_pose_recovery_uses_each_pair_s_cameras_and_valid_matches():
    """poses_from_fundamentals: pair i uses its own F, K1, K2 and only its valid matches (the
    padding holds garbage); cameras alternate between the two so a mixed-up index shows."""
    scenes = [_two_camera_scene(10 + i) for i in range(4)]
    K1 = np.stack([sc.K1 if i % 2 == 0 else sc.K2 for i, sc in enumerate(scenes)])
    K2 = np.stack([sc.K2 if i % 2 == 0 else sc.K1 for i, sc in enumerate(scenes)])
    rng = np.random.default_rng(0)
    pts1, pts2, F = [], [], []
    for i, sc in enumerate(scenes):
        # Re-project the scene's points with this pair's cameras (swapped on odd pairs).
        X2 = sc.X1 @ sc.R.T + sc.t
        h1, h2 = sc.X1 @ K1[i].T, X2 @ K2[i].T
        pts1.append(h1[:, :2] / h1[:, 2:])
        pts2.append(h2[:, :2] / h2[:, 2:])
        F.append(S.fundamental(sc.R, sc.t, K1[i], K2[i]))
    pts1, pts2 = np.stack(pts1), np.stack(pts2)
    valid = np.ones(pts1.shape[:2], bool)
    valid[:, 150:] = False
    pts1[~valid] = rng.uniform(0, 400, ((~valid).sum(), 2))  # garbage that must be ignored
    pts2[~valid] = rng.uniform(0, 400, ((~valid).sum(), 2))
    R, t, ok = poses_from_fundamentals(np.stack(F), pts1.astype(np.float32), pts2.astype(np.float32), valid, K1, K2)
    assert ok.all() and R.shape == (4, 3, 3) and t.shape == (4, 3)
    for i, sc in enumerate(scenes):
        # The pose comes from F alone; the (float32) matches only decide the cheirality.
        assert S.rotation_error_deg(R[i], sc.R) < 1e-6, i
        assert _angle_deg(t[i], sc.t) < 1e-6, i
