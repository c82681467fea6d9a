"""Tests for deepfepe.evaluate.correspondence_quality: epipolar inlier fractions of cached matches."""
from __future__ import annotations


import numpy as np
import pytest

from deepfepe.features.cache import CacheWriter, PairRecord
from deepfepe.evaluate.correspondence_quality import correspondence_quality
from tests.pose import synthetic_two_view as S


THRESHOLDS = [0.2, 0.5, 1.0, 2.0]
N_MAX = 60
ATTRS = {"features": "sift", "feature_params": {}, "domain": "synth", "split": "test"}
K_OTHER = np.array([[200.0, 0.0, 201.0], [0.0, 203.0, 61.0], [0.0, 0.0, 1.0]])


def point_line_distance(x: np.ndarray, l: np.ndarray) -> np.ndarray:
    """|l . (x, 1)| / |(l0, l1)| for (M, 2) points and (M, 3) lines."""
    xh = np.hstack([x, np.ones((len(x), 1))])
    return np.abs((xh * l).sum(1)) / np.hypot(l[:, 0], l[:, 1])


def symmetric_distance(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """d(x2, F x1) + d(x1, F^T x2), pixels."""
    x1h = np.hstack([x1, np.ones((len(x1), 1))])
    x2h = np.hstack([x2, np.ones((len(x2), 1))])
    return point_line_distance(x2, x1h @ F.T) + point_line_distance(x1, x2h @ F)


def displaced(sc, offsets: np.ndarray) -> np.ndarray:
    """x2 moved by ``offsets`` px perpendicular to its epipolar line l2 = F x1."""
    F = S.fundamental(sc.R, sc.t, sc.K1, sc.K2)
    n = len(offsets)
    l2 = np.hstack([sc.x1_clean[:n], np.ones((n, 1))]) @ F.T
    normal = l2[:, :2] / np.hypot(l2[:, 0], l2[:, 1])[:, None]
    return sc.x2_clean[:n] + offsets[:, None] * normal


def make_record(sc, x2: np.ndarray, n_valid: int, seq: str, f1: int) -> PairRecord:
    """The first n_valid entries valid; padding holds *exact* correspondences (distance 0)."""
    valid = np.arange(N_MAX) < n_valid
    p1 = sc.x1_clean[:N_MAX].astype(np.float32).copy()
    p2 = sc.x2_clean[:N_MAX].astype(np.float32).copy()
    p2[:n_valid] = x2[:n_valid]
    return PairRecord(p1, p2, np.where(valid, 0.5, 0.0).astype(np.float32), valid, n_valid,
                      sc.K1, sc.K2, sc.R, sc.t, seq, f1, f1 + 1, (128, 416))


@pytest.fixture(scope="module")
def quality_case(tmp_path_factory):
    path = tmp_path_factory.mktemp("cq") / "c.h5"
    rng = np.random.default_rng(0)
    # Offset magnitudes (random signs); the symmetric distance is then computed independently.
    pairs = [
        (S.make_scene(10, n=N_MAX, noise_px=0, outlier_frac=0), np.array([0.02, 0.05, 0.08, 0.3, 0.35, 0.6, 1.5, 4.0, 9.0, 30.0]), 10),
        (S.make_scene(11, n=N_MAX, noise_px=0, outlier_frac=0, K2=K_OTHER), rng.uniform(0.0, 2.5, 37), 37),
        (S.make_scene(12, n=N_MAX, noise_px=0, outlier_frac=0), rng.uniform(0.0, 0.4, 25), 25),
        (S.make_scene(13, n=N_MAX, noise_px=0, outlier_frac=0), np.zeros(0), 0),  # no valid match
    ]
    expected_frac, counts = [], []
    with CacheWriter(path, len(pairs), N_MAX, ATTRS) as w:
        for i, (sc, mag, n) in enumerate(pairs):
            off = mag * rng.choice([-1.0, 1.0], len(mag))
            x2 = displaced(sc, off)
            rec = make_record(sc, x2, n, "00", i)
            w.add(rec)
            # Expected distances from the stored float32 points (what the metric sees).
            F = S.fundamental(sc.R, sc.t, sc.K1, sc.K2)
            d = symmetric_distance(F, rec.pts1[:n].astype(float), rec.pts2[:n].astype(float))
            # The construction: the image-2 half of the distance is the chosen offset.
            l2 = np.hstack([rec.pts1[:n], np.ones((n, 1))]) @ F.T
            np.testing.assert_allclose(point_line_distance(rec.pts2[:n].astype(float), l2), np.abs(off), atol=2e-4)
            for th in THRESHOLDS:  # no distance so close to a threshold that rounding decides
                assert np.all(np.abs(d - th) > 1e-3)
            expected_frac.append([np.mean(d < th) if n else 0.0 for th in THRESHOLDS])
            counts.append(n)
    return path, np.array(expected_frac), np.array(counts)


def test_inlier_fractions(quality_case):
    path, frac, counts = quality_case
    q = correspondence_quality(path, THRESHOLDS)
    assert q["n_pairs"] == 4
    assert list(q["inlier_ratio"]) == ["0.2", "0.5", "1", "2"]
    for k, th in enumerate(THRESHOLDS):
        assert q["inlier_ratio"][f"{th:g}"] == pytest.approx(frac[:, k].mean(), abs=1e-12)
    # The result is not trivially 0 or 1, and grows with the threshold.
    vals = list(q["inlier_ratio"].values())
    assert 0.0 < vals[0] < vals[1] < vals[2] < vals[3] < 0.75
    # If the padding (exact points) were counted, or the empty pair skipped, values would differ.
    assert frac[3].tolist() == [0.0] * 4


def test_first_pair_closed_form(quality_case):
    """Pair 0 has 10 matches with image-2 offsets 0.02 .. 30 px; check its own fractions."""
    path, frac, _ = quality_case
    # Symmetric distance >= the image-2 offset, so at most 3 / 5 / 6 / 7 of 10 are below 0.2 / 0.5 / 1 / 2.
    assert frac[0, 0] <= 0.3 and frac[0, 1] <= 0.5 and frac[0, 2] <= 0.6 and frac[0, 3] <= 0.7
    assert frac[0, 3] >= 0.3


def test_match_counts(quality_case):
    path, _, counts = quality_case
    q = correspondence_quality(path, THRESHOLDS)
    assert q["matches_mean"] == pytest.approx((10 + 37 + 25 + 0) / 4)
    assert q["matches_median"] == pytest.approx((10 + 25) / 2)


def test_exact_matches_are_all_inliers(tmp_path):
    path = tmp_path / "exact.h5"
    scs = [S.make_scene(20 + i, n=N_MAX, noise_px=0, outlier_frac=0) for i in range(3)]
    with CacheWriter(path, 3, N_MAX, ATTRS) as w:
        for i, sc in enumerate(scs):
            w.add(make_record(sc, sc.x2_clean, N_MAX, "01", i))
    q = correspondence_quality(path, THRESHOLDS)
    assert q["inlier_ratio"] == {"0.2": 1.0, "0.5": 1.0, "1": 1.0, "2": 1.0}
    assert q["matches_mean"] == N_MAX and q["matches_median"] == N_MAX


def test_wrong_pose_gives_outliers(tmp_path):
    """Ground truth in the cache decides: storing the reversed translation makes matches fail."""
    path = tmp_path / "wrong.h5"
    sc = S.make_scene(30, n=N_MAX, noise_px=0, outlier_frac=0)
    rec = make_record(sc, sc.x2_clean, N_MAX, "01", 0)
    rec.t = sc.t + np.array([0.5, 0.0, 0.0])  # another baseline direction
    with CacheWriter(path, 1, N_MAX, ATTRS) as w:
        w.add(rec)
    q = correspondence_quality(path, THRESHOLDS)
    F = S.fundamental(sc.R, rec.t, sc.K1, sc.K2)
    d = symmetric_distance(F, rec.pts1.astype(float), rec.pts2.astype(float))
    assert q["inlier_ratio"]["2"] == pytest.approx(np.mean(d < 2.0))
    assert q["inlier_ratio"]["2"] < 0.9


def test_empty_cache_raises(tmp_path):
    path = tmp_path / "empty.h5"
    with CacheWriter(path, 0, N_MAX, ATTRS):
        pass
    with pytest.raises(ValueError, match="no pairs"):
        correspondence_quality(path, THRESHOLDS)
