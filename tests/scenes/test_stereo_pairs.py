"""Stereo pairs (``domains.<d>.stereo``): the rendered right camera, its calibration, the cache's
stereo pairs and which DeepF phases train on them.

The right view is checked against independent references: a photometric warp of the left view
through the rendered depth and the pose the files give (a wrong sign fails it), and OpenCV's
five-point ``recoverPose`` on the cached matches.
"""
from __future__ import annotations

import hashlib
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfepe.config import validate
from deepfepe.errors import KittiLayoutError
from deepfepe.features.cache import CorrespondenceCache
from deepfepe.features.correspondences import build_cache
from deepfepe.geometry import symmetric_epipolar_distance
from deepfepe.geometry.epipolar import fundamental_from_pose
from deepfepe.scenes.synth import make_renderer, render_sequence
from deepfepe.sequences.kitti import calib_lines, load_sequence, read_calib, stereo_frames
from deepfepe.train.deepf import read_pairs, uses_stereo_pairs

N_FRAMES = 9
STEP = 4  # stereo frames 0, 4, 8


def _params(ci_params: dict, stereo_splits: list[str], cache_step: int = STEP) -> dict:
    p = ci_params
    p["profile"] = "t"
    d = p["domains"]["synth-kitti"]
    d["splits"]["train"] = ["00"]
    d["stereo"] = {"splits": stereo_splits, "frame_step": STEP, "cache_frame_step": {"sift": cache_step, "superpoint": cache_step}}
    r = d["render"]
    r["frames"]["train"] = N_FRAMES
    r["supersample"] = 1
    r["appearance"]["noise_std"] = 0.0
    return validate(p)


def _render(p: dict, where: Path, monkeypatch) -> Path:
    where.mkdir(parents=True, exist_ok=True)
    monkeypatch.chdir(where)
    render_sequence(p, "synth-kitti", "00", progress=False)
    return where / "data/t/scenes/synth-kitti"


@pytest.fixture
def stereo_root(ci_params, tmp_path, monkeypatch):
    p = _params(ci_params, ["train"])
    return p, _render(p, tmp_path / "stereo", monkeypatch)


def test_stereo_frames_follow_the_settings():
    assert stereo_frames({"splits": ["train"], "frame_step": 4}, "train", 9) == [0, 4, 8]
    assert stereo_frames({"splits": ["train"], "frame_step": 4}, "val", 9) == []
    assert stereo_frames(None, "train", 9) == []
    assert stereo_frames({"splits": ["train"], "frame_step": 1}, "train", 3) == [0, 1, 2]
    assert stereo_frames({"splits": ["train"], "frame_step": 4}, "train", 17, 8) == [0, 8, 16]
    assert stereo_frames({"splits": ["train"], "frame_step": 4}, "train", 17, 0) == []
    assert stereo_frames({"splits": [], "frame_step": 4}, "train", 17, 8) == []


def test_calibration_puts_the_right_camera_to_the_right(tmp_path):
    K = np.array([[241.0, 0, 207.5], [0, 241.0, 63.5], [0, 0, 1]])
    f = tmp_path / "calib.txt"
    f.write_text(calib_lines(K, 0.54))
    K3, t3 = read_calib(f, camera=3)
    np.testing.assert_allclose(K3, K)
    np.testing.assert_allclose(t3, [-0.54, 0.0, 0.0], atol=1e-12)
    # KITTI's convention: the 4th column of P3 is K t3 (fx * -b in x), not t3 itself.
    row = [float(v) for v in f.read_text().splitlines()[3].split(":")[1].split()]
    assert row[3] == pytest.approx(-241.0 * 0.54)
    _, t2 = read_calib(f, camera=2)
    np.testing.assert_array_equal(t2, np.zeros(3))


def test_right_views_are_written_for_the_stereo_frames(stereo_root):
    _, root = stereo_root
    s = load_sequence(root, "00")
    assert sorted(p.name for p in (root / "sequences/00/image_3").iterdir()) == ["000000.png", "000004.png", "000008.png"]
    np.testing.assert_allclose(s.stereo_t, [-0.54, 0.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(s.K_right, s.K)
    assert s.right_image(4).shape == (*s.image_size, 3)
    with pytest.raises(KittiLayoutError, match="image_3/000001.png"):
        s.right_image(1)


def _warp_error(left: np.ndarray, right: np.ndarray, depth_right: np.ndarray, K: np.ndarray, t_rl: np.ndarray) -> float:
    """Median |I_right - warp(I_left)| over the right view's pixels, for a right-to-left camera
    offset ``t_rl`` (a point X in the right camera is at X + t_rl in the left one)."""
    H, W = depth_right.shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    ok = np.isfinite(depth_right)
    X = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1) * np.where(ok, depth_right, 0)[..., None]
    X = X + t_rl
    z = np.where(ok, X[..., 2], 1.0)
    ul, vl = K[0, 0] * X[..., 0] / z + K[0, 2], K[1, 1] * X[..., 1] / z + K[1, 2]
    ok &= (ul > 1) & (ul < W - 2) & (vl > 1) & (vl < H - 2)
    warped = cv2.remap(left.astype(np.float32), ul.astype(np.float32), vl.astype(np.float32), cv2.INTER_LINEAR)
    assert ok.mean() > 0.3
    return float(np.median(np.abs(warped - right.astype(np.float32)).mean(-1)[ok]))


def test_right_view_warps_onto_the_left_under_the_file_pose(stereo_root):
    p, root = stereo_root
    s = load_sequence(root, "00")
    renderer, poses, _ = make_renderer(p["domains"]["synth-kitti"], "00")
    right_of = np.eye(4)
    right_of[0, 3] = 0.54
    _, depth_right = renderer.render(poses[4] @ right_of)
    # Camera 3 coordinates X3 = X2 + stereo_t, so a right-camera point is at X3 - stereo_t on the left.
    good = _warp_error(s.image(4), s.right_image(4), depth_right, s.K, -s.stereo_t)
    flipped = _warp_error(s.image(4), s.right_image(4), depth_right, s.K, s.stereo_t)
    none = _warp_error(s.image(4), s.right_image(4), depth_right, s.K, np.zeros(3))
    assert good < 3.0, good
    assert flipped > 3 * good and none > 3 * good, (good, flipped, none)


def test_left_frames_do_not_depend_on_the_stereo_setting(ci_params, stereo_root, tmp_path, monkeypatch):
    _, root = stereo_root
    plain = _render(_params(ci_params, []), tmp_path / "plain", monkeypatch)
    digest = lambda d: {q.name: hashlib.sha256(q.read_bytes()).hexdigest() for q in sorted(d.iterdir())}
    assert digest(root / "sequences/00/image_2") == digest(plain / "sequences/00/image_2")
    assert not (plain / "sequences/00/image_3").exists()
    np.testing.assert_array_equal(load_sequence(plain, "00").stereo_t, np.zeros(3))


def test_cache_appends_the_stereo_pairs_with_their_true_pose(stereo_root, tmp_path):
    p, root = stereo_root
    out = build_cache(p, "sift", "synth-kitti", "train", tmp_path / "train.h5", progress=False)
    with CorrespondenceCache(out) as c:
        d = c.read()
    np.testing.assert_array_equal(d["frame1"], [*range(N_FRAMES - 1), 0, 4, 8])
    np.testing.assert_array_equal(d["frame2"], [*range(1, N_FRAMES), 0, 4, 8])
    st = d["frame1"] == d["frame2"]
    np.testing.assert_allclose(d["R"][st], np.broadcast_to(np.eye(3), (3, 3, 3)))
    np.testing.assert_allclose(d["t"][st], np.broadcast_to([-0.54, 0.0, 0.0], (3, 3)), atol=1e-9)
    # OpenCV's five-point pose of the cached stereo matches points the translation to -x.
    for j in np.flatnonzero(st):
        v = d["valid"][j]
        p1, p2 = d["pts1"][j][v].astype(np.float64), d["pts2"][j][v].astype(np.float64)
        assert len(p1) > 100
        E, mask = cv2.findEssentialMat(p1, p2, d["K1"][j], cv2.RANSAC, 0.999, 0.5)
        _, R, t, _ = cv2.recoverPose(E, p1, p2, d["K1"][j], mask=mask)
        assert float(t.ravel() @ [-1.0, 0.0, 0.0]) > 0.95, t.ravel()
        assert np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1, 1))) < 0.5
    # And most matches lie on the true epipolar lines.
    import torch

    T = lambda a: torch.as_tensor(np.asarray(a, np.float64))
    F = fundamental_from_pose(T(d["R"][st]), T(d["t"][st]), T(d["K1"][st]), T(d["K2"][st]))
    dist = symmetric_epipolar_distance(F, T(d["pts1"][st]), T(d["pts2"][st])).numpy()
    assert np.mean(dist[d["valid"][st]] < 1.0) > 0.7


def test_training_reads_the_stereo_pairs_only_where_asked(stereo_root, tmp_path):
    p, _ = stereo_root
    out = build_cache(p, "sift", "synth-kitti", "train", tmp_path / "train.h5", progress=False)
    every, forward = read_pairs(out), read_pairs(out, stereo=False)
    assert len(every) == N_FRAMES - 1 + 3 and len(forward) == N_FRAMES - 1
    np.testing.assert_array_equal(forward.t.numpy(), every.t.numpy()[: N_FRAMES - 1])
    assert uses_stereo_pairs({"stereo_pairs": "pose_loss", "loss": "pose"})
    assert not uses_stereo_pairs({"stereo_pairs": "pose_loss", "loss": "f"})
    assert uses_stereo_pairs({"stereo_pairs": "all", "loss": "f"})
    assert not uses_stereo_pairs({"stereo_pairs": "none", "loss": "pose"})
    with pytest.raises(ValueError, match="stereo_pairs"):
        uses_stereo_pairs({"stereo_pairs": "some", "loss": "pose"})
    # `adaptation`: only the end-to-end adaptations with the pose-loss draw them.
    assert not uses_stereo_pairs({"stereo_pairs": "adaptation", "loss": "pose"})
    assert uses_stereo_pairs({"stereo_pairs": "adaptation", "loss": "pose"}, adaptation=True)
    assert not uses_stereo_pairs({"stereo_pairs": "adaptation", "loss": "f"}, adaptation=True)
    assert uses_stereo_pairs({"stereo_pairs": "pose_loss", "loss": "pose"}, adaptation=True)


@pytest.mark.parametrize("choice, variant, adaptation, draws", [
    ("adaptation", "Sp-Df-fp", False, False), ("adaptation", "Sp-Df-fp-end", True, True),
    ("adaptation", "Sp-Df-f-end", True, False), ("pose_loss", "Sp-Df-fp", False, True),
    ("pose_loss", "Sp-Df-f", False, False), ("all", "Sp-Df-f", False, True), ("none", "Sp-Df-fp-end", True, False)])
def test_a_phase_without_stereo_pairs_hashes_as_without_them(ci_params, choice, variant, adaptation, draws):
    """trainer_config keeps stereo_pairs (and so the checkpoint hash changes) only for a phase that draws them."""
    from deepfepe.train.deepf import trainer_config

    p = _params(ci_params, ["train"])
    p["pe"]["train"]["stereo_pairs"] = choice
    cfg = trainer_config(p, variant, 0, adaptation=adaptation)
    assert ("stereo_pairs" in cfg) == draws
    assert uses_stereo_pairs(cfg, adaptation=adaptation) == draws
    off = _params(ci_params, [])
    off["pe"]["train"]["stereo_pairs"] = choice
    assert (cfg == trainer_config(off, variant, 0, adaptation=adaptation)) == (not draws)


def test_the_cache_stage_leaves_out_train_stereo_pairs_no_phase_draws(stereo_root, tmp_path):
    """With stereo_pairs none or adaptation no pe_train phase draws the train cache's stereo pairs:
    the cache stage leaves them out (the same file as a domain without them) but keeps a val
    split's; with pose_loss it writes them."""
    from deepfepe.paths import cache_stage_stereo

    p, _ = stereo_root
    for choice, want in (("adaptation", False), ("none", False), ("pose_loss", True), ("all", True)):
        p["pe"]["train"]["stereo_pairs"] = choice
        assert cache_stage_stereo(p, "train") == want
        assert cache_stage_stereo(p, "val")
    p["pe"]["train"]["stereo_pairs"] = "adaptation"
    out = build_cache(p, "sift", "synth-kitti", "train", tmp_path / "a.h5", progress=False,
                      with_stereo=cache_stage_stereo(p, "train"))
    plain = build_cache(p, "sift", "synth-kitti", "train", tmp_path / "b.h5", progress=False, with_stereo=False)
    with CorrespondenceCache(out) as a, CorrespondenceCache(plain) as b:
        da, db = a.read(), b.read()
    assert len(da["frame1"]) == N_FRAMES - 1
    for k in da:
        np.testing.assert_array_equal(da[k], db[k])


def test_the_cache_stage_keeps_every_cache_frame_step_th_stereo_pair(ci_params, stereo_root, tmp_path):
    """cache_frame_step 8 over right views rendered every 4th frame: the cache stage's cache holds
    frames 0 and 8's stereo pairs, an adaptation's (all_stereo) all three, and the pairs they share
    are the same matches; cache_frame_step 0 for the cache's features keeps none."""
    _, root = stereo_root
    p = _params(ci_params, ["train"], cache_step=8)
    sparse = build_cache(p, "sift", "synth-kitti", "train", tmp_path / "sparse.h5", progress=False)
    every = build_cache(p, "sift", "synth-kitti", "train", tmp_path / "every.h5", progress=False, all_stereo=True)
    p["domains"]["synth-kitti"]["stereo"]["cache_frame_step"]["sift"] = 0
    none = build_cache(p, "sift", "synth-kitti", "train", tmp_path / "none.h5", progress=False)
    with CorrespondenceCache(sparse) as a, CorrespondenceCache(every) as b, CorrespondenceCache(none) as c:
        da, db, dc = a.read(), b.read(), c.read()
    np.testing.assert_array_equal(da["frame1"], [*range(N_FRAMES - 1), 0, 8])
    np.testing.assert_array_equal(db["frame1"], [*range(N_FRAMES - 1), 0, 4, 8])
    np.testing.assert_array_equal(dc["frame1"], list(range(N_FRAMES - 1)))
    keep = np.r_[np.arange(N_FRAMES - 1), N_FRAMES - 1, N_FRAMES + 1]  # every's rows of frames 0 and 8
    for k in ("pts1", "pts2", "valid", "R", "t", "frame2"):
        np.testing.assert_array_equal(da[k], db[k][keep])
        np.testing.assert_array_equal(dc[k], db[k][: N_FRAMES - 1])


def test_a_phase_on_a_cache_without_its_features_stereo_pairs_hashes_as_without_them(ci_params):
    """pose_loss with cache_frame_step 0 for SIFT: Si-Df-fp's train cache keeps no stereo pairs, so
    its configuration hashes as without them; Sp-Df-fp's (16) and an adaptation's keep stereo_pairs."""
    from deepfepe.train.deepf import trainer_config

    p = _params(ci_params, ["train"])
    p["pe"]["train"]["stereo_pairs"] = "pose_loss"
    p["domains"]["synth-kitti"]["stereo"]["cache_frame_step"] = {"sift": 0, "superpoint": 16}
    assert "stereo_pairs" not in trainer_config(p, "Si-Df-fp", 0)
    assert "stereo_pairs" in trainer_config(p, "Sp-Df-fp", 0)
    assert "stereo_pairs" in trainer_config(p, "Sp-Df-fp-end", 0, adaptation=True)
    p["domains"]["synth-kitti"]["stereo"]["cache_frame_step"]["superpoint"] = 0
    assert "stereo_pairs" not in trainer_config(p, "Sp-Df-fp", 0)
    assert "stereo_pairs" in trainer_config(p, "Sp-Df-fp-end", 0, adaptation=True)


def test_cache_frame_step_must_be_a_multiple_of_frame_step(ci_params):
    from deepfepe.config import ConfigError

    with pytest.raises(ConfigError, match=r"domains.synth-kitti.stereo.cache_frame_step.sift: 6 must be 0 or a multiple of frame_step 4"):
        _params(ci_params, ["train"], cache_step=6)
    p = _params(ci_params, ["train"])
    del p["domains"]["synth-kitti"]["stereo"]["cache_frame_step"]
    with pytest.raises(ConfigError, match="cache_frame_step"):
        validate(p)


def test_missing_right_image_is_named(stereo_root, tmp_path):
    p, root = stereo_root
    (root / "sequences/00/image_3/000004.png").unlink()
    with pytest.raises(KittiLayoutError, match=r"domains.synth-kitti.stereo.*image_3/000004.png"):
        build_cache(p, "sift", "synth-kitti", "train", tmp_path / "train.h5", progress=False)
    assert not (tmp_path / "train.h5").exists()


def test_a_rendered_stereo_domain_needs_its_baseline(ci_params):
    from deepfepe.config import ConfigError

    p = _params(ci_params, ["train"])
    del p["domains"]["synth-kitti"]["render"]["stereo_baseline_m"]
    with pytest.raises(ConfigError, match="stereo_baseline_m"):
        validate(p)
