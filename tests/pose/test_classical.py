"""Tests for deepfepe.pose.classical: the OpenCV RANSAC and MAGSAC++ baselines on synthetic scenes."""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfepe.config import load_params
from deepfepe.pose.classical import (
    ESTIMATORS,
    MIN_MATCHES,
    estimate_magsac,
    estimate_ransac,
    estimator_settings,
    get_estimator,
    project_essential,
)

PARAMS_FILE = Path(__file__).resolve().parents[2] / "params.yaml"


def _load_scenes():
    name = "synthetic_two_view"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, Path(__file__).with_name("synthetic_two_view.py"))
        mod = importlib.util.module_from_spec(spec)
        sys.modules[name] = mod
        spec.loader.exec_module(mod)
    return sys.modules[name]


S = _load_scenes()
PARAMS = load_params([PARAMS_FILE])["estimators"]
FUNCS = {"ransac": estimate_ransac, "magsac": estimate_magsac}
SEEDS = range(8)
# A second camera (another focal length / principal point) for the two-camera paths.
K_OTHER = np.array([[200.0, 0.0, 201.0], [0.0, 203.0, 61.0], [0.0, 0.0, 1.0]])


def check_rotation(R):
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-9)


@pytest.mark.parametrize("name", ESTIMATORS)
def test_recovers_pose_with_noise_and_outliers(name):
    """0.2 px noise, 20 % gross outliers, N = 1000 (the pipeline's max_matches)."""
    f = FUNCS[name]
    rot, trans = [], []
    for seed in SEEDS:
        sc = S.make_scene(seed, n=1000, noise_px=0.2, outlier_frac=0.2)
        e = f(sc.x1, sc.x2, sc.K1, sc.K2, PARAMS[name])
        assert e.ok
        check_rotation(e.R)
        assert np.linalg.norm(e.t) == pytest.approx(1.0, abs=1e-9)
        assert 0 < e.inliers <= 1000 - len(sc.outliers) + 20  # (a few outliers fall near their epipolar line)
        # The bound below is informative: identity / transposed R are >= 0.5 / 1 deg off.
        assert S.rotation_error_deg(np.eye(3), sc.R) >= 0.5 and S.rotation_error_deg(sc.R.T, sc.R) >= 1.0
        rot.append(S.rotation_error_deg(e.R, sc.R))
        trans.append(S.translation_error_deg(e.t, sc.t))
    rot, trans = np.array(rot), np.array(trans)
    assert rot.max() < 0.3, rot
    assert trans.max() < 3.0, trans


@pytest.mark.parametrize("name", ESTIMATORS)
def test_recovers_pose_two_cameras(name):
    """K1 != K2 (RANSAC: E = K2^T F K1; MAGSAC: the normalised-coordinates branch)."""
    f = FUNCS[name]
    for seed in range(4):
        sc = S.make_scene(100 + seed, n=1000, noise_px=0.05, outlier_frac=0.2, K2=K_OTHER)
        e = f(sc.x1, sc.x2, sc.K1, sc.K2, PARAMS[name])
        assert e.ok
        assert S.rotation_error_deg(e.R, sc.R) < 0.3
        assert S.translation_error_deg(e.t, sc.t) < 3.0
        # Swapping the cameras must not work as well: the test is sensitive to K1 / K2.
        bad = f(sc.x1, sc.x2, sc.K2, sc.K1, PARAMS[name])
        assert not bad.ok or S.rotation_error_deg(bad.R, sc.R) > 0.3 or S.translation_error_deg(bad.t, sc.t) > 3.0


@pytest.mark.parametrize("name", ESTIMATORS)
def test_translation_sign_matches_recover_pose_on_clean_points(name):
    """Cheirality: t points the same way as cv2.recoverPose's on the exact correspondences."""
    f = FUNCS[name]
    for seed in SEEDS:
        sc = S.make_scene(seed, n=1000, noise_px=0.2, outlier_frac=0.2)
        E_gt = S.skew(sc.t) @ sc.R
        n_good, R_ref, t_ref, _ = cv2.recoverPose(E_gt, sc.x1_clean, sc.x2_clean, sc.K1)
        t_ref = t_ref.ravel()
        assert n_good == 1000
        assert S.rotation_error_deg(R_ref, sc.R) < 1e-6
        assert S.translation_error_deg(t_ref, sc.t) < 1e-6
        e = f(sc.x1, sc.x2, sc.K1, sc.K2, PARAMS[name])
        assert e.t @ t_ref > np.cos(np.deg2rad(3.0))
        # Forward motion: the camera centre -R^T t moves along +z of camera 1.
        assert (-e.R.T @ e.t)[2] > 0.9


@pytest.mark.parametrize("name", ESTIMATORS)
def test_exact_correspondences_are_recovered_precisely(name):
    sc = S.make_scene(5, n=300, noise_px=0.0, outlier_frac=0.0)
    e = FUNCS[name](sc.x1, sc.x2, sc.K1, sc.K2, PARAMS[name])
    assert e.ok and e.inliers > 250
    assert S.rotation_error_deg(e.R, sc.R) < 0.05
    assert S.translation_error_deg(e.t, sc.t) < 0.5


@pytest.mark.parametrize("name", ESTIMATORS)
@pytest.mark.parametrize("n", [0, 1, 5, MIN_MATCHES - 1])
def test_too_few_matches_fail(name, n):
    sc = S.make_scene(1, n=50, noise_px=0.0, outlier_frac=0.0)
    e = FUNCS[name](sc.x1[:n], sc.x2[:n], sc.K1, sc.K2, PARAMS[name])
    assert e.ok is False
    assert e.inliers == 0


def test_min_matches_is_eight():
    assert MIN_MATCHES == 8


def test_project_essential_singular_values():
    rng = np.random.default_rng(0)
    for _ in range(5):
        M = rng.normal(size=(3, 3))
        E = project_essential(M)
        np.testing.assert_allclose(np.linalg.svd(E, compute_uv=False), [1.0, 1.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(project_essential(E), E, atol=1e-12)  # a projection
        # It is the closest such matrix: closer to M than other (1, 1, 0) matrices nearby.
        d0 = np.linalg.norm(M - E)
        for _ in range(20):
            Q, _ = np.linalg.qr(np.eye(3) + 0.05 * rng.normal(size=(3, 3)))
            Q *= np.sign(np.diag(Q))  # near the identity
            assert np.linalg.norm(M - Q @ E) >= d0 - 1e-12


def test_project_essential_of_scaled_true_essential():
    sc = S.make_scene(2, n=10, noise_px=0.0, outlier_frac=0.0)
    E_true = S.skew(sc.t_unit) @ sc.R  # singular values (1, 1, 0) already
    E = project_essential(3.7 * S.skew(sc.t) @ sc.R + 1e-9 * np.ones((3, 3)))
    np.testing.assert_allclose(E, E_true, atol=1e-7)


def test_get_estimator():
    assert get_estimator("ransac") is estimate_ransac
    assert get_estimator("magsac") is estimate_magsac
    with pytest.raises(ValueError, match="foo"):
        get_estimator("foo")


def test_estimator_settings_pick_the_feature_threshold():
    """feature_threshold_px replaces threshold_px for the features it names, and only for them; the
    other settings pass through, and the override key itself is not passed to OpenCV's wrapper."""
    p = {"threshold_px": 0.1, "feature_threshold_px": {"superpoint": 0.2}, "confidence": 0.99, "max_iters": 7}
    assert estimator_settings(p, "superpoint") == {"threshold_px": 0.2, "confidence": 0.99, "max_iters": 7}
    assert estimator_settings(p, "sift") == {"threshold_px": 0.1, "confidence": 0.99, "max_iters": 7}
    assert estimator_settings({**p, "feature_threshold_px": {}}, "superpoint")["threshold_px"] == 0.1
    assert p["feature_threshold_px"] == {"superpoint": 0.2}   # the params are not modified
