"""Tests for deepfepe.features.correspondences: the `cache` stage on a tiny KITTI-layout sequence."""
from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
import skimage.data

from deepfepe.config import load_params, validate
from deepfepe.features.cache import CorrespondenceCache
from deepfepe.sequences.kitti import write_sequence
from deepfepe.features.correspondences import build_cache, make_extractor
from deepfepe.features.sift import Sift

PARAMS_FILE = Path(__file__).resolve().parents[2] / "params.yaml"

SHIFT = 5  # pixels the scene moves left per frame
N_FRAMES = 4
N_MAX = 300
K = np.array([[241.0, 0.0, 207.5], [0.0, 241.0, 63.5], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def make_params(root) -> dict:
    p = copy.deepcopy(load_params([PARAMS_FILE]))
    p["domains"]["tiny"] = {"source": "disk", "root": str(root), "splits": {"train": [], "val": [], "test": ["07", "03"]}}
    p["features"]["sift"]["max_matches"] = N_MAX
    return validate(p)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    big = skimage.data.astronaut()
    # Frame i is a 128 x 416 window moved SHIFT px right per frame: a point at x in frame i is at
    # x - SHIFT in frame i + 1.
    frames = [np.ascontiguousarray(big[150:278, 20 + SHIFT * i: 436 + SHIFT * i]) for i in range(N_FRAMES)]
    poses = np.tile(np.eye(4), (N_FRAMES, 1, 1))
    for i in range(N_FRAMES):
        poses[i, :3, :3] = rot_y(0.01 * i * i)
        poses[i, :3, 3] = [0.1 * i, 0.0, 0.9 * i]
    write_sequence(root, "07", frames, K, poses)
    write_sequence(root, "03", frames[:2], K, poses[:2])  # a one-pair sequence
    params = make_params(root)
    out = root / "cache" / "sift-test.h5"
    path = build_cache(params, "sift", "tiny", "test", out, progress=False)
    return params, poses, frames, path


def test_build_cache_metadata(tiny):
    params, _, _, path = tiny
    with CorrespondenceCache(path) as c:
        assert len(c) == (N_FRAMES - 1) + 1
        d = c.read()
        assert c.attrs["features"] == "sift" and c.attrs["domain"] == "tiny" and c.attrs["split"] == "test"
        assert json.loads(c.attrs["feature_params"]) == params["features"]["sift"]
        assert c.attrs["n_max"] == N_MAX
    # Sequences in split order, consecutive frames.
    assert list(d["seq"]) == ["07", "07", "07", "03"]
    np.testing.assert_array_equal(d["frame1"], [0, 1, 2, 0])
    np.testing.assert_array_equal(d["frame2"], [1, 2, 3, 1])
    np.testing.assert_array_equal(d["image_size"], [[128, 416]] * 4)
    np.testing.assert_allclose(d["K1"], np.broadcast_to(K, (4, 3, 3)), atol=1e-9)
    np.testing.assert_allclose(d["K2"], np.broadcast_to(K, (4, 3, 3)), atol=1e-9)


def test_build_cache_ground_truth_relative_poses(tiny):
    _, poses, _, path = tiny
    with CorrespondenceCache(path) as c:
        d = c.read()
    for k, (i, j) in enumerate([(0, 1), (1, 2), (2, 3), (0, 1)]):
        rel = np.linalg.inv(poses[j]) @ poses[i]  # maps camera-i to camera-j coordinates
        np.testing.assert_allclose(d["R"][k], rel[:3, :3], atol=1e-9)
        np.testing.assert_allclose(d["t"][k], rel[:3, 3], atol=1e-9)
    # A point fixed in the world: X_j = R X_i + t.
    Xw = np.array([1.0, -0.5, 12.0, 1.0])
    Xi, Xj = np.linalg.inv(poses[1]) @ Xw, np.linalg.inv(poses[2]) @ Xw
    np.testing.assert_allclose(d["R"][1] @ Xi[:3] + d["t"][1], Xj[:3], atol=1e-9)


def test_build_cache_matches(tiny):
    params, _, frames, path = tiny
    with CorrespondenceCache(path) as c:
        d = c.read()
    sift = Sift(params["features"]["sift"])
    for k, (i, j) in enumerate([(0, 1), (1, 2), (2, 3), (0, 1)]):
        valid = d["valid"][k]
        n_valid = int(valid.sum())
        # Same putative matches as running the matcher on the two frames directly.
        m = sift.match(sift.detect(frames[i]), sift.detect(frames[j]))
        assert d["n_matches"][k] == len(m.ratio)
        assert n_valid == min(len(m.ratio), N_MAX)
        assert n_valid == N_MAX  # this texture gives more than N_MAX matches: cropped
        assert valid[:n_valid].all()
        np.testing.assert_allclose(d["score"][k][:n_valid], np.sort(1.0 - m.ratio)[::-1][:n_valid], atol=1e-6)
        assert (np.diff(d["score"][k][:n_valid]) <= 1e-7).all()
        # Matches obey the known image motion.
        disp = d["pts2"][k][valid] - d["pts1"][k][valid]
        ok = np.linalg.norm(disp - [-SHIFT, 0.0], axis=1) < 1.0
        assert ok.mean() > 0.95


def test_make_extractor():
    p = load_params([PARAMS_FILE])
    assert isinstance(make_extractor(p, "sift"), Sift)
    with pytest.raises(ValueError, match="unknown features"):
        make_extractor(p, "orb")


def test_reuse_cache_copies_only_for_identical_weights(tiny, tmp_path):
    """An end-to-end SuperPoint with the stage's exact weights gets a copy of the base cache (the
    file a fresh extraction writes, byte for byte in its datasets); one changed weight, or a base
    cache of another split or other extraction settings, is not reused and ``out`` is not touched."""
    import torch

    from deepfepe.features.correspondences import reuse_cache
    from deepfepe.features.superpoint import SuperPoint
    from deepfepe.checkpoint_files import TrainState, save_checkpoint

    params = copy.deepcopy(tiny[0])
    params["fe"]["extract"].update(scale=1.0, top_k=200)  # a random network: keep the extraction small
    torch.manual_seed(0)
    sp = SuperPoint(width=params["fe"]["width"])
    save_checkpoint(tmp_path / "base.pt", sp, None, TrainState(), "x")
    save_checkpoint(tmp_path / "same.pt", sp, None, TrainState(step=5), "y")
    with torch.no_grad():
        sp.detector[1].bias[3] += 1e-6
    save_checkpoint(tmp_path / "moved.pt", sp, None, TrainState(), "x")
    base = build_cache(params, "superpoint", "tiny", "test", tmp_path / "base.h5", progress=False, model=tmp_path / "base.pt")

    out = tmp_path / "e2e.h5"
    assert reuse_cache(params, "tiny", "test", tmp_path / "same.pt", base, tmp_path / "base.pt", out)
    fresh = build_cache(params, "superpoint", "tiny", "test", tmp_path / "fresh.h5", progress=False, model=tmp_path / "same.pt")
    with CorrespondenceCache(out) as a, CorrespondenceCache(fresh) as b:
        ra, rb = a.read(), b.read()
        assert ra.keys() == rb.keys() and all(np.array_equal(ra[k], rb[k]) for k in ra)
        assert a.attrs == b.attrs

    assert not reuse_cache(params, "tiny", "test", tmp_path / "moved.pt", base, tmp_path / "base.pt", tmp_path / "no1.h5")
    assert not reuse_cache(params, "tiny", "val", tmp_path / "same.pt", base, tmp_path / "base.pt", tmp_path / "no2.h5")
    other = copy.deepcopy(params)
    other["fe"]["extract"]["threshold"] = 0.01
    assert not reuse_cache(other, "tiny", "test", tmp_path / "same.pt", base, tmp_path / "base.pt", tmp_path / "no3.h5")
    assert not any((tmp_path / f"no{i}.h5").exists() for i in (1, 2, 3))
