"""DeepF training from a correspondence cache: resume equals an uninterrupted run, the trained
model beats the unweighted 8-point on validation, the evaluation stage scores a DeepF variant,
and the -fp variant starts from the -f checkpoint."""
from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from deepfepe.features.cache import CacheWriter, PairRecord
from deepfepe.evaluate.pose_eval import estimate_pairs, summarize
from deepfepe.checkpoint_files import load_checkpoint
from deepfepe.train.deepf import read_pairs, train_deepf, trainer_config, validate
from deepfepe.pose.deepf import make_model

_spec = importlib.util.spec_from_file_location("synthetic_two_view", Path(__file__).parents[1] / "pose" / "synthetic_two_view.py")
S = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(S)

N_MAX = 160


@pytest.fixture(autouse=True)
def one_thread():
    """Training results depend on the float summation order, hence on the thread count: pin it
    (the same seed on one CPU thread gives the same numbers)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _record(seed: int, n_valid: int, frame: int) -> PairRecord:
    """A pair with 40 % gross outliers among its valid matches and garbage padding."""
    sc = S.make_scene(seed, n=N_MAX, noise_px=0.3, outlier_frac=0.4)
    valid = np.arange(N_MAX) < n_valid
    p1, p2 = sc.x1.astype(np.float32).copy(), sc.x2.astype(np.float32).copy()
    rng = np.random.default_rng(seed)
    p1[~valid] = rng.uniform(0, 416, ((~valid).sum(), 2))
    p2[~valid] = rng.uniform(0, 128, ((~valid).sum(), 2))
    return PairRecord(p1, p2, valid.astype(np.float32), valid, n_valid, sc.K1, sc.K2, sc.R, sc.t, "00", frame, frame + 1, (128, 416))


def _write(path: Path, seeds: range, split: str) -> Path:
    with CacheWriter(path, len(seeds), N_MAX, {"features": "sift", "feature_params": {}, "domain": "synth-kitti", "split": split}) as w:
        for k, s in enumerate(seeds):
            w.add(_record(s, N_MAX - 20 * (k % 3), k))
    return path


@pytest.fixture(scope="module")
def caches(tmp_path_factory):
    d = tmp_path_factory.mktemp("pe_cache")
    return _write(d / "train.h5", range(1000, 1024), "train"), _write(d / "val.h5", range(2000, 2008), "val")


def _params(ci_params: dict, **train) -> dict:
    p = ci_params
    p["pe"]["train"].update({"iterations": 40, "batch_size": 4, "val_every": 20, "checkpoint_every": 10, **train})
    p["variants"].update({
        "Si-Df-f": {"features": "sift", "pose": "deepf", "loss": "f", "init": "none", "end_to_end": False},
        "Si-Df-p": {"features": "sift", "pose": "deepf", "loss": "pose", "init": "none", "end_to_end": False},
        "Si-Df-fp": {"features": "sift", "pose": "deepf", "loss": "pose", "init": "Si-Df-f", "end_to_end": False},
    })
    return p


def _weights(path: Path, cfg: dict) -> list[torch.Tensor]:
    m = make_model(cfg)
    load_checkpoint(path, m)
    return [t.detach().clone() for t in m.state_dict().values()]


class Interrupted(Exception):
    pass


@pytest.mark.parametrize("variant", ["Si-Df-f", "Si-Df-p"])
def test_resume_equals_uninterrupted(caches, ci_params, tmp_path, variant):
    p = _params(ci_params)
    cfg = trainer_config(p, variant)
    train, val = read_pairs(caches[0]), read_pairs(caches[1])
    full = train_deepf(cfg, train, val, p["evaluation"], None, tmp_path / "full", progress=False)

    def kill_at_25(metrics, step):
        if step == 25:  # the job dies mid-run; last.pt holds step 20
            raise Interrupted

    with pytest.raises(Interrupted):
        train_deepf(cfg, train, val, p["evaluation"], None, tmp_path / "resumed", kill_at_25, progress=False)
    assert torch.load(tmp_path / "resumed" / "last.pt", weights_only=True)["state"]["step"] == 20
    # Snakemake deletes a failed job's outputs: best.pt must not be needed to resume.
    assert not (tmp_path / "resumed" / "best.pt").exists()
    executed = []  # the steps the resumed run takes (logged with their loss), validations apart
    resumed = train_deepf(cfg, train, val, p["evaluation"], None, tmp_path / "resumed",
                          lambda metrics, step: executed.append(step) if "loss" in metrics else None, progress=False)
    # It continues from last.pt: steps 21..40 only (a restart from step 0 would reach the same
    # weights, deterministically, so the weight checks below cannot tell it apart).
    assert executed == list(range(21, 41))
    assert resumed["steps"] == full["steps"] == 40 and full["skipped_steps"] == 0
    assert resumed["best"] == full["best"]
    for name in ("last.pt", "best.pt"):
        for a, b in zip(_weights(tmp_path / "full" / name, cfg), _weights(tmp_path / "resumed" / name, cfg)):
            assert torch.equal(a, b)


def test_best_step_before_the_kill_survives_snakemake_removing_outputs(caches, ci_params, tmp_path):
    """The best validation comes before the job is killed, and Snakemake then removes the failed
    job's outputs (best.pt): the resumed run still publishes the weights of that best step."""
    p = _params(ci_params, iterations=30, val_every=10, checkpoint_every=10)
    cfg = trainer_config(p, "Si-Df-f")
    cfg["lr"] = 5.0e-2  # so large that later steps get worse: the best is an early step
    cfg["publish"] = "best"
    train, val = read_pairs(caches[0]), read_pairs(caches[1])
    full = train_deepf(cfg, train, val, p["evaluation"], None, tmp_path / "full", progress=False)
    assert full["best_step"] < 30, "the test needs a best step before the end"

    def kill(metrics, step):
        if step == full["best_step"] + 1:
            raise Interrupted

    with pytest.raises(Interrupted):
        train_deepf(cfg, train, val, p["evaluation"], None, tmp_path / "resumed", kill, progress=False)
    (tmp_path / "resumed" / "best.pt").unlink(missing_ok=True)  # what Snakemake does to a failed job's outputs
    resumed = train_deepf(cfg, train, val, p["evaluation"], None, tmp_path / "resumed", progress=False)
    assert resumed == full
    for a, b in zip(_weights(tmp_path / "full" / "best.pt", cfg), _weights(tmp_path / "resumed" / "best.pt", cfg)):
        assert torch.equal(a, b)


def test_trained_deepf_beats_the_unweighted_eight_point(caches, ci_params, tmp_path):
    # 450 steps: at 300 the outcome hung on the float rounding of the run (seeds 0-9 ended at
    # translation medians of 1.2 to 19 deg); at 450, seeds 0-4 ended at 0.17-0.45 / 1.7-5.2 deg.
    p = _params(ci_params, iterations=450, lr=1.0e-3, val_every=150, checkpoint_every=150)
    # 40 % gross outliers: at the reference clamp (0.02) nearly every virtual point of a random
    # start's estimate is clamped and there is no gradient; real caches have far fewer outliers.
    p["pe"]["f_loss"]["clamp"] = 0.5
    cfg = trainer_config(p, "Si-Df-f")
    train, val = read_pairs(caches[0]), read_pairs(caches[1])
    torch.manual_seed(0)
    before = validate(make_model(cfg), val, cfg, p["evaluation"], torch.device("cpu"))
    summary = train_deepf(cfg, train, val, p["evaluation"], None, tmp_path, progress=False)
    m = make_model(cfg)
    load_checkpoint(tmp_path / "best.pt", m)
    after = validate(m, val, cfg, p["evaluation"], torch.device("cpu"))
    assert summary["skipped_steps"] == 0
    # 40 % gross outliers: near-uniform weights give errors of degrees; learned weights fix most pairs.
    assert after["rot_median"] < 0.25 * before["rot_median"], (before, after)
    assert after["trans_median"] < 0.5 * before["trans_median"], (before, after)
    # Absolute bounds against the ground-truth poses (the ratios above pass with any pose recovery
    # that is merely better than a random start's, e.g. one that uses F^T: 4.7 deg here). This run
    # reaches a rotation median of 0.43 deg, below the 2.15 deg of always predicting no rotation
    # on these validation pairs; the translation bound is a sanity bound (5.2 deg reached).
    assert after["rot_median"] < 1.2, (before, after)
    assert after["trans_median"] < 10.0, (before, after)


def test_evaluation_stage_scores_a_deepf_variant_and_fp_starts_from_f(caches, ci_params, tmp_path):
    p = _params(ci_params, iterations=20, val_every=10)
    train, val = read_pairs(caches[0]), read_pairs(caches[1])
    train_deepf(trainer_config(p, "Si-Df-f"), train, val, p["evaluation"], None, tmp_path / "f", progress=False)
    cfg_fp = dict(trainer_config(p, "Si-Df-fp"), iterations=1, val_every=1)
    cfg_fp["lr"] = 1.0e-12  # one step that changes nothing measurable: the start must be -f's weights
    train_deepf(cfg_fp, train, val, p["evaluation"], tmp_path / "f" / "best.pt", tmp_path / "fp", progress=False)
    for a, b in zip(_weights(tmp_path / "f" / "best.pt", cfg_fp), _weights(tmp_path / "fp" / "last.pt", cfg_fp)):
        assert torch.allclose(a.float(), b.float(), atol=1e-6)

    df = estimate_pairs(p, "Si-Df-f", caches[1], progress=False, model=tmp_path / "f" / "best.pt")
    m = summarize(df, p["evaluation"])
    assert m["n_pairs"] == 8 and m["n_failed"] == 0
    # The evaluation stage and the trainer's validation score the same estimates.
    mod = make_model(trainer_config(p, "Si-Df-f"))
    load_checkpoint(tmp_path / "f" / "best.pt", mod)
    v = validate(mod, val, trainer_config(p, "Si-Df-f"), p["evaluation"], torch.device("cpu"))
    assert m["rotation"]["median"] == pytest.approx(v["rot_median"], rel=1e-6)
    with pytest.raises(ValueError, match="--model"):
        estimate_pairs(p, "Si-Df-f", caches[1], progress=False)


def test_pairs_with_too_few_matches_are_not_trained_on(tmp_path):
    path = tmp_path / "few.h5"
    with CacheWriter(path, 2, N_MAX, {"features": "sift", "feature_params": {}, "domain": "d", "split": "train"}) as w:
        w.add(_record(1, 5, 0))
        w.add(_record(2, 100, 1))
    assert len(read_pairs(path)) == 1
    with CacheWriter(tmp_path / "none.h5", 1, N_MAX, {"features": "sift", "feature_params": {}, "domain": "d", "split": "train"}) as w:
        w.add(_record(1, 5, 0))
    with pytest.raises(ValueError, match="none.h5.*8 or more valid"):
        read_pairs(tmp_path / "none.h5")


def test_rerun_of_a_finished_job_trains_again(caches, ci_params, tmp_path):
    """The workflow reruns a finished job only after removing its outputs (best.pt): the finished
    last.pt must not be taken as a resume point (that would train nothing and write no best.pt)."""
    p = _params(ci_params, iterations=20, val_every=10)
    cfg = trainer_config(p, "Si-Df-f")
    train, val = read_pairs(caches[0]), read_pairs(caches[1])
    first = train_deepf(cfg, train, val, p["evaluation"], None, tmp_path, progress=False)
    before = _weights(tmp_path / "best.pt", cfg)
    (tmp_path / "best.pt").unlink()
    again = train_deepf(cfg, train, val, p["evaluation"], None, tmp_path, progress=False)
    assert again == first and (tmp_path / "best.pt").is_file()
    for a, b in zip(before, _weights(tmp_path / "best.pt", cfg)):
        assert torch.equal(a, b)


def test_learning_rate_schedules():
    from deepfepe.train.deepf import learning_rate

    const = {"lr": 1e-3, "iterations": 101, "lr_schedule": {"kind": "constant", "final_fraction": 0.5}}
    assert [learning_rate(const, k) for k in (0, 50, 100)] == [1e-3] * 3
    cos = {"lr": 1e-3, "iterations": 101, "lr_schedule": {"kind": "cosine", "final_fraction": 0.05}}
    assert learning_rate(cos, 0) == pytest.approx(1e-3)
    assert learning_rate(cos, 50) == pytest.approx(1e-3 * (0.05 + 0.95 * 0.5))  # half way: cos(pi/2) = 0
    assert learning_rate(cos, 100) == pytest.approx(5e-5)
    assert learning_rate(cos, 25) == pytest.approx(1e-3 * (0.05 + 0.95 * 0.5 * (1 + np.cos(np.pi / 4))))
    lrs = [learning_rate(cos, k) for k in range(101)]
    assert all(a >= b for a, b in zip(lrs, lrs[1:])), "monotone decay"


def test_training_steps_use_the_scheduled_rate(caches, ci_params, tmp_path):
    """The optimiser takes each step with the schedule's rate (logged per step as `lr`)."""
    from deepfepe.train.deepf import learning_rate

    p = _params(ci_params, iterations=10, val_every=10)
    p["pe"]["train"]["lr_schedule"] = {"kind": "cosine", "final_fraction": 0.1}
    cfg = trainer_config(p, "Si-Df-f")
    rates = {}
    train_deepf(cfg, read_pairs(caches[0]), read_pairs(caches[1]), p["evaluation"], None, tmp_path,
                lambda m, step: rates.update({step: m["lr"]}) if "lr" in m else None, progress=False)
    assert rates == {k + 1: pytest.approx(learning_rate(cfg, k)) for k in range(10)}
    assert rates[10] == pytest.approx(0.1 * cfg["lr"])


def _toy_training_loop(tmp_path, **cfg_extra):
    """`training_loop` on a 3-input linear model for 4 steps, validated every 2, whose score falls as
    the weights move away from the start (so step 0 is the true best). Returns (summary, model,
    starting state dict)."""
    from deepfepe.checkpoint_files import TrainState
    from deepfepe.train.deepf import training_loop

    torch.manual_seed(0)
    model = torch.nn.Linear(3, 1)
    start = {k: v.clone() for k, v in model.state_dict().items()}
    opt = torch.optim.SGD(model.parameters(), lr=0.1)
    x = torch.randn(4, 3)
    cfg = {"iterations": 4, "batch_size": 2, "lr": 0.1, "seed": 0, "val_every": 2, "checkpoint_every": 2, **cfg_extra}
    score = lambda: {"score": -float(sum((model.state_dict()[k] - start[k]).abs().sum() for k in start))}
    out = training_loop(model, opt, TrainState(), cfg, 4, lambda idx, k: (model(x[idx]).sum(), {}), score, tmp_path, "h",
                        "test", None, progress=False)
    return out, model, start


@pytest.mark.parametrize("validate_start", [False, True])
def test_validate_start_lets_the_starting_weights_win(tmp_path, validate_start):
    """A fine-tuning run whose every step lowers the validation score publishes its starting
    weights as best.pt when validate_start is on, and its best step otherwise."""
    out, model, start = _toy_training_loop(tmp_path, validate_start=validate_start)
    best = torch.nn.Linear(3, 1)
    load_checkpoint(tmp_path / "best.pt", best)
    if validate_start:
        assert out["best_step"] == 0 and out["best"]["step"] == 0.0
        assert all(torch.equal(best.state_dict()[k], start[k]) for k in start)
    else:
        assert out["best_step"] == 2
        assert not torch.equal(best.state_dict()["weight"], start["weight"])


def test_max_matches_samples_each_pair_s_valid_matches(caches):
    """`take(max_matches=M)`: every pair keeps min(M, its valid count) matches, all of them real
    (valid) matches of that pair with their own scores, a different draw per rng and the same
    draw for the same rng; over many draws every valid match is picked."""
    pairs = read_pairs(caches[0])
    idx = np.arange(6)
    full = pairs.take(idx, torch.device("cpu"))
    n_valid = full["valid"].sum(1)
    a = pairs.take(idx, torch.device("cpu"), 50, np.random.default_rng(3))
    assert a["pts1"].shape[1] == 50
    assert torch.equal(a["valid"].sum(1), torch.clamp(n_valid, max=50))
    for r in range(len(idx)):
        rows = {tuple(v): s for v, s in zip(torch.cat([full["pts1"][r], full["pts2"][r]], 1)[full["valid"][r]].tolist(),
                                           full["score"][r][full["valid"][r]].tolist())}
        got = torch.cat([a["pts1"][r], a["pts2"][r]], 1)[a["valid"][r]].tolist()
        assert len(set(map(tuple, got))) == len(got), "no match drawn twice"
        assert all(rows[tuple(g)] == s for g, s in zip(got, a["score"][r][a["valid"][r]].tolist()))
    same = pairs.take(idx, torch.device("cpu"), 50, np.random.default_rng(3))
    other = pairs.take(idx, torch.device("cpu"), 50, np.random.default_rng(4))
    assert torch.equal(a["pts1"], same["pts1"]) and not torch.equal(a["pts1"], other["pts1"])
    seen = set()
    for s in range(60):
        b = pairs.take(idx[:1], torch.device("cpu"), 50, np.random.default_rng(s))
        seen |= set(map(tuple, b["pts1"][0][b["valid"][0]].tolist()))
    assert len(seen) == int(n_valid[0])
    wide = pairs.take(idx, torch.device("cpu"), 10_000, np.random.default_rng(0))
    assert torch.equal(wide["pts1"], full["pts1"]), "M above the width: the batch as it was"


def test_max_matches_trains_on_the_sample(caches, ci_params, tmp_path):
    """With pe.train.max_matches the steps see at most M columns, and the run is reproducible."""
    import deepfepe.train.deepf as D

    p = _params(ci_params, iterations=4, val_every=4, max_matches=32)
    cfg = trainer_config(p, "Si-Df-f")
    widths = []
    orig = D.batch_loss
    D.batch_loss = lambda model, b, cfg, step: (widths.append(b["pts1"].shape[1]), orig(model, b, cfg, step))[1]
    try:
        train_deepf(cfg, read_pairs(caches[0]), read_pairs(caches[1]), p["evaluation"], None, tmp_path / "a", progress=False)
        train_deepf(cfg, read_pairs(caches[0]), read_pairs(caches[1]), p["evaluation"], None, tmp_path / "b", progress=False)
    finally:
        D.batch_loss = orig
    assert widths == [32] * 8
    for x, y in zip(_weights(tmp_path / "a" / "last.pt", cfg), _weights(tmp_path / "b" / "last.pt", cfg)):
        assert torch.equal(x, y)


def test_publish_last_writes_the_last_step_and_records_the_best(tmp_path):
    """`publish: last`: best.pt holds the weights of the last step (equal to last.pt's), while the
    summary still records the best validated step (here the start) and names the published one."""
    out, model, start = _toy_training_loop(tmp_path, validate_start=True, publish="last")
    assert out["best_step"] == 0 and out["published_step"] == 4 and out["steps"] == 4
    best, last = torch.nn.Linear(3, 1), torch.nn.Linear(3, 1)
    load_checkpoint(tmp_path / "best.pt", best)
    load_checkpoint(tmp_path / "last.pt", last)
    for k in start:
        assert torch.equal(best.state_dict()[k], last.state_dict()[k])
        assert torch.equal(best.state_dict()[k], model.state_dict()[k])
    assert not torch.equal(best.state_dict()["weight"], start["weight"])


def test_publish_last_if_init_publishes_the_last_step_of_a_fine_tuning_phase_only(caches, ci_params, tmp_path):
    """`publish: last_if_init`: a run from scratch publishes its best validated step (here an early
    one), a run from an init (Si-Df-fp from Si-Df-f) its last step, whatever validated best."""
    from deepfepe.train.deepf import published_choice

    assert [published_choice("last_if_init", b) for b in (False, True)] == ["best", "last"]
    assert published_choice("best", True) == "best" and published_choice("last", False) == "last"
    with pytest.raises(ValueError, match="last_if_init"):
        published_choice("first", True)
    p = _params(ci_params, iterations=30, val_every=10, checkpoint_every=10, validate_start=True, publish="last_if_init")
    train, val = read_pairs(caches[0]), read_pairs(caches[1])
    cfg_f = dict(trainer_config(p, "Si-Df-f"), lr=5.0e-2)  # so large that later steps get worse: the best is an early one
    f = train_deepf(cfg_f, train, val, p["evaluation"], None, tmp_path / "f", progress=False)
    assert f["best_step"] < 30 and f["published_step"] == f["best_step"], "the test needs a best step before the end"
    assert not all(torch.equal(a, b) for a, b in zip(_weights(tmp_path / "f" / "best.pt", cfg_f), _weights(tmp_path / "f" / "last.pt", cfg_f)))
    cfg_fp = dict(trainer_config(p, "Si-Df-fp"), lr=5.0e-2)
    fp = train_deepf(cfg_fp, train, val, p["evaluation"], tmp_path / "f" / "best.pt", tmp_path / "fp", progress=False)
    assert fp["published_step"] == 30
    for a, b in zip(_weights(tmp_path / "fp" / "best.pt", cfg_fp), _weights(tmp_path / "fp" / "last.pt", cfg_fp)):
        assert torch.equal(a, b)


def test_steps_fraction_scales_a_variants_training_steps(ci_params):
    """variants.<v>.steps_fraction: trainer_config trains that share of pe.train.iterations (the
    schedules stretch with it); other variants keep pe.train.iterations."""
    import copy

    p = copy.deepcopy(ci_params)
    p["pe"]["train"]["iterations"] = 30
    p["variants"]["Si-Df-fp"]["steps_fraction"] = 0.5
    p["variants"]["Si-Df-f"].pop("steps_fraction", None)
    assert trainer_config(p, "Si-Df-fp")["iterations"] == 15
    assert trainer_config(p, "Si-Df-f")["iterations"] == 30
    p["variants"]["Si-Df-fp"]["steps_fraction"] = 0.01
    assert trainer_config(p, "Si-Df-fp")["iterations"] == 1


def test_f_loss_weight_adds_the_f_loss_to_a_pose_loss_variant(caches, ci_params):
    """variants.<v>.f_loss_weight w: the batch loss is the pose-loss plus w times the F-loss, each
    computed here on its own; absent, the configuration is the one it always was."""
    from deepfepe.config import ConfigError, validate as validate_params
    from deepfepe.pose.losses import f_loss, make_virtual_correspondences, pose_loss
    from deepfepe.train.deepf import batch_loss

    p = _params(ci_params)
    plain = trainer_config(p, "Si-Df-fp")
    assert "f_loss_weight" not in plain
    p["variants"]["Si-Df-fp"]["f_loss_weight"] = 2.5
    cfg = trainer_config(p, "Si-Df-fp")
    assert cfg["f_loss_weight"] == 2.5
    torch.manual_seed(0)
    model = make_model(cfg)
    b = read_pairs(caches[0]).take(np.arange(4), torch.device("cpu"))
    total, parts = batch_loss(model, b, cfg, 0)
    only_pose, _ = batch_loss(model, b, plain, 0)
    F = model(b["pts1"], b["pts2"], b["valid"], b["image_size"], score=b["score"])["F"]
    fl, pl = cfg["f_loss"], cfg["pose_loss"]
    v1, v2, vv = make_virtual_correspondences(b["K1"], b["K2"], b["R"], b["t"], b["image_size"], fl)
    f_ref = f_loss(F, v1, v2, vv, b["image_size"], clamp=float(fl["clamp"]), coords=str(fl["coords"]))
    p_ref, _ = pose_loss(F, b["K1"], b["K2"], b["R"], b["t"], c_r=pl["c_r"], c_t=pl["c_t"], lambda_rt=float(pl["lambda_rt"]),
                         rule=str(pl["selection"]), pts1=b["pts1"], pts2=b["pts2"], valid=b["valid"])
    assert float(f_ref.detach()) > 0
    assert float(only_pose.detach()) == pytest.approx(float(p_ref.detach()), rel=1e-6)
    assert float(total.detach()) == pytest.approx(float(p_ref.detach()) + 2.5 * float(f_ref.detach()), rel=1e-6)
    assert parts["f_loss"] == pytest.approx(float(f_ref.detach()), rel=1e-6)
    # On an F-loss variant the weight means nothing: refused by name.
    p["variants"]["Si-Df-f"]["f_loss_weight"] = 1.0
    with pytest.raises(ConfigError, match=r"variants\.Si-Df-f\.f_loss_weight"):
        validate_params(p)


def test_motion_augment_reaches_the_training_steps_and_is_reproducible(caches, ci_params, tmp_path):
    """pe.train.motion_augment on: the steps see turned / swapped pairs (other poses than the
    cache's), a seed trains the same weights twice; off, trainer_config is what it always was."""
    import deepfepe.train.deepf as D

    off = trainer_config(_params(ci_params), "Si-Df-f")
    assert "motion_augment" not in off
    aug = {"probability": 1.0, "yaw_deg": 30.0, "pitch_deg": 5.0, "roll_deg": 20.0, "swap_probability": 0.5, "min_valid": 16}
    p = _params(ci_params, iterations=3, val_every=3, motion_augment=aug)
    cfg = trainer_config(p, "Si-Df-f")
    assert cfg["motion_augment"] == aug
    train = read_pairs(caches[0])
    seen = []
    orig = D.batch_loss
    D.batch_loss = lambda model, b, cfg, step: (seen.append(b["R"].clone()), orig(model, b, cfg, step))[1]
    try:
        train_deepf(cfg, train, read_pairs(caches[1]), p["evaluation"], None, tmp_path / "a", progress=False)
        train_deepf(cfg, train, read_pairs(caches[1]), p["evaluation"], None, tmp_path / "b", progress=False)
    finally:
        D.batch_loss = orig
    cache_R = train.R
    for R in seen[:3]:
        # No batch rotation is one of the cache's own: every pair was turned.
        assert all(min(float((r - c).abs().max()) for c in cache_R) > 1e-6 for r in R)
    for x, y in zip(_weights(tmp_path / "a" / "last.pt", cfg), _weights(tmp_path / "b" / "last.pt", cfg)):
        assert torch.equal(x, y)
