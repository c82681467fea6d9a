"""Tests for deepfepe.fe_data.primitives and .shapes: synthetic-shapes rendering, labels and the HDF5 split file."""
from __future__ import annotations

from pathlib import Path

import cv2
import h5py
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from deepfepe.fe_data import primitives
from deepfepe.fe_data.primitives import PRIMITIVES, draw_shape
from deepfepe.fe_data.shapes import ShapesFileError, generate_split, image_rng, read_shapes_h5, write_shapes_h5

SIZE = (120, 160)
CORNER_PRIMITIVES = ("lines", "polygon", "multiple_polygons", "star", "checkerboard", "stripes", "cube")
SUBPIX = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 60, 1e-4)


def corner_response(img: np.ndarray) -> np.ndarray:
    """Shi-Tomasi response (H, W), max over each 3x3 neighbourhood, scaled so the image max is 1."""
    r = cv2.cornerMinEigenVal(img.astype(np.float32), 3, 3)
    r = cv2.dilate(r, np.ones((3, 3), np.uint8))
    return r / r.max()


def sample(resp: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """resp at the nearest pixel of each (x, y) point (clipped to the image)."""
    H, W = resp.shape
    x = np.clip(np.rint(pts[:, 0]).astype(int), 0, W - 1)
    y = np.clip(np.rint(pts[:, 1]).astype(int), 0, H - 1)
    return resp[y, x]


def images_of(primitive: str, n: int, seed: int = 11, **kw) -> list[tuple[np.ndarray, np.ndarray]]:
    p = PRIMITIVES.index(primitive)
    return [draw_shape(primitive, image_rng(seed, "test", p, i), SIZE, **kw) for i in range(n)]


def test_primitive_names():
    assert PRIMITIVES == ("lines", "polygon", "multiple_polygons", "ellipses", "star",
                          "checkerboard", "stripes", "cube", "gaussian_noise")
    with pytest.raises(ValueError, match="unknown primitive"):
        draw_shape("circle", np.random.default_rng(0), SIZE)


def test_generate_split_covers_every_primitive_and_is_deterministic():
    n = 2
    images, kps, labels = generate_split(n, SIZE, seed=3, split="train")
    N = n * len(PRIMITIVES)
    assert images.shape == (N, *SIZE) and images.dtype == np.uint8
    assert len(kps) == N and all(k.dtype == np.float32 and k.ndim == 2 and k.shape[1] == 2 for k in kps)
    assert labels.shape == (N,) and np.array_equal(np.bincount(labels, minlength=9), np.full(9, n))
    for p in range(len(PRIMITIVES)):
        has_kps = [len(k) > 0 for k, l in zip(kps, labels) if l == p]
        assert all(has_kps) if PRIMITIVES[p] not in ("ellipses", "gaussian_noise") else not any(has_kps)
    assert all(img.std() > 3 for img in images)  # something was drawn

    again = generate_split(n, SIZE, seed=3, split="train")
    assert np.array_equal(again[0], images) and np.array_equal(again[2], labels)
    assert all(np.array_equal(a, b) for a, b in zip(again[1], kps))

    for other in (generate_split(n, SIZE, seed=4, split="train"), generate_split(n, SIZE, seed=3, split="val")):
        assert all(not np.array_equal(a, b) for a, b in zip(other[0], images))

    # Per-image seeding: a smaller split is a prefix, and any image can be drawn on its own.
    one = generate_split(1, SIZE, seed=3, split="train")
    assert np.array_equal(one[0], images[::n])
    p = PRIMITIVES.index("cube")
    img, k = draw_shape("cube", image_rng(3, "train", p, 1), SIZE)
    assert np.array_equal(img, images[p * n + 1]) and np.array_equal(k, kps[p * n + 1])


@pytest.mark.parametrize("primitive", CORNER_PRIMITIVES)
def test_keypoints_sit_on_corner_response(primitive):
    """Labels score far above random pixels; the same labels moved 4 px do not."""
    at_kp, shifted_x, shifted_y, rand = [], [], [], []
    for img, k in images_of(primitive, 8):
        assert len(k) > 0
        resp = corner_response(img)
        g = np.random.default_rng(len(rand))
        rnd = sample(resp, np.c_[g.uniform(0, SIZE[1] - 1, 400), g.uniform(0, SIZE[0] - 1, 400)])
        floor = np.median(rnd) + 1e-6
        # Every label (not only most): a covered or hidden vertex sits in a flat face, ~ floor.
        assert np.all(sample(resp, k) > 50 * floor), primitive
        at_kp.append(sample(resp, k))
        shifted_x.append(sample(resp, k + [4, 0]))
        shifted_y.append(sample(resp, k + [0, 4]))
        rand.append(rnd)
    at_kp, rand = np.concatenate(at_kp), np.concatenate(rand)
    med = float(np.median(at_kp))
    assert med > 5 * np.median(rand) and med > 3 * np.percentile(rand, 90)
    for moved in (np.concatenate(shifted_x), np.concatenate(shifted_y)):
        assert np.median(moved) < med / 4, (primitive, med, np.median(moved))


def _on_hull(pts: np.ndarray, tol: float = 0.5) -> np.ndarray:
    """(N,) True where a point lies within tol of the convex hull's boundary."""
    hull = pts[ConvexHull(pts).vertices]
    d = np.full(len(pts), np.inf)
    for a, b in zip(hull, np.roll(hull, -1, axis=0)):
        t = np.clip((pts - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
        d = np.minimum(d, np.linalg.norm(pts - (a + t[:, None] * (b - a)), axis=1))
    return d < tol


def test_checkerboard_keypoints_match_detected_corners():
    """Every grid corner is labelled and matches a goodFeaturesToTrack corner refined by cornerSubPix.

    Inner X-corners are unbiased for that detector, so they must agree to 0.3 px. At the board's
    rim (T- and L-junctions, whose three/two grey levels differ) the gradient-based refinement is
    biased by up to ~2 px under blur, so there most, not all, must be within 1.5 px. Conversely
    every strong detected corner must be near a label (no corner left unlabelled).
    """
    outer_d, recall = [], []
    for img, k in images_of("checkerboard", 10, blur_sigma=0.5):
        assert len(k) >= 9
        found = cv2.goodFeaturesToTrack(img, 500, 0.01, 3).astype(np.float32)
        found = cv2.cornerSubPix(img.astype(np.float32), found, (3, 3), (-1, -1), SUBPIX).reshape(-1, 2)
        dist = np.linalg.norm(k[:, None] - found[None], axis=2)
        d = dist.min(1)
        strong = cv2.goodFeaturesToTrack(img, 500, 0.05, 3).reshape(-1, 2)
        recall.append(np.linalg.norm(strong[:, None] - k[None], axis=2).min(1) <= 2.5)
        rim = _on_hull(k)
        assert (~rim).sum() >= 1 and d[~rim].max() < 0.3, d[~rim]
        outer_d.append(d[rim])
    outer_d = np.concatenate(outer_d)
    assert np.mean(outer_d <= 1.5) >= 0.85 and outer_d.max() < 3.5
    assert np.mean(np.concatenate(recall)) >= 0.95


def test_cube_labels_seven_visible_vertices():
    for img, k in images_of("cube", 10):
        assert len(k) == 7  # the box is drawn whole, the hidden vertex is not labelled
        assert (~_on_hull(k, tol=1.0)).sum() == 1  # only the central Y-junction is interior


@pytest.mark.parametrize("primitive", ["ellipses", "gaussian_noise"])
def test_negative_classes_have_no_keypoints(primitive):
    for img, k in images_of(primitive, 10):
        assert k.shape == (0, 2) and k.dtype == np.float32
        assert img.std() > 3
    noisy = images_of("gaussian_noise", 3)
    # noise is pixel-level: neighbouring pixels differ (the smooth background alone would not)
    assert all(np.abs(np.diff(img.astype(float), axis=1)).mean() > 5 for img, _ in noisy)


@pytest.mark.parametrize("upscale", [4, 3])
def test_square_keypoints_follow_pixel_centre_convention(upscale):
    """A white square at integer big-image corners: labels equal (x_big + 0.5) / u - 0.5 and sit on
    the rendered square's edges (centroid and width of the drawn square agree)."""
    H, W = 40, 56
    x0, y0, x1, y1 = 37, 50, 121, 110
    square = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], np.float64)
    expect = (square + 0.5) / upscale - 0.5
    for blur in (0.0, 0.8):
        big = np.zeros((H * upscale, W * upscale), np.uint8)
        primitives._fill(big, square, 255)
        img, k = primitives._finish(big, square, (H, W), upscale, blur)
        np.testing.assert_allclose(k, expect, atol=1e-6)
        cov = img.astype(np.float64) / 255
        yy, xx = np.mgrid[:H, :W]
        centroid = np.array([(cov * xx).sum(), (cov * yy).sum()]) / cov.sum()
        np.testing.assert_allclose(centroid, k.mean(0), atol=0.02)
        # Side lengths: coverage summed along the middle row / column. cv2 antialiases along x
        # only and puts horizontal edges on the nearest big-image row, hence the y tolerance.
        np.testing.assert_allclose(cov[int(round(k[:, 1].mean()))].sum(), (x1 - x0) / upscale, atol=0.06)
        np.testing.assert_allclose(cov[:, int(round(k[:, 0].mean()))].sum(), (y1 - y0) / upscale, atol=1 / upscale)


def test_keypoints_keep_a_margin_inside_the_image():
    big = np.zeros((80, 80), np.uint8)
    pts = np.array([[1.0, 40], [6.0, 40], [40, 40], [73.0, 40], [78.0, 40], [40, -2]])
    _, k = primitives._finish(big, pts, (20, 20), 4, 0.0)
    # x_out = (x + 0.5) / 4 - 0.5: 1 -> -0.125, 6 -> 1.125, 73 -> 17.875, 78 -> 19.125 (> 20 - 2)
    np.testing.assert_allclose(k[:, 0], [1.125, 9.625, 17.875])


def test_stack_drops_covered_vertices_and_adds_junctions():
    """Three squares painted in order: a vertex under a later square disappears, visible edge
    crossings become junction keypoints."""
    canvas = np.zeros((200, 200), np.uint8)
    labels = np.zeros_like(canvas)
    sq = lambda a, b, c, d: np.array([[a, b], [c, b], [c, d], [a, d]], np.float64)
    polys = [sq(40, 40, 120, 120), sq(100, 100, 160, 160), sq(150, 150, 190, 190)]
    for i, (p, v) in enumerate(zip(polys, (80, 160, 240)), start=1):
        primitives._paint_polygon(canvas, labels, p, v, i)
    got = primitives._stack_keypoints(labels, polys, radius=8.0)
    expect = [(40, 40), (120, 40), (40, 120),  # A minus (120, 120), covered by B
              (100, 100), (160, 100), (100, 160),  # B minus (160, 160), covered by C
              (120, 100), (100, 120),  # edges of A and B cross
              (160, 150), (150, 160),  # edges of B and C cross
              (150, 150), (190, 150), (190, 190), (150, 190)]  # C, on top
    assert sorted(map(tuple, got.round(6).tolist())) == sorted(map(tuple, np.array(expect, float).tolist()))
    assert canvas[130, 130] == 160 and canvas[110, 110] == 160 and canvas[60, 60] == 80


def test_h5_round_trip(tmp_path: Path):
    images, kps, labels = generate_split(2, (48, 64), seed=5, split="val")
    path = tmp_path / "shapes" / "val.h5"
    extra = {"seed": 5, "split": "val", "upscale": 4, "params": {"blur": [0.5, 1.0]}}
    write_shapes_h5(path, images, kps, labels, extra)
    assert sorted(p.name for p in path.parent.iterdir()) == ["val.h5"]  # no temp file left
    with h5py.File(path, "r") as f:
        assert f["images"].compression == "gzip" and f["images"].chunks is not None
        assert f["keypoints"].dtype == np.float32 and f["offsets"].dtype == np.int64 and f["labels"].dtype == np.int8
    r_images, r_kps, r_labels, attrs = read_shapes_h5(path)
    assert r_images.dtype == np.uint8 and np.array_equal(r_images, images)
    assert np.array_equal(r_labels, labels)
    assert len(r_kps) == len(kps) and all(a.dtype == np.float32 and np.array_equal(a, b) for a, b in zip(r_kps, kps))
    assert attrs["format_version"] == 1 and attrs["primitives"] == list(PRIMITIVES)
    assert attrs["size"] == (48, 64) and attrs["seed"] == 5 and attrs["split"] == "val"
    assert attrs["upscale"] == 4 and attrs["params"] == {"blur": [0.5, 1.0]}


def test_failed_write_leaves_old_file_and_no_temp(tmp_path: Path):
    images, kps, labels = generate_split(1, (32, 32), seed=0, split="train")
    path = tmp_path / "train.h5"
    write_shapes_h5(path, images, kps, labels, {"seed": 0, "split": "train"})
    before = path.read_bytes()
    with pytest.raises(TypeError):
        write_shapes_h5(path, images[::-1].copy(), kps, labels, {"seed": 0, "split": "train", "bad": object()})
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["train.h5"]
    with pytest.raises(ValueError, match="seed"):
        write_shapes_h5(path, images, kps, labels, {"split": "train"})


def test_missing_or_corrupt_file_raises_clear_error(tmp_path: Path):
    missing = tmp_path / "nope.h5"
    with pytest.raises(ShapesFileError, match="regenerate") as exc:
        read_shapes_h5(missing)
    assert str(missing) in str(exc.value) and isinstance(exc.value, OSError)

    images, kps, labels = generate_split(3, (48, 64), seed=1, split="train")
    path = tmp_path / "train.h5"
    write_shapes_h5(path, images, kps, labels, {"seed": 1, "split": "train"})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ShapesFileError, match="regenerate") as exc:
        read_shapes_h5(path)
    assert str(path) in str(exc.value)

    write_shapes_h5(path, images, kps, labels, {"seed": 1, "split": "train"})
    with h5py.File(path, "r+") as f:
        f.attrs["format_version"] = 2
    with pytest.raises(ShapesFileError, match="format version 2"):
        read_shapes_h5(path)

    write_shapes_h5(path, images, kps, labels, {"seed": 1, "split": "train"})
    with h5py.File(path, "r+") as f:
        f["offsets"][-1] = f["offsets"][-1] + 5
    with pytest.raises(ShapesFileError, match="inconsistent"):
        read_shapes_h5(path)
