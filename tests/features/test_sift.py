"""Tests for deepfepe.features.sift: grey conversion, SIFT matching, fixed-size cropping/padding."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path

import cv2
import numpy as np
import pytest
import skimage.data

from deepfepe.config import load_params
from deepfepe.features import sift as sift_module
from deepfepe.features.sift import Keypoints, Matches, Sift, fixed_size, to_gray, two_nearest

PARAMS_FILE = Path(__file__).resolve().parents[2] / "params.yaml"
PARAMS = load_params([PARAMS_FILE])["features"]["sift"]


@lru_cache(maxsize=None)
def astronaut() -> np.ndarray:
    return skimage.data.astronaut()  # (512, 512, 3) uint8 RGB, shipped with scikit-image


def similarity(angle_deg: float, tx: float, ty: float, centre: tuple[float, float]) -> np.ndarray:
    a = np.deg2rad(angle_deg)
    c, s = np.cos(a), np.sin(a)
    Rm = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    to_c = np.array([[1.0, 0.0, -centre[0]], [0.0, 1.0, -centre[1]], [0.0, 0.0, 1.0]])
    back = np.array([[1.0, 0.0, centre[0] + tx], [0.0, 1.0, centre[1] + ty], [0.0, 0.0, 1.0]])
    return back @ Rm @ to_c


def apply_h(H: np.ndarray, x: np.ndarray) -> np.ndarray:
    h = np.hstack([x, np.ones((len(x), 1))]) @ H.T
    return h[:, :2] / h[:, 2:]


# --------------------------------------------------------------------- to_gray


def test_to_gray_uses_rgb_weights():
    img = astronaut()
    g = to_gray(img)
    assert g.shape == img.shape[:2] and g.dtype == np.uint8
    ref = 0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2]
    assert np.abs(g.astype(float) - ref).max() <= 1.0
    # Treating the input as BGR would be far off on this (strongly coloured) image.
    wrong = 0.114 * img[..., 0] + 0.587 * img[..., 1] + 0.299 * img[..., 2]
    assert np.abs(g.astype(float) - wrong).max() > 20


def test_to_gray_grey_passthrough_and_rgba():
    img = astronaut()
    g = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    np.testing.assert_array_equal(to_gray(g), g)
    rgba = np.dstack([img, np.full(img.shape[:2], 7, np.uint8)])
    np.testing.assert_array_equal(to_gray(rgba), g)


@pytest.mark.parametrize("shape", [(8, 8, 5), (8, 8, 2), (8, 8, 1), (2, 8, 8, 3), (8,)])
def test_to_gray_rejects_other_shapes(shape):
    with pytest.raises(ValueError, match="image"):
        to_gray(np.zeros(shape, np.uint8))


# --------------------------------------------------------------------- fixed_size


def make_matches(ratios) -> Matches:
    r = np.asarray(ratios, np.float32)
    k = len(r)
    p1 = np.stack([np.arange(k), 10 + np.arange(k)], 1).astype(np.float32) + 1
    p2 = p1 + 100
    return Matches(p1, p2, r)


def test_fixed_size_crops_best_ratio_first():
    m = make_matches([0.5, 0.2, 0.7, 0.2, 0.1])
    p1, p2, score, valid = fixed_size(m, 3)
    # Order by ratio, ties keep their input order: indices 4 (0.1), 1 (0.2), 3 (0.2).
    np.testing.assert_array_equal(p1, m.pts1[[4, 1, 3]])
    np.testing.assert_array_equal(p2, m.pts2[[4, 1, 3]])
    np.testing.assert_allclose(score, [0.9, 0.8, 0.8], atol=1e-6)
    np.testing.assert_array_equal(valid, [True, True, True])
    assert p1.dtype == p2.dtype == score.dtype == np.float32


def test_fixed_size_pads_with_invalid_zeros():
    m = make_matches([0.6, 0.3])
    p1, p2, score, valid = fixed_size(m, 5)
    assert p1.shape == p2.shape == (5, 2) and score.shape == valid.shape == (5,)
    np.testing.assert_array_equal(valid, [True, True, False, False, False])
    np.testing.assert_array_equal(p1[:2], m.pts1[[1, 0]])
    np.testing.assert_array_equal(p2[:2], m.pts2[[1, 0]])
    np.testing.assert_allclose(score[:2], [0.7, 0.4], atol=1e-6)
    assert not p1[2:].any() and not p2[2:].any() and not score[2:].any()


def test_fixed_size_no_matches():
    z = np.zeros((0, 2), np.float32)
    p1, p2, score, valid = fixed_size(Matches(z, z, np.zeros(0, np.float32)), 4)
    assert not valid.any() and not p1.any() and not p2.any() and not score.any()
    assert valid.shape == (4,)


def test_fixed_size_exact_n_keeps_all():
    m = make_matches([0.3, 0.1, 0.2])
    p1, p2, score, valid = fixed_size(m, 3)
    assert valid.all()
    np.testing.assert_array_equal(p1, m.pts1[[1, 2, 0]])
    assert np.all(np.diff(score) <= 0)  # best (highest score) first


# --------------------------------------------------------------------- detection and matching


@lru_cache(maxsize=None)
def warped_pair():
    img1 = astronaut()
    h, w = img1.shape[:2]
    H = similarity(4.0, 7.3, -4.6, (w / 2, h / 2))
    img2 = cv2.warpPerspective(img1, H, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)
    sift = Sift(PARAMS)
    k1, k2 = sift.detect(img1), sift.detect(img2)
    return sift, H, k1, k2, sift.match(k1, k2)


def test_matches_follow_known_homography():
    _, H, k1, k2, m = warped_pair()
    assert len(m.ratio) > 300
    assert len(m.ratio) <= len(k1.xy)  # at most one match per keypoint of image 1
    err = np.linalg.norm(apply_h(H, m.pts1.astype(np.float64)) - m.pts2, axis=1)
    assert np.mean(err < 1.0) > 0.9
    # The best-ratio matches that fixed_size keeps first are the most reliable.
    p1, p2, _, valid = fixed_size(m, 200)
    assert valid.all()
    err200 = np.linalg.norm(apply_h(H, p1.astype(np.float64)) - p2, axis=1)
    assert np.mean(err200 < 1.0) > 0.97


def test_keypoints_and_descriptors():
    _, _, k1, _, _ = warped_pair()
    assert k1.xy.dtype == np.float32 and k1.desc.dtype == np.float32
    assert k1.desc.shape == (len(k1.xy), 128)
    assert len(k1.xy) >= PARAMS["n_features"] * 0.9
    assert len(k1.xy) <= PARAMS["n_features"] + 10  # OpenCV may keep a few ties
    assert (k1.xy >= 0).all() and (k1.xy[:, 0] < 512).all() and (k1.xy[:, 1] < 512).all()


def test_ratio_test_matches_numpy_reference():
    _, _, k1, k2, m = warped_pair()
    ratio = PARAMS["ratio"]
    assert (m.ratio < ratio).all() and (m.ratio >= 0).all()
    # Brute-force 2-NN in numpy.
    a, b = k1.desc.astype(np.float64), k2.desc.astype(np.float64)
    d2 = (a * a).sum(1)[:, None] + (b * b).sum(1)[None] - 2 * a @ b.T
    d = np.sqrt(np.maximum(d2, 0))
    nn = np.argsort(d, axis=1, kind="stable")[:, :2]
    d1 = d[np.arange(len(a)), nn[:, 0]]
    dn = d[np.arange(len(a)), nn[:, 1]]
    r = d1 / dn
    clear = np.abs(r - ratio) > 1e-4  # exclude ratios at the threshold (float32 vs float64)
    keep = (r < ratio) & clear
    # Compare as multisets of (x1, y1, x2, y2, ratio): SIFT has several keypoints (orientations)
    # at one location, so positions alone repeat.
    got = np.hstack([m.pts1, m.pts2, m.ratio[:, None]]).astype(np.float64)
    got = got[np.abs(got[:, 4] - ratio) > 1e-4]
    exp = np.hstack([k1.xy[keep], k2.xy[nn[keep, 0]], r[keep, None]])
    got, exp = got[np.lexsort(got.T[::-1])], exp[np.lexsort(exp.T[::-1])]
    assert got.shape == exp.shape
    np.testing.assert_array_equal(got[:, :4], exp[:, :4])
    np.testing.assert_allclose(got[:, 4], exp[:, 4], atol=1e-4)
    assert ((r >= ratio) & clear).sum() > 100  # the test does reject candidates here


def _same(m1: Matches, m2: Matches) -> bool:
    return all(np.array_equal(getattr(m1, f), getattr(m2, f)) and getattr(m1, f).dtype == getattr(m2, f).dtype
               for f in ("pts1", "pts2", "ratio"))


def test_matching_gives_opencvs_matches_to_the_bit(monkeypatch):
    """The matrix-product 2-NN against cv2.BFMatcher.knnMatch: the same matches, in the same order,
    with the same float32 ratios, on the warped pair and on KITTI-sized crops of two frames; also
    when the distance matrix is built a few rows at a time."""
    sift, _, k1, k2, m = warped_pair()
    assert len(m.ratio) > 300 and _same(m, sift.match_opencv(k1, k2))
    img = astronaut()
    for dx in (0, 3, 11):
        a, b = sift.detect(img[100:228, 40:456]), sift.detect(img[102:230, 40 + dx:456 + dx])
        assert len(a.xy) > 100 and _same(sift.match(a, b), sift.match_opencv(a, b))
    monkeypatch.setattr(sift_module, "_ROWS", 7)
    assert _same(sift.match(k1, k2), m)
    # Descriptors that are not whole numbers (where the product is not exact) go to OpenCV.
    frac = Keypoints(k1.xy, k1.desc + np.float32(0.25))
    assert not sift_module._whole(frac.desc) and sift_module._whole(k1.desc)
    assert _same(sift.match(frac, k2), sift.match_opencv(frac, k2))


def test_two_nearest_against_a_float64_brute_force():
    """Indices and distances of the two nearest neighbours, ties included (whole-number entries
    repeat distances), against float64 distances sorted stably."""
    rng = np.random.default_rng(0)
    a = rng.integers(0, 4, (300, 128)).astype(np.float32)  # small entries: many equal distances
    b = np.vstack([rng.integers(0, 4, (200, 128)), a[:20]]).astype(np.float32)  # some exact duplicates (distance 0)
    idx, d1, d2 = two_nearest(a, b)
    d = np.sqrt(((a.astype(np.float64)[:, None] - b.astype(np.float64)[None]) ** 2).sum(-1))
    nn = np.argsort(d, axis=1, kind="stable")[:, :2]
    rows = np.arange(len(a))
    np.testing.assert_array_equal(idx, nn[:, 0])  # the first of equal nearest ones, as argmin
    np.testing.assert_array_equal(d1, d[rows, nn[:, 0]].astype(np.float32))
    np.testing.assert_array_equal(d2, d[rows, nn[:, 1]].astype(np.float32))
    assert (d1[:20] == 0).all() and len(np.unique(d1)) < len(d1)
    # The largest entries (255) stay exact: float32 holds the squared distances of 128 of them.
    big = np.zeros((2, 128), np.float32)
    big[1] = 255.0
    _, e1, _ = two_nearest(big[:1], np.vstack([big[1:], big[1:] - 1]))
    assert e1[0] == np.float32(np.sqrt(128 * 254.0 ** 2))


def test_stricter_ratio_gives_subset():
    _, _, k1, k2, m = warped_pair()
    strict = Sift({**PARAMS, "ratio": 0.5}).match(k1, k2)
    assert 0 < len(strict.ratio) < len(m.ratio)
    assert (strict.ratio < 0.5).all()
    loose = {(tuple(p), tuple(q)) for p, q in zip(m.pts1.tolist(), m.pts2.tolist())}
    assert {(tuple(p), tuple(q)) for p, q in zip(strict.pts1.tolist(), strict.pts2.tolist())} <= loose


def test_grey_and_rgb_input_give_identical_keypoints():
    img = astronaut()[100:228, 40:456]  # a KITTI-sized 128 x 416 crop
    sift = Sift(PARAMS)
    rgb = sift.detect(img)
    grey = sift.detect(cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY))
    assert len(rgb.xy) > 100
    np.testing.assert_array_equal(rgb.xy, grey.xy)
    np.testing.assert_array_equal(rgb.desc, grey.desc)
    # ... and differ from what the channel-swapped (BGR) reading of the same array gives.
    bgr = sift.detect(cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_BGR2GRAY))
    assert len(bgr.xy) != len(rgb.xy) or not np.array_equal(bgr.xy, rgb.xy)


def test_constant_images_give_no_matches():
    sift = Sift(PARAMS)
    flat = np.full((128, 416, 3), 120, np.uint8)
    k = sift.detect(flat)
    assert len(k.xy) == 0 and k.xy.shape == (0, 2) and k.desc.shape == (0, 128)
    m = sift.match(k, k)
    assert len(m.ratio) == 0 and m.pts1.shape == (0, 2)
    textured = sift.detect(astronaut()[:128, :416])
    assert len(sift.match(textured, k).ratio) == 0
    assert len(sift.match(k, textured).ratio) == 0
    p1, p2, score, valid = fixed_size(m, 10)
    assert not valid.any()


def test_single_keypoint_gives_no_matches():
    sift = Sift(PARAMS)
    textured = sift.detect(astronaut())
    one = Keypoints(textured.xy[:1], textured.desc[:1])
    assert len(sift.match(textured, one).ratio) == 0  # the ratio test needs 2 neighbours in b
