"""End-to-end training: the gradient reaches SuperPoint only through Softargmax, resume equals an
uninterrupted run, NaN batches are skipped, and the exported networks extract what training saw."""
from __future__ import annotations

import copy

import cv2
import numpy as np
import pytest
import torch

from deepfepe.features.matching import SuperPointExtractor
from deepfepe.features.superpoint import SuperPoint
from deepfepe.checkpoint_files import TrainState, load_checkpoint, save_checkpoint
from deepfepe.pose.deepf import make_model
from deepfepe.train.end_to_end import (EndToEnd, ImagePairs, build_model, check_gradient_path, e2e_loss,
                                       train_end_to_end, trainer_config)

H, W = 64, 96
K = np.array([[80.0, 0, 47.5], [0, 80.0, 31.5], [0, 0, 1]])


pytestmark = pytest.mark.usefixtures("one_thread")


def _texture(rng: np.random.Generator) -> np.ndarray:
    """A blob texture with corners and edges (H + 32, W + 32) uint8."""
    img = np.zeros((H + 32, W + 32), np.uint8)
    for _ in range(40):
        x, y = rng.integers(0, W + 32), rng.integers(0, H + 32)
        if rng.random() < 0.5:
            cv2.rectangle(img, (int(x), int(y)), (int(x + rng.integers(4, 16)), int(y + rng.integers(4, 16))), int(rng.integers(60, 255)), -1)
        else:
            cv2.circle(img, (int(x), int(y)), int(rng.integers(3, 9)), int(rng.integers(60, 255)), -1)
    return img


def _rot(axis: int, deg: float) -> np.ndarray:
    return cv2.Rodrigues(np.eye(3)[axis] * np.radians(deg))[0]


def image_pairs(n: int, seed: int) -> ImagePairs:
    """n pairs of a textured plane at depth 5 seen before and after a known motion (plane homography)."""
    rng = np.random.default_rng(seed)
    frames, R, t = [], [], []
    nrm, d = np.array([0.0, 0, 1]), 5.0
    for _ in range(n):
        tex = _texture(rng)[16:16 + H, 16:16 + W]
        Ri = _rot(1, rng.uniform(-2, 2)) @ _rot(0, rng.uniform(-1, 1))
        ti = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.1, 0.1), rng.uniform(0.2, 0.6)])
        Hm = K @ (Ri + np.outer(ti, nrm) / d) @ np.linalg.inv(K)  # x2 ~ Hm x1 for points on the plane
        frames += [tex, cv2.warpPerspective(tex, Hm, (W, H), flags=cv2.INTER_LINEAR)]
        R.append(Ri)
        t.append(ti / np.linalg.norm(ti))
    first = torch.arange(0, 2 * n, 2)
    f64 = lambda a: torch.from_numpy(np.stack(a).astype(np.float64))
    return ImagePairs(torch.from_numpy(np.stack(frames)), first, first + 1, f64([K] * n), f64(R), f64(t),
                      torch.tensor([[H, W]], dtype=torch.float32).expand(n, 2).contiguous(), ["00"] * n, list(range(n)))


@pytest.fixture(scope="module")
def pairs():
    return image_pairs(6, 0), image_pairs(3, 1)


@pytest.fixture
def inits(tmp_path, ci_params):
    """Random SuperPoint and DeepF checkpoints (width 0.25; DeepF with the profile's input options),
    as the superpoint / pe_train stages write them."""
    torch.manual_seed(0)
    sp, df = SuperPoint(width=0.25), make_model({"model": {**ci_params["pe"]["model"], "width": 0.25, "passes": 2}})
    save_checkpoint(tmp_path / "sp.pt", sp, None, TrainState(), "x")
    save_checkpoint(tmp_path / "df.pt", df, None, TrainState(), "x")
    return tmp_path / "sp.pt", tmp_path / "df.pt"


def _cfg(ci_params: dict, variant: str = "Sp-Df-fp-end", **over) -> dict:
    p = copy.deepcopy(ci_params)
    p["variants"].update({
        "Sp-Df-f": {"features": "superpoint", "pose": "deepf", "loss": "f", "init": "none", "end_to_end": False},
        "Sp-Df-f-end": {"features": "superpoint", "pose": "deepf", "loss": "f", "init": "Sp-Df-f", "end_to_end": True},
        "Sp-Df-fp-end": {"features": "superpoint", "pose": "deepf", "loss": "pose", "init": "Sp-Df-f", "end_to_end": True},
    })
    p["fe"]["width"] = 0.25
    p["pe"]["model"].update(width=0.25, passes=2)
    p["fe"]["extract"].update(top_k=150, max_matches=100, threshold=0.0)
    cfg = trainer_config(p, variant)
    cfg.update(iterations=6, batch_size=2, lr=1.0e-3, val_every=3, checkpoint_every=2, seed=0)
    cfg.update(over)
    return cfg


def _one_step(model: EndToEnd, pairs: ImagePairs, cfg: dict) -> None:
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-2)
    loss, parts = e2e_loss(model, pairs.take(torch.arange(2), torch.device("cpu")), cfg, 0)
    assert torch.isfinite(loss) and parts["pairs_used"] == 2
    opt.zero_grad()
    loss.backward()
    opt.step()


def _detector(model: EndToEnd) -> list[torch.Tensor]:
    return [p.detach().clone() for p in model.superpoint.detector.parameters()]


def test_step_with_only_superpoint_trainable_changes_the_detector_and_moves_keypoints(pairs, inits, ci_params):
    cfg = _cfg(ci_params, train_fe=True, train_pe=False, softargmax=True)
    model = build_model(cfg, *inits).train()
    df_before = [p.detach().clone() for p in model.deepf.parameters()]
    det_before = _detector(model)
    img = pairs[0].take(torch.arange(1), torch.device("cpu"))["img1"]
    with torch.no_grad():
        kp_before = model.keypoints(img)[0][0]
    _one_step(model, pairs[0], cfg)
    changed = [not torch.equal(a, b) for a, b in zip(det_before, _detector(model))]
    assert all(changed), "every detector tensor gets a gradient through the Softargmax offsets"
    assert all(torch.equal(a, b) for a, b in zip(df_before, model.deepf.parameters())), "DeepF is frozen"
    with torch.no_grad():
        kp_after = model.keypoints(img)[0][0]
    n = min(len(kp_before), len(kp_after))
    assert n > 50
    moved = (kp_after[:n] - kp_before[:n]).abs().max()
    assert moved > 1e-4, "the sub-pixel keypoints follow the changed heatmap"


def test_without_softargmax_the_same_step_leaves_superpoint_unchanged(pairs, inits, ci_params):
    cfg = _cfg(ci_params, train_fe=True, train_pe=True, softargmax=False)
    model = build_model(cfg, *inits).train()
    sp_before = [t.detach().clone() for t in model.superpoint.state_dict().values()]  # BatchNorm statistics included
    df_before = [p.detach().clone() for p in model.deepf.parameters()]
    _one_step(model, pairs[0], cfg)
    assert all(torch.equal(a, b) for a, b in zip(sp_before, model.superpoint.state_dict().values()))
    assert any(not torch.equal(a, b) for a, b in zip(df_before, model.deepf.parameters())), "DeepF still learns"


def test_keypoint_gradient_matches_finite_differences(pairs, inits, ci_params):
    """d(Softargmax keypoints)/d(detector bias), autograd against central differences (float64),
    with the NMS keypoints held fixed (they are piecewise constant)."""
    from deepfepe.features.keypoints import extract_keypoints, softargmax_refine
    from deepfepe.features.superpoint import heatmap_from_logits

    cfg = _cfg(ci_params)
    sp = build_model(cfg, *inits).superpoint.double().eval()
    img = pairs[0].take(torch.arange(1), torch.device("cpu"))["img1"].double()
    heat = lambda: heatmap_from_logits(sp(img)["logits"])
    with torch.no_grad():
        kps, _ = extract_keypoints(heat(), 4, 0.0, 4, 100)
    refined = lambda: softargmax_refine(heat(), kps, patch=5)[0]
    probe = torch.linspace(-1, 1, 2 * len(kps[0]), dtype=torch.float64).reshape(-1, 2)
    bias = sp.detector[-1].bias
    (g,) = torch.autograd.grad((refined() * probe).sum(), bias)
    eps, idx = 1e-4, list(range(0, 65, 4))
    fd = []
    with torch.no_grad():
        for c in idx:
            bias[c] += eps
            up = (refined() * probe).sum()
            bias[c] -= 2 * eps
            down = (refined() * probe).sum()
            bias[c] += eps
            fd.append((up - down) / (2 * eps))
    fd = torch.stack(fd)
    assert g[idx].abs().max() > 1e-3
    torch.testing.assert_close(g[idx], fd, rtol=1e-4, atol=1e-5 * float(g.abs().max()))


def test_resume_equals_uninterrupted(pairs, inits, ci_params, tmp_path):
    cfg = _cfg(ci_params)
    train, val = pairs
    ev = ci_params["evaluation"]
    full = train_end_to_end(cfg, train, val, ev, *inits, tmp_path / "full", progress=False)

    class Interrupted(Exception):
        pass

    def kill_at_5(metrics, step):
        if step == 5:  # last.pt holds step 4
            raise Interrupted

    with pytest.raises(Interrupted):
        train_end_to_end(cfg, train, val, ev, *inits, tmp_path / "resumed", kill_at_5, progress=False)
    assert torch.load(tmp_path / "resumed" / "last.pt", weights_only=True)["state"]["step"] == 4
    resumed = train_end_to_end(cfg, train, val, ev, *inits, tmp_path / "resumed", progress=False)
    assert resumed["steps"] == full["steps"] == 6 and full["skipped_steps"] == 0
    assert resumed["best"] == full["best"]
    for name in ("superpoint.pt", "deepf.pt"):
        a = torch.load(tmp_path / "full" / name, weights_only=True)["model"]
        b = torch.load(tmp_path / "resumed" / name, weights_only=True)["model"]
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.mark.parametrize("scale,shifts", [(1.0, []), (2.0, []), (2.0, [[4, 4], [0, 3]])])
def test_exported_networks_extract_what_training_saw(pairs, inits, ci_params, tmp_path, scale, shifts):
    """superpoint.pt in the cache stage's extractor gives the keypoints the end-to-end model used
    (at the extraction scale and with the shifted copies, in frame pixels), and deepf.pt loads as a
    pe_train checkpoint with the trained weights."""
    cfg = _cfg(ci_params, iterations=3)
    cfg["extract"] = {**cfg["extract"], "scale": scale, "shifts": shifts}
    train, val = pairs
    train_end_to_end(cfg, train, val, ci_params["evaluation"], *inits, tmp_path, progress=False)
    model = EndToEnd(SuperPoint(width=0.25), make_model(cfg), cfg["extract"])
    load_checkpoint(tmp_path / "best.pt", model)
    sp = SuperPoint(width=0.25)
    load_checkpoint(tmp_path / "superpoint.pt", sp)
    df = make_model(cfg)
    load_checkpoint(tmp_path / "deepf.pt", df)
    assert all(torch.equal(a, b) for a, b in zip(df.state_dict().values(), model.deepf.state_dict().values()))
    ex = SuperPointExtractor(sp, {**cfg["extract"], "softargmax": True})
    frame = train.images[0].numpy()
    with torch.no_grad():
        kp = model.eval().keypoints(torch.from_numpy(frame).float()[None, None] / 255.0)[0][0]
    np.testing.assert_allclose(ex.detect(frame).xy, kp.numpy(), atol=1e-5)
    assert kp[:, 0].max() < W and kp[:, 1].max() < H


def test_batches_without_eight_matches_are_skipped_not_stepped(inits, ci_params, tmp_path):
    blank = image_pairs(4, 2)
    blank.images.zero_()  # no texture: no keypoint passes the threshold
    cfg = _cfg(ci_params, iterations=2, val_every=2)
    cfg["extract"] = {**cfg["extract"], "threshold": 0.5}
    s = train_end_to_end(cfg, blank, blank, ci_params["evaluation"], *inits, tmp_path, progress=False)
    assert s["skipped_steps"] == 2 and s["best"]["failed"] == 4
    before = SuperPoint(width=0.25)
    load_checkpoint(inits[0], before)
    after = SuperPoint(width=0.25)
    load_checkpoint(tmp_path / "superpoint.pt", after)
    assert all(torch.equal(a, b) for a, b in zip(before.state_dict().values(), after.state_dict().values()))


@pytest.mark.parametrize("over,words", [
    ({"train_pe": False, "train_fe": False}, "SuperPoint is frozen"),
    ({"train_pe": False, "softargmax": False}, "Softargmax is off"),
])
def test_no_gradient_path_is_an_error(ci_params, over, words):
    with pytest.raises(ValueError, match=words):
        check_gradient_path(_cfg(ci_params, **over))


def test_validation_describes_each_frame_once_and_scores_like_per_pair_matching(pairs, inits, ci_params):
    """Pairs of one sequence share frames; validation's per-frame features give the same scores as
    extracting both images of every pair (the training path), with half the SuperPoint passes.
    In float32: validation's BatchNorm-folded copy rounds differently from the training network in
    bfloat16 (``fe.precision``), which moves keypoints by hundredths of a pixel."""
    from deepfepe.pose.deepf_pose import poses_from_fundamentals
    from deepfepe.train.deepf import pose_scores
    from deepfepe.train.end_to_end import validate_e2e, with_correspondences

    src = pairs[0]
    n = 5
    seq = ImagePairs(src.images[:n + 1], torch.arange(n), torch.arange(1, n + 1), src.K[:n], src.R[:n], src.t[:n],
                     src.image_size[:n], ["00"] * n, list(range(n)))
    cfg = _cfg(ci_params, precision="float32")
    model = build_model(cfg, *inits).eval()
    calls = []
    model.superpoint.register_forward_hook(lambda m, i, o: calls.append(i[0].shape[0]))
    got = validate_e2e(model, seq, ci_params["evaluation"], torch.device("cpu"), batch_size=2)
    assert sum(calls) == n + 1
    R, t, ok = np.tile(np.eye(3), (n, 1, 1)), np.tile([0.0, 0, 1], (n, 1)), np.zeros(n, bool)
    with torch.no_grad():
        for i in range(n):
            c, keep = with_correspondences(model, seq.take(torch.tensor([i]), torch.device("cpu")))
            if keep.any():
                F = model.deepf(c["pts1"], c["pts2"], c["valid"], c["image_size"], score=c["score"])["F"][:, -1].double().numpy()
                Rb, tb, okb = poses_from_fundamentals(F, c["pts1"].numpy(), c["pts2"].numpy(), c["valid"].numpy(),
                                                      c["K1"].numpy(), c["K2"].numpy())
                R[i], t[i], ok[i] = Rb[0], tb[0], okb[0]
    want = pose_scores(R, t, ok, seq.R.numpy(), seq.t.numpy(), ci_params["evaluation"])
    assert ok.sum() >= 3
    assert got.keys() == want.keys()
    for k in want:
        assert got[k] == pytest.approx(want[k], rel=1e-4, abs=1e-6), k


def test_fe_lr_factor_scales_superpoint_steps_only(pairs, inits, ci_params, tmp_path):
    """Adam's first step moves every parameter with a gradient by about its learning rate: with
    e2e.train.fe_lr_factor f, SuperPoint's largest change is f * lr, DeepF's stays lr, and f = 0
    leaves SuperPoint exactly as it started."""
    train, val = pairs
    ev = ci_params["evaluation"]
    start_sp = torch.load(inits[0], weights_only=True)["model"]
    start_df = torch.load(inits[1], weights_only=True)["model"]
    moves = {}
    for f in (0.0, 0.1, 1.0):
        cfg = _cfg(ci_params, iterations=1, val_every=10, checkpoint_every=1, lr=1.0e-3, fe_lr_factor=f, validate_start=False)
        train_end_to_end(cfg, train, val, ev, *inits, tmp_path / str(f), progress=False)
        model = EndToEnd(SuperPoint(width=0.25), make_model(cfg), cfg["extract"])
        load_checkpoint(tmp_path / str(f) / "last.pt", model)
        sp, df = model.superpoint.state_dict(), model.deepf.state_dict()
        moves[f] = (max(float((sp[k] - start_sp[k]).abs().max()) for k in start_sp if start_sp[k].is_floating_point() and "running" not in k),
                    max(float((df[k] - start_df[k]).abs().max()) for k in start_df if start_df[k].is_floating_point()))
    assert moves[0.0][0] == 0.0
    assert moves[1.0][0] == pytest.approx(1.0e-3, rel=0.05) and moves[0.1][0] == pytest.approx(1.0e-4, rel=0.05), moves
    for f in moves:
        assert moves[f][1] == pytest.approx(1.0e-3, rel=0.05), moves


def _cache_pairs(pairs: ImagePairs, sp_path, extract: dict, width: float = 0.25):
    """The pairs as the cache stage would store them: the cache's extractor on each frame, its
    matches cropped / padded as the cache writes them (deepfepe.features.correspondences.build_cache)."""
    from deepfepe.features.sift import fixed_size
    from deepfepe.train.deepf import PairSet

    sp = SuperPoint(width=width)
    load_checkpoint(sp_path, sp)
    ex = SuperPointExtractor(sp, {**extract, "softargmax": True})
    n_max = int(extract["max_matches"])
    rows = [fixed_size(ex.match(ex.detect(pairs.images[int(a)].numpy()), ex.detect(pairs.images[int(b)].numpy())), n_max)
            for a, b in zip(pairs.first, pairs.second)]
    st = lambda i, dt: torch.from_numpy(np.stack([r[i] for r in rows]).astype(dt))
    return PairSet(st(0, np.float32), st(1, np.float32), st(2, np.float32), st(3, bool), pairs.K.clone(), pairs.K.clone(),
                   pairs.R.clone(), pairs.t.clone(), pairs.image_size.clone())


def test_start_validation_on_the_frozen_cache_scores_what_the_images_give(pairs, inits, ci_params, tmp_path):
    """At step 0 the end-to-end model's matches are the cache's (same pairs, same order, float
    rounding apart), so scoring the starting networks on the val cache (start_val) gives the
    score that running SuperPoint on the frames gives; the run records it as its step 0. In
    float32: in bfloat16 the cache's BatchNorm-folded copy rounds differently from the model."""
    from deepfepe.train.deepf import validate
    from deepfepe.train.end_to_end import validate_e2e

    cfg = _cfg(ci_params, iterations=2, val_every=2, validate_start=True, precision="float32")
    _, val = pairs
    cache = _cache_pairs(val, inits[0], cfg["extract"])
    model = build_model(cfg, *inits).eval()
    with torch.no_grad():
        for i in range(len(val)):
            fr = (val.images[[int(val.first[i]), int(val.second[i])]].float() / 255.0)[:, None]
            kps, desc = model.keypoints(fr)
            p1, p2, _ = model.match(kps[0], desc[0], kps[1], desc[1])
            n = int(cache.valid[i].sum())
            assert n == len(p1) >= 8
            np.testing.assert_allclose(cache.pts1[i, :n].numpy(), p1.numpy(), atol=1e-4)
            np.testing.assert_allclose(cache.pts2[i, :n].numpy(), p2.numpy(), atol=1e-4)
    ev = ci_params["evaluation"]
    from_images = validate_e2e(model, val, ev, torch.device("cpu"))
    from_cache = validate(model.deepf, cache, cfg, ev, torch.device("cpu"))
    assert from_cache["score"] == from_images["score"]
    for k in ("rot_median", "trans_median"):
        assert from_cache[k] == pytest.approx(from_images[k], rel=1e-3), k
    train_end_to_end(cfg, pairs[0], val, ev, *inits, tmp_path, progress=False, start_val=cache)
    history = torch.load(tmp_path / "last.pt", weights_only=False)["state"]["history"]
    step0 = next(e for e in history if e["step"] == 0.0)
    assert {k: step0[k] for k in from_cache} == from_cache


def test_keypoint_loss_adds_the_weighted_epipolar_distance_of_the_batch_matches(pairs, inits, ci_params):
    """e2e.keypoint_loss: the loss grows by weight x the mean distance (OpenCV's epipolar lines) of
    the matches under the threshold, and that term alone moves SuperPoint, not DeepF."""
    cfg0 = _cfg(ci_params, keypoint_loss={"weight": 0.0, "threshold_px": 3.0})
    cfg1 = _cfg(ci_params, keypoint_loss={"weight": 0.5, "threshold_px": 3.0})
    model = build_model(cfg1, *inits).train()
    b = pairs[0].take(torch.arange(2), torch.device("cpu"))
    loss0, parts0 = e2e_loss(model, b, cfg0, 0)
    loss1, parts1 = e2e_loss(model, b, cfg1, 0)
    assert "keypoint_loss" not in parts0
    with torch.no_grad():
        c = model.correspondences(b["img1"], b["img2"])
    d = []
    for i in range(2):
        K, R, t = (b[k][i].numpy() for k in ("K1", "R", "t"))
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = np.linalg.inv(K).T @ tx @ R @ np.linalg.inv(K)
        m = c["valid"][i].numpy()
        x1, x2 = (c[k][i][m].double().numpy() for k in ("pts1", "pts2"))
        l2 = cv2.computeCorrespondEpilines(x1.reshape(-1, 1, 2), 1, F).reshape(-1, 3)
        l1 = cv2.computeCorrespondEpilines(x2.reshape(-1, 1, 2), 2, F).reshape(-1, 3)
        d.append(np.abs((l2[:, :2] * x2).sum(1) + l2[:, 2]) + np.abs((l1[:, :2] * x1).sum(1) + l1[:, 2]))
    d = np.concatenate(d)
    assert 0 < (d < 3.0).sum() < len(d)
    np.testing.assert_allclose(parts1["keypoint_loss"], d[d < 3.0].mean(), rtol=1e-4)
    torch.testing.assert_close(loss1 - loss0, torch.tensor(0.5 * parts1["keypoint_loss"]), rtol=1e-4, atol=1e-6)
    # The term's gradient reaches SuperPoint's detector through the Softargmax keypoints, never DeepF:
    # DeepF's share of loss1 - loss0 is the rounding of two equal gradients (each norm weight sums a
    # contribution per sample), against loss1's own gradient.
    model.zero_grad()
    loss1.backward(retain_graph=True)
    full = max(float(p.grad.abs().max()) for p in model.deepf.parameters() if p.grad is not None)
    model.zero_grad()
    (loss1 - loss0).backward()
    assert full > 0
    assert all(p.grad is None or float(p.grad.abs().max()) <= 1e-5 * full for p in model.deepf.parameters())
    assert any(p.grad is not None and p.grad.abs().any() for p in model.superpoint.detector.parameters())


def test_with_the_adaptation_on_the_image_steps_publish_their_last_step(pairs, inits, ci_params, tmp_path):
    """e2e.adapt on: best.pt holds the last image step whatever validated best, and the summary
    carries the start's and the published step's validation (choose_publication may compare them after
    the adaptation); with it off, the best validated step is published."""
    off = copy.deepcopy(ci_params)
    off["e2e"]["adapt"]["iterations"] = 0
    assert trainer_config(off, "Sp-Df-fp-end")["publish"] == "best"
    off["variants"]["Sp-Df-fp-end"]["adapt_steps_fraction"] = 2.0  # a share of no steps is none
    assert trainer_config(off, "Sp-Df-fp-end")["publish"] == "best"
    cfg = _cfg(ci_params, iterations=2, val_every=1, checkpoint_every=1, validate_start=True)
    assert cfg["publish"] == "last"
    summary = train_end_to_end(cfg, *pairs, ci_params["evaluation"], *inits, tmp_path, progress=False)
    history = {e["step"]: e for e in torch.load(tmp_path / "last.pt", weights_only=False)["state"]["history"]}
    assert summary["start"] == history[0.0] and summary["published"] == history[2.0] and summary["published_step"] == 2
    best, last = (torch.load(tmp_path / f, weights_only=False)["model"] for f in ("best.pt", "last.pt"))
    assert best.keys() == last.keys() and all(torch.equal(best[k], last[k]) for k in best)
