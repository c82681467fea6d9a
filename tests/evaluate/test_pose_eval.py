"""Tests for deepfepe.evaluate.pose_eval: per-pair estimation from a cache, errors and summary."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from deepfepe.config import load_params
from deepfepe.features.cache import CacheWriter, PairRecord
from deepfepe.evaluate.pose_eval import decode_masks, estimate_pairs, summarize
from deepfepe.pose.classical import POSE_COLUMNS
from deepfepe.geometry import pose_errors
from deepfepe.pose.classical import get_estimator
from tests.pose import synthetic_two_view as S

PARAMS_FILE = Path(__file__).resolve().parents[2] / "params.yaml"


PARAMS = load_params([PARAMS_FILE])
EV = PARAMS["evaluation"]


# --------------------------------------------------------------------- summarize


def frame(rot, trans, failed=None) -> pd.DataFrame:
    n = len(rot)
    return pd.DataFrame({"rot_err_deg": rot, "trans_err_deg": trans,
                         "failed": np.zeros(n, int) if failed is None else failed})


def test_summarize_closed_form():
    ev = {**EV, "thresholds_deg": [0.1, 1.0, 5.0], "rotation_threshold_deg": 0.1, "translation_threshold_deg": 5.0}
    rot = [0.05, 0.1, 0.5, 2.0, 180.0]      # 0.1 itself is not below 0.1 (strict)
    trans = [0.5, 1.0, 4.0, 7.0, 180.0]
    s = summarize(frame(rot, trans, [0, 0, 0, 0, 1]), ev)
    assert s["n_pairs"] == 5 and s["n_failed"] == 1
    assert s["rotation"]["inlier_ratio"] == {"0.1": 0.2, "1": 0.6, "5": 0.8}
    assert s["translation"]["inlier_ratio"] == {"0.1": 0.0, "1": 0.2, "5": 0.6}
    assert s["rotation"]["mean"] == pytest.approx(182.65 / 5)
    assert s["rotation"]["median"] == pytest.approx(0.5)
    assert s["translation"]["mean"] == pytest.approx(192.5 / 5)
    assert s["translation"]["median"] == pytest.approx(4.0)
    assert s["headline"] == {
        "rot_inlier_0.1": 0.2, "rot_mean": pytest.approx(36.53), "rot_median": pytest.approx(0.5),
        "trans_inlier_5": 0.6, "trans_mean": pytest.approx(38.5), "trans_median": pytest.approx(4.0),
    }


def test_summarize_even_count_median_and_default_thresholds():
    rot = [0.01, 0.03, 0.3, 3.0]
    trans = [1.5, 2.0, 2.5, 20.0]
    s = summarize(frame(rot, trans), EV)
    assert s["n_failed"] == 0
    assert s["rotation"]["median"] == pytest.approx((0.03 + 0.3) / 2)
    assert s["translation"]["median"] == pytest.approx(2.25)
    assert list(s["rotation"]["inlier_ratio"]) == [f"{t:g}" for t in EV["thresholds_deg"]]
    assert s["rotation"]["inlier_ratio"]["0.01"] == 0.0
    assert s["rotation"]["inlier_ratio"]["0.02"] == 0.25
    assert s["rotation"]["inlier_ratio"]["0.5"] == 0.75
    assert s["rotation"]["inlier_ratio"]["10"] == 1.0
    assert s["headline"]["rot_inlier_0.1"] == 0.5
    assert s["headline"]["trans_inlier_2"] == 0.25  # 2.0 itself is not below 2
    assert s["headline"]["trans_mean"] == pytest.approx(26.0 / 4)


# --------------------------------------------------------------------- pose_errors


def reference_errors(R_est, t_est, R_gt, t_gt):
    r = [np.rad2deg(np.linalg.norm(cv2.Rodrigues(a @ b.T)[0])) for a, b in zip(R_est, R_gt)]
    t = [S.translation_error_deg(a, b) for a, b in zip(t_est, t_gt)]
    return np.array(r), np.array(t)


def test_pose_errors_match_reference():
    rng = np.random.default_rng(3)
    P = 12
    R_gt = Rotation.random(P, random_state=1).as_matrix()
    angles = np.r_[0.01, 0.5, 3.0, 45.0, 120.0, 179.0, rng.uniform(0, 170, P - 6)]
    axes = rng.normal(size=(P, 3))
    dR = Rotation.from_rotvec(axes / np.linalg.norm(axes, axis=1, keepdims=True) * np.deg2rad(angles[:, None])).as_matrix()
    R_est = dR @ R_gt
    t_gt = rng.normal(size=(P, 3)) * 2.0
    t_est = rng.normal(size=(P, 3))
    t_est[0] = 0.3 * t_gt[0]   # same direction, other scale: 0 deg
    t_est[1] = -5.0 * t_gt[1]  # flipped: 180 deg
    r, t = pose_errors(R_est, t_est, R_gt, t_gt)
    r_ref, t_ref = reference_errors(R_est, t_est, R_gt, t_gt)
    np.testing.assert_allclose(r, angles, atol=1e-6)
    np.testing.assert_allclose(r, r_ref, atol=1e-6)
    np.testing.assert_allclose(r, [S.rotation_error_deg(a, b) for a, b in zip(R_est, R_gt)], atol=1e-6)
    np.testing.assert_allclose(t, t_ref, atol=1e-6)
    assert t[0] == pytest.approx(0.0, abs=1e-5) and t[1] == pytest.approx(180.0, abs=1e-5)


def test_pose_errors_zero_for_equal_and_double_for_transposed():
    # Equal rotations give 0; R^T against R gives twice the angle (0.3 rad each).
    R_gt = Rotation.from_rotvec([0.0, 0.3, 0.0]).as_matrix()
    R_est = Rotation.from_rotvec([0.0, 0.3, 0.0]).as_matrix()
    r, _ = pose_errors(R_est[None], np.ones((1, 3)), R_gt[None], np.ones((1, 3)))
    assert r[0] == pytest.approx(0.0, abs=1e-6)
    r, _ = pose_errors(R_est.T[None], np.ones((1, 3)), R_gt[None], np.ones((1, 3)))
    assert r[0] == pytest.approx(np.rad2deg(0.6), abs=1e-6)


# --------------------------------------------------------------------- estimate_pairs


N_MAX = 400


def record(sc, n_valid: int, seq: str, f1: int) -> PairRecord:
    valid = np.arange(N_MAX) < n_valid
    p1 = np.zeros((N_MAX, 2), np.float32)
    p2 = np.zeros((N_MAX, 2), np.float32)
    p1[:n_valid], p2[:n_valid] = sc.x1[:n_valid], sc.x2[:n_valid]
    # Padding holds garbage that would wreck the estimate if the mask were ignored.
    rng = np.random.default_rng(f1)
    p1[n_valid:] = rng.uniform(0, 416, (N_MAX - n_valid, 2))
    p2[n_valid:] = rng.uniform(0, 128, (N_MAX - n_valid, 2))
    score = np.where(valid, 0.5, 0.0).astype(np.float32)
    return PairRecord(p1, p2, score, valid, n_valid + 17, sc.K1, sc.K2, sc.R, sc.t, seq, f1, f1 + 1, (128, 416))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    path = tmp_path_factory.mktemp("cache") / "sift" / "synth" / "test.h5"
    scenes = [S.make_scene(200 + i, n=N_MAX, noise_px=0.0, outlier_frac=0.0) for i in range(5)]
    n_valid = [N_MAX, 120, 5, 300, 250]  # pair 2 has only 5 valid matches
    seqs = ["09", "09", "09", "10", "10"]
    f1 = [0, 1, 2, 0, 1]
    with CacheWriter(path, len(scenes), N_MAX, {"features": "sift", "feature_params": {}, "domain": "synth", "split": "test"}) as w:
        for sc, n, s, f in zip(scenes, n_valid, seqs, f1):
            w.add(record(sc, n, s, f))
    return path, scenes, n_valid, seqs, f1


@pytest.mark.parametrize("variant", ["Si-MAGSAC", "Si-Ran"])
def test_estimate_pairs_end_to_end(cache, variant):
    path, scenes, n_valid, seqs, f1 = cache
    df = estimate_pairs(PARAMS, variant, path, progress=False)
    assert len(df) == 5
    assert list(df["seq"]) == seqs
    assert list(df["frame1"]) == f1 and list(df["frame2"]) == [f + 1 for f in f1]
    assert list(df["n_valid"]) == n_valid
    assert list(df["n_matches"]) == [n + 17 for n in n_valid]
    assert list(df["failed"]) == [0, 0, 1, 0, 0]
    fe = EV["failure_error_deg"]
    assert fe == 180.0
    ok = df["failed"] == 0
    assert (df.loc[~ok, "rot_err_deg"] == fe).all() and (df.loc[~ok, "trans_err_deg"] == fe).all()
    assert (df.loc[~ok, "inliers"] == 0).all()
    assert (df.loc[ok, "rot_err_deg"] < 0.2).all(), df["rot_err_deg"]
    assert (df.loc[ok, "trans_err_deg"] < 2.0).all(), df["trans_err_deg"]
    assert (df.loc[ok, "inliers"] > 0).all()
    # The stored pose is the estimator's, and the errors are those of an independent reference.
    est = get_estimator(PARAMS["variants"][variant]["pose"])
    pose = PARAMS["estimators"][PARAMS["variants"][variant]["pose"]]
    for i in np.flatnonzero(ok):
        sc, n = scenes[i], n_valid[i]
        e = est(sc.x1[:n].astype(np.float32), sc.x2[:n].astype(np.float32), sc.K1, sc.K2, pose)
        row = df.iloc[i]
        R = row[POSE_COLUMNS[:9]].to_numpy(float).reshape(3, 3)
        t = row[POSE_COLUMNS[9:]].to_numpy(float)
        np.testing.assert_allclose(R, e.R, atol=1e-9)
        np.testing.assert_allclose(t, e.t, atol=1e-9)
        assert row["inliers"] == e.inliers
        assert row["rot_err_deg"] == pytest.approx(S.rotation_error_deg(R, sc.R), abs=1e-6)
        assert row["trans_err_deg"] == pytest.approx(S.translation_error_deg(t, sc.t), abs=1e-6)
    s = summarize(df, EV)
    assert s["n_failed"] == 1 and s["n_pairs"] == 5
    assert s["rotation"]["inlier_ratio"]["0.2"] == pytest.approx(0.8)


def test_estimate_pairs_empty_cache(tmp_path):
    path = tmp_path / "empty.h5"
    with CacheWriter(path, 0, N_MAX, {"features": "sift", "feature_params": {}, "domain": "synth", "split": "test"}):
        pass
    with pytest.raises(ValueError, match="no pairs"):
        estimate_pairs(PARAMS, "Si-Ran", path, progress=False)


@pytest.fixture(scope="module")
def noisy_cache(tmp_path_factory):
    """Three pairs with 0.15 px noise, where a 0.1 px and a 0.2 px inlier band keep different sets."""
    path = tmp_path_factory.mktemp("noisy") / "test.h5"
    scenes = [S.make_scene(300 + i, n=N_MAX, noise_px=0.15, outlier_frac=0.2) for i in range(3)]
    with CacheWriter(path, len(scenes), N_MAX, {"features": "superpoint", "feature_params": {}, "domain": "synth", "split": "test"}) as w:
        for i, sc in enumerate(scenes):
            w.add(record(sc, N_MAX, "09", i))
    return path, scenes


def test_each_feature_type_gets_its_own_ransac_threshold(noisy_cache):
    """Sp-Ran runs findFundamentalMat at estimators.ransac.feature_threshold_px.superpoint, Si-Ran at
    threshold_px: each stored inlier mask equals OpenCV's own at that threshold, and not at the other."""
    path, scenes = noisy_cache
    ransac = PARAMS["estimators"]["ransac"]
    thresholds = {"Si-Ran": ransac["threshold_px"], "Sp-Ran": ransac["feature_threshold_px"]["superpoint"]}
    assert thresholds == {"Si-Ran": 0.1, "Sp-Ran": 0.2}

    def cv2_mask(sc, thr):
        _, m = cv2.findFundamentalMat(sc.x1.astype(np.float64), sc.x2.astype(np.float64), cv2.FM_RANSAC, thr,
                                      ransac["confidence"], ransac["max_iters"])
        return m.ravel().astype(bool)

    valid = np.ones((len(scenes), N_MAX), bool)
    for variant, thr in thresholds.items():
        other = sum(thresholds.values()) - thr
        masks = decode_masks(estimate_pairs(PARAMS, variant, path, progress=False), valid)
        for sc, m in zip(scenes, masks):
            np.testing.assert_array_equal(m, cv2_mask(sc, thr))
        assert any(not np.array_equal(m, cv2_mask(sc, other)) for sc, m in zip(scenes, masks))
