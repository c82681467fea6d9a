"""MagicPoint and SuperPoint trainers: a killed run resumes to the same weights; metrics are logged.

Tiny configurations (a few steps, slim network) so the tests check the training discipline, not
the learning; learning itself is checked by the pipeline once the feature stages are enabled.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from deepfepe.fe_data.augment import DEFAULT_PHOTOMETRIC
from deepfepe.fe_data.shapes import generate_split
from deepfepe.checkpoint_files import load_checkpoint
from deepfepe.features.superpoint import SuperPoint
from deepfepe.train import magicpoint, superpoint

COMMON = dict(width=0.25, precision="bfloat16", batch_size=2, lr=1.0e-3, seed=1, homography={}, photometric=DEFAULT_PHOTOMETRIC,
              photometric_probability=0.5, nms_radius=4, threshold=0.015, border=4, top_k=100, match_px=3.0, max_grad_norm=10.0,
              select_by="matching_accuracy")


@pytest.fixture(scope="module")
def shapes():
    tr = generate_split(2, (64, 80), 0, "train")
    va = generate_split(1, (64, 80), 0, "val")
    return (tr[0], tr[1]), (va[0][:4], va[1][:4])


def _weights(path):
    m = SuperPoint(width=0.25)
    load_checkpoint(path, m)
    return m.state_dict()


def test_magicpoint_resume_equals_uninterrupted(shapes, tmp_path, monkeypatch):
    torch.set_num_threads(1)
    cfg = dict(COMMON, iterations=6, val_every=3, checkpoint_every=2, warp_probability=0.5)
    logged = []
    full = magicpoint.train_magicpoint(cfg, *shapes, tmp_path / "full", log=lambda m, s: logged.append((s, m)), progress=False)
    assert full["steps"] == 6 and full["skipped_steps"] == 0
    assert [s for s, m in logged if "loss" in m] == list(range(1, 7))
    assert {"val_precision", "val_recall", "val_f1", "val_repeatability"} <= set().union(*(m for _, m in logged))

    # "Kill" after 4 steps: run to 4, then resume a fresh call from last.pt to 6.
    magicpoint.train_magicpoint(dict(cfg, iterations=4), *shapes, tmp_path / "part", progress=False)
    # The iterations count is part of the config hash; rewrite the partial checkpoint's hash as
    # an interrupted run of the 6-step job would have written it.
    from deepfepe.train.checkpoint import config_hash
    from deepfepe.checkpoint_files import save_checkpoint
    m = SuperPoint(width=0.25)
    opt = torch.optim.Adam(m.parameters(), lr=cfg["lr"])
    st = load_checkpoint(tmp_path / "part/last.pt", m, opt)
    save_checkpoint(tmp_path / "part/last.pt", m, opt, st, config_hash(cfg))
    resumed = magicpoint.train_magicpoint(cfg, *shapes, tmp_path / "part", progress=False)
    assert resumed["steps"] == 6
    a, b = _weights(tmp_path / "full/last.pt"), _weights(tmp_path / "part/last.pt")
    for k in a:
        assert torch.equal(a[k], b[k]), k


def test_detection_scores():
    pred = np.array([[0.0, 0.0], [10.0, 10.0], [30.0, 30.0]])
    truth = np.array([[1.0, 1.0], [10.0, 12.5], [50.0, 50.0]])
    assert magicpoint.detection_scores(pred, truth, 3.0) == (2, 3, 3)
    assert magicpoint.detection_scores(pred, truth, 1.0) == (0, 3, 3)
    assert magicpoint.detection_scores(pred[:0], truth, 3.0) == (0, 0, 3)


def test_superpoint_trainer_runs_from_magicpoint_weights(shapes, tmp_path):
    torch.set_num_threads(1)
    mp_cfg = dict(COMMON, iterations=2, val_every=2, checkpoint_every=2, warp_probability=0.0)
    magicpoint.train_magicpoint(mp_cfg, *shapes, tmp_path / "mp", progress=False)
    frames = shapes[0][0][:6]
    labels = shapes[0][1][:6]
    cfg = dict(COMMON, iterations=3, val_every=3, checkpoint_every=3, sigma_fe=0.2, lambda_desc=1.0, n_pos=50, n_neg=10,
               pos_margin=1.0, neg_margin=0.2, max_distance=1.0)
    logged = []
    out = superpoint.train_superpoint(cfg, (frames, labels), shapes[1][0], tmp_path / "mp/best.pt", tmp_path / "sp",
                                      log=lambda m, s: logged.append((s, m)), progress=False)
    assert out["steps"] == 3 and (tmp_path / "sp/best.pt").is_file()
    keys = set().union(*(m for _, m in logged))
    assert {"loss", "det", "det_warp", "desc", "val_repeatability", "val_matching_accuracy"} <= keys
    assert all(np.isfinite(m["loss"]) for _, m in logged if "loss" in m)


def test_superpoint_steps_follow_the_learning_rate_schedule(shapes, tmp_path):
    """fe.superpoint.lr_schedule: each step runs at the cosine rate of its index (the optimiser's
    rate is read back, not the logged one)."""
    from deepfepe.train.checkpoint import learning_rate

    torch.set_num_threads(1)
    mp_cfg = dict(COMMON, iterations=1, val_every=1, checkpoint_every=1, warp_probability=0.0)
    magicpoint.train_magicpoint(mp_cfg, *shapes, tmp_path / "mp", progress=False)
    cfg = dict(COMMON, iterations=4, val_every=4, checkpoint_every=4, sigma_fe=0.2, lambda_desc=1.0, n_pos=50, n_neg=10,
               pos_margin=1.0, neg_margin=0.2, max_distance=1.0, lr_schedule={"kind": "cosine", "final_fraction": 0.1})
    used = []
    orig = superpoint.finite_step
    superpoint.finite_step = lambda loss, model, opt, g: (used.append(opt.param_groups[0]["lr"]), orig(loss, model, opt, g))[1]
    try:
        superpoint.train_superpoint(cfg, (shapes[0][0][:6], shapes[0][1][:6]), shapes[1][0], tmp_path / "mp/best.pt",
                                    tmp_path / "sp", progress=False)
    finally:
        superpoint.finite_step = orig
    assert used == pytest.approx([learning_rate(cfg, k) for k in range(4)])
    assert used[0] == pytest.approx(1e-3) and used[-1] == pytest.approx(1e-4)


@pytest.mark.parametrize("select_by", ["matching_accuracy", "correct_matches"])
def test_superpoint_best_checkpoint_follows_select_by(shapes, tmp_path, select_by):
    """best.pt is the validation step with the highest `select_by`; correct matches per frame are
    matches per frame times matching accuracy."""
    torch.set_num_threads(1)
    mp_cfg = dict(COMMON, iterations=30, val_every=30, checkpoint_every=30, warp_probability=0.0)
    magicpoint.train_magicpoint(mp_cfg, *shapes, tmp_path / "mp", progress=False)
    cfg = dict(COMMON, iterations=6, val_every=1, checkpoint_every=6, sigma_fe=0.2, lambda_desc=1.0, n_pos=50, n_neg=10,
               pos_margin=1.0, neg_margin=0.2, max_distance=1.0, threshold=0.001, lr=1.0e-2, select_by=select_by)
    out = superpoint.train_superpoint(cfg, (shapes[0][0][:6], shapes[0][1][:6]), shapes[1][0], tmp_path / "mp/best.pt",
                                      tmp_path / "sp", progress=False)
    hist = torch.load(tmp_path / "sp/last.pt", weights_only=False)["state"]["history"]
    for e in hist:
        assert e["correct_matches"] == pytest.approx(e["matches"] * e["matching_accuracy"])
    values = [e[select_by] for e in hist]
    assert out["best_step"] == hist[int(np.argmax(values))]["step"]
    # The two metrics disagree on this run, so the test tells them apart.
    assert np.argmax([e["matching_accuracy"] for e in hist]) != np.argmax([e["correct_matches"] for e in hist])
