"""The diagnose stage (deepfepe.evaluate.diagnose): the weighted eight-point under uniform, oracle and
RANSAC-inlier weights and under a DeepF's own passes, on a cache of synthetic pairs with gross outliers."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from deepfepe.config import load_params
from deepfepe.features.cache import CacheWriter, PairRecord
from deepfepe.evaluate.diagnose import diagnose, true_distance
from deepfepe.checkpoint_files import TrainState, save_checkpoint
from deepfepe.pose.deepf import make_model
from tests.pose import synthetic_two_view as S

PARAMS = load_params([Path(__file__).resolve().parents[2] / "params.yaml"])
N_MAX = 300


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    d = tmp_path_factory.mktemp("diag")
    scenes = [S.make_scene(300 + i, n=250, noise_px=0.2, outlier_frac=0.35) for i in range(12)]
    with CacheWriter(d / "test.h5", len(scenes), N_MAX, {"features": "sift", "feature_params": {}, "domain": "synth", "split": "test"}) as w:
        for i, sc in enumerate(scenes):
            p1 = np.zeros((N_MAX, 2), np.float32)
            p2 = np.zeros((N_MAX, 2), np.float32)
            p1[:250], p2[:250] = sc.x1, sc.x2
            p1[250:], p2[250:] = 1e4, -1e4  # padding garbage
            valid = np.arange(N_MAX) < 250
            w.add(PairRecord(p1, p2, valid * 0.5, valid, 250, sc.K1, sc.K2, sc.R, sc.t, "09", i, i + 1, (128, 416)))
    torch.manual_seed(0)
    save_checkpoint(d / "df.pt", make_model(PARAMS["pe"]), None, TrainState(), "x")
    return d, scenes


def test_true_distance_is_zero_for_clean_matches_and_large_for_outliers(setup):
    _, scenes = setup
    sc = scenes[0]
    f = lambda a: np.asarray(a)[None]
    clean = true_distance(f(sc.x1_clean), f(sc.x2_clean), f(sc.K1), f(sc.K2), f(sc.R), f(sc.t))[0]
    assert clean.max() < 1e-6
    noisy = true_distance(f(sc.x1), f(sc.x2), f(sc.K1), f(sc.K2), f(sc.R), f(sc.t))[0]
    out = np.zeros(len(sc.x1), bool)
    out[sc.outliers] = True
    assert np.median(noisy[~out]) < 0.6 and np.median(noisy[out]) > 5.0


def test_rows_order_the_weightings_as_expected(setup):
    d, scenes = setup
    res = diagnose(PARAMS, d / "test.h5", d / "df.pt", progress=False)
    rows = {r["weights"].split(" ")[0]: r for r in res["rows"]}
    D = int(PARAMS["pe"]["model"]["passes"])
    assert [r["weights"] for r in res["rows"]][3:] == [f"pass_{k}" for k in range(1, D + 1)]
    assert res["n_pairs"] == 12 and res["mean_matches"] == 250
    # 35 % gross outliers (and noisy inliers beyond 1 px): the true-inlier fraction is below 0.65.
    assert 0.5 < res["true_inlier_fraction"] < 0.65
    assert rows["oracle"]["inlier_mass"] == pytest.approx(1.0)
    assert rows["uniform"]["inlier_mass"] == pytest.approx(res["true_inlier_fraction"], abs=1e-9)
    # Effective points: every valid match for uniform weights, the true inliers for the oracle (equal
    # weights: exactly their count), and a softmax weighting strictly inside (1, N).
    assert rows["uniform"]["effective_points"] == pytest.approx(250.0)
    f = lambda a: np.asarray(a, np.float64)[None]
    counts = [int((true_distance(f(sc.x1), f(sc.x2), f(sc.K1), f(sc.K2), f(sc.R), f(sc.t))[0] < float(res["oracle_px"])).sum()) for sc in scenes]
    assert rows["oracle"]["effective_points"] == pytest.approx(float(np.median(counts)))
    assert all(1.0 < rows[f"pass_{k}"]["effective_points"] < 250.0 for k in range(1, D + 1))
    # Uniform weights are wrecked by the outliers; the oracle and RANSAC's inliers are not.
    assert rows["uniform"]["rot_median"] > 5 * rows["oracle"]["rot_median"]
    assert rows["oracle"]["rot_median"] < 0.2 and rows["oracle"]["trans_median"] < 2.0
    assert rows["ransac_inliers"]["rot_median"] < 0.3 and rows["ransac_inliers"]["inlier_mass"] > 0.95
    # An untrained network: its passes score close to uniform weights, far from the oracle.
    assert all(rows[f"pass_{k}"]["inlier_mass"] < 0.9 for k in range(1, D + 1))
    assert rows[f"pass_{D}"]["rot_median"] > 3 * rows["oracle"]["rot_median"]


def test_ransac_evaluations_inlier_sets_give_the_same_diagnosis(setup):
    """The RANSAC evaluation's per-pair inlier masks (the diagnose stage reads them instead of running
    RANSAC again) equal the diagnose stage's own RANSAC run, and so does the whole diagnosis."""
    from deepfepe.evaluate.pose_eval import decode_masks, encode_mask, estimate_pairs
    from deepfepe.evaluate.diagnose import ransac_inliers

    d, _ = setup
    table = estimate_pairs(PARAMS, "Si-Ran", d / "test.h5", progress=False)
    from deepfepe.features.cache import CorrespondenceCache

    with CorrespondenceCache(d / "test.h5") as c:
        cache = c.read(fields=("pts1", "pts2", "valid"))
    valid = cache["valid"].astype(bool)
    own = ransac_inliers(cache["pts1"].astype(np.float64), cache["pts2"].astype(np.float64), valid, PARAMS["estimators"]["ransac"])
    given = decode_masks(table, valid)
    assert own.any() and np.array_equal(given, own)
    assert (table["inliers"] <= given.sum(1)).all()  # recoverPose keeps a subset of RANSAC's inliers
    assert diagnose(PARAMS, d / "test.h5", d / "df.pt", progress=False, ransac_pairs=table) == \
        diagnose(PARAMS, d / "test.h5", d / "df.pt", progress=False)
    # Round trip of odd lengths, and a table of another cache is refused.
    m = np.array([True, False, True, True, False, False, True, True, False, True])
    assert encode_mask(None) == "" and np.array_equal(np.unpackbits(np.frombuffer(bytes.fromhex(encode_mask(m)), np.uint8))[:10].astype(bool), m)
    with pytest.raises(ValueError, match="does not belong"):
        decode_masks(table.iloc[1:], valid)


def test_diagnosis_of_superpoint_matches_runs_ransac_at_their_threshold(setup, tmp_path):
    """On a SuperPoint cache the diagnose stage's own RANSAC uses estimators.ransac's SuperPoint
    threshold, as the Sp-Ran evaluation does: both diagnoses agree, and differ from the SIFT one."""
    import shutil

    import h5py

    from deepfepe.evaluate.pose_eval import estimate_pairs

    d, _ = setup
    sp = tmp_path / "test.h5"
    shutil.copyfile(d / "test.h5", sp)
    with h5py.File(sp, "r+") as f:
        f.attrs["features"] = "superpoint"
    assert PARAMS["estimators"]["ransac"]["feature_threshold_px"]["superpoint"] != PARAMS["estimators"]["ransac"]["threshold_px"]
    table = estimate_pairs(PARAMS, "Sp-Ran", sp, progress=False)
    own = diagnose(PARAMS, sp, d / "df.pt", progress=False)
    assert diagnose(PARAMS, sp, d / "df.pt", progress=False, ransac_pairs=table) == own
    ransac = lambda res: next(r for r in res["rows"] if r["weights"] == "ransac_inliers")
    assert ransac(own) != ransac(diagnose(PARAMS, d / "test.h5", d / "df.pt", progress=False))
