"""benchmarks/bench_real_pair.py: its ground truth for scikit-image's stereo_motorcycle pair (pose and
intrinsics) is what a classical estimator finds on the real images."""
from __future__ import annotations

import numpy as np
import skimage.data

from deepfepe.estimate import estimate_pair
from deepfepe.geometry import pose_errors
from tests.conftest import load_benchmark


def test_sift_magsac_recovers_the_documented_sideways_pose(default_params):
    """SIFT + MAGSAC (OpenCV, no learned part) on the real pair lands within 0.5 deg / 2 deg of the
    benchmark's R = I, t = (-1, 0, 0); with the sign of t flipped it would be ~180 deg off, and
    without the right view's principal-point shift the rotation would absorb it."""
    b = load_benchmark("bench_real_pair")
    left, right, _ = skimage.data.stereo_motorcycle()
    r = estimate_pair(default_params, "Si-MAGSAC", left, right, b.intrinsics(), K2=b.intrinsics(b.RIGHT_DX_PX))
    assert r["ok"] and r["resolution"]["used"] == [500, 741]
    rot, tr = pose_errors(np.array(r["R"])[None], np.array(r["t"])[None], b.R_TRUE[None], b.T_TRUE[None])
    assert rot[0] < 0.5 and tr[0] < 2.0, (rot, tr)
    _, flipped = pose_errors(np.array(r["R"])[None], -np.array(r["t"])[None], b.R_TRUE[None], b.T_TRUE[None])
    assert flipped[0] > 170.0


def test_the_crops_keep_the_pose_with_their_moved_principal_points(default_params):
    """Each crop of --crops is the same sideways pose: SIFT + MAGSAC finds it on every crop (within
    1 deg / 10 deg), and a crop's intrinsics project a point where the full image's do, less the
    crop's offset. (A wrong principal point would not show in the pose: on a pure sideways motion
    the epipolar lines stay the image rows whatever the shift.)"""
    b = load_benchmark("bench_real_pair")
    left, right, _ = skimage.data.stereo_motorcycle()
    wins = b.crop_windows(*left.shape[:2])
    assert len(wins) == 10 and wins[0] == (0, 0, 741, 500) and wins[-1] == (741 - 555, 500 - 375, 555, 375)
    e = b.crop_errors(default_params, "Si-MAGSAC", left, right)
    assert e.shape == (10, 2) and (e[:, 0] < 1.0).all() and (e[:, 1] < 10.0).all(), e
    X = np.array([0.7, -0.3, 4.0])
    for dx in (0.0, b.RIGHT_DX_PX):
        full = b.intrinsics(dx) @ X
        for x0, y0, _, _ in wins:
            crop = b.intrinsics(dx, x0, y0) @ X
            np.testing.assert_allclose(crop[:2] / crop[2], full[:2] / full[2] - [x0, y0], atol=1e-9)
