"""DeepF adapted to an end-to-end run's fine-tuned SuperPoint (deepfepe.train.adaptation), on a tiny
KITTI-layout domain: the caches it trains on are the cache stage's for that SuperPoint, deepf.pt
ends up holding the adapted network, and a run that published its start is left alone."""
from __future__ import annotations

import copy

import numpy as np
import pytest
import skimage.data
import torch

from deepfepe.checkpoint_files import TrainState, load_checkpoint, save_checkpoint
from deepfepe.config import validate
from deepfepe.features.cache import CorrespondenceCache
from deepfepe.features.correspondences import build_cache
from deepfepe.features.superpoint import SuperPoint
from deepfepe.paths import adaptation_iterations
from deepfepe.pose.deepf import make_model
from deepfepe.sequences.kitti import write_sequence
from deepfepe.train.adaptation import adapt_deepf, choose_publication

K = np.array([[241.0, 0.0, 207.5], [0.0, 241.0, 63.5], [0.0, 0.0, 1.0]])


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    """Sequence 07 (5 frames, train) and 03 (3 frames, val): a window sliding over a photograph."""
    root = tmp_path_factory.mktemp("kitti")
    big = skimage.data.astronaut()
    frames = [np.ascontiguousarray(big[150:278, 20 + 5 * i: 436 + 5 * i]) for i in range(5)]
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 0, 3] = 0.1 * np.arange(5)
    poses[:, 2, 3] = 0.9 * np.arange(5)
    write_sequence(root, "07", frames, K, poses)
    write_sequence(root, "03", frames[:3], K, poses[:3])
    return root


def _params(default_params: dict, root, iterations: int) -> dict:
    p = copy.deepcopy(default_params)
    p["domains"]["tiny"] = {"source": "disk", "root": str(root), "splits": {"train": ["07"], "val": ["03"], "test": []}}
    p["pe"]["domain"] = "tiny"
    p["fe"]["extract"].update(scale=1.0, top_k=150, threshold=0.0)  # random networks: keep the extraction small
    p["pe"]["model"].update(passes=2)
    p["pe"]["train"].update(batch_size=2, val_every=2, checkpoint_every=2)
    p["e2e"]["adapt"]["iterations"] = iterations
    return validate(p)


@pytest.fixture
def run_dir(tmp_path, default_params, root):
    """An e2e-train output folder (random fine-tuned SuperPoint and DeepF) and the base SuperPoint."""
    p = _params(default_params, root, 4)
    torch.manual_seed(0)
    base, tuned = SuperPoint(width=p["fe"]["width"]), SuperPoint(width=p["fe"]["width"])
    save_checkpoint(tmp_path / "base.pt", base, None, TrainState(), "x")
    out = tmp_path / "e2e"
    out.mkdir()
    save_checkpoint(out / "superpoint.pt", tuned, None, TrainState(), "x")
    save_checkpoint(out / "deepf.pt", make_model({"model": p["pe"]["model"]}), None, TrainState(), "x")
    return out, tmp_path / "base.pt"


def _weights(path, p) -> dict:
    m = make_model({"model": p["pe"]["model"]})
    load_checkpoint(path, m)
    return {k: v.clone() for k, v in m.state_dict().items()}


def test_adapted_deepf_trains_on_the_fine_tuned_features_and_replaces_deepf(run_dir, default_params, root, tmp_path):
    out, base = run_dir
    p = _params(default_params, root, 4)
    init = _weights(out / "deepf.pt", p)
    log = []
    summary = adapt_deepf(p, "Sp-Df-fp-end", 0, out, base, lambda m, s: log.append((dict(m), s)), progress=False)
    assert summary is not None and summary["steps"] == 4
    # The caches are the cache stage's for the fine-tuned SuperPoint, not for the base one.
    for split in ("train", "val"):
        ref = build_cache(p, "superpoint", "tiny", split, tmp_path / f"{split}.h5", progress=False, model=out / "superpoint.pt")
        old = build_cache(p, "superpoint", "tiny", split, tmp_path / f"old_{split}.h5", progress=False, model=base)
        with CorrespondenceCache(out / "adapt" / f"{split}.h5") as a, CorrespondenceCache(ref) as b, CorrespondenceCache(old) as c:
            ra, rb, rc = a.read(), b.read(), c.read()
            assert all(np.array_equal(ra[k], rb[k]) for k in ra)
            assert not np.array_equal(ra["pts1"], rc["pts1"])
    adapted = _weights(out / "deepf.pt", p)
    assert all(torch.equal(adapted[k], v) for k, v in _weights(out / "adapt" / "best.pt", p).items())
    assert any(not torch.equal(adapted[k], init[k]) for k in init), "DeepF moved"
    assert all(torch.equal(v, init[k]) for k, v in _weights(out / "adapt" / "init.pt", p).items()), "init.pt is the image steps' DeepF"
    assert log and all(all(k.startswith("adapt_") for k in m) for m, _ in log)


@pytest.mark.parametrize("variant, choice, stereo", [("Sp-Df-fp-end", "adaptation", True), ("Sp-Df-f-end", "adaptation", False),
                                                     ("Sp-Df-fp-end", "none", False), ("Sp-Df-fp-end", "pose_loss", True)])
def test_the_adaptation_draws_stereo_pairs_only_where_asked(run_dir, default_params, tmp_path, variant, choice, stereo):
    """stereo_pairs `adaptation` gives a pose-loss adaptation its train split's stereo pairs (its
    cache holds every frame_step-th frame's, not the cache stage's sparser cache_frame_step: frame1 ==
    frame2, the right camera's offset) and an F-loss one none."""
    out, base = run_dir
    root = tmp_path / "stereo"
    big = skimage.data.astronaut()
    frames = [np.ascontiguousarray(big[150:278, 20 + 5 * i: 436 + 5 * i]) for i in range(5)]
    right = [(i, np.ascontiguousarray(big[150:278, 35 + 5 * i: 451 + 5 * i])) for i in (0, 4)]
    poses = np.tile(np.eye(4), (5, 1, 1))
    poses[:, 2, 3] = 0.9 * np.arange(5)
    write_sequence(root, "07", frames, K, poses, right_images=right, right_baseline=0.54)
    write_sequence(root, "03", frames[:3], K, poses[:3])
    p = _params(default_params, root, 2)
    p["domains"]["tiny"]["stereo"] = {"splits": ["train"], "frame_step": 4, "cache_frame_step": {"sift": 8, "superpoint": 8}}
    p["pe"]["train"]["stereo_pairs"] = choice
    p = validate(p)
    assert adapt_deepf(p, variant, 0, out, base, progress=False) is not None
    with CorrespondenceCache(out / "adapt" / "train.h5") as c:
        d = c.read()
    if stereo:
        np.testing.assert_array_equal(d["frame1"], [0, 1, 2, 3, 0, 4])
        np.testing.assert_array_equal(d["frame2"], [1, 2, 3, 4, 0, 4])
        np.testing.assert_allclose(d["t"][4:], [[-0.54, 0.0, 0.0]] * 2, atol=1e-9)
    else:
        np.testing.assert_array_equal(d["frame1"], [0, 1, 2, 3])


def test_a_run_that_published_its_start_is_not_adapted(run_dir, default_params, root):
    out, base = run_dir
    p = _params(default_params, root, 4)
    before = (out / "deepf.pt").read_bytes()
    (out / "superpoint.pt").write_bytes(base.read_bytes())  # the base weights: the run published its start
    assert adapt_deepf(p, "Sp-Df-fp-end", 0, out, base, progress=False) is None
    assert (out / "deepf.pt").read_bytes() == before and not (out / "adapt").exists()


def test_zero_iterations_turn_the_adaptation_off(run_dir, default_params, root):
    out, base = run_dir
    before = (out / "deepf.pt").read_bytes()
    assert adapt_deepf(_params(default_params, root, 0), "Sp-Df-fp-end", 0, out, base, progress=False) is None
    assert (out / "deepf.pt").read_bytes() == before and not (out / "adapt").exists()


@pytest.mark.parametrize("fraction, steps", [(None, 2), (2.0, 4), (0.1, 1)])
def test_a_variants_adapt_steps_fraction_scales_its_adaptation(run_dir, default_params, root, fraction, steps):
    """variants.<v>.adapt_steps_fraction: the variant adapts that share of e2e.adapt.iterations
    (rounded, at least one step), and the trainer runs exactly that many."""
    out, base = run_dir
    p = _params(default_params, root, 2)
    p["variants"]["Sp-Df-f-end"].pop("adapt_steps_fraction", None)
    if fraction is not None:
        p["variants"]["Sp-Df-f-end"]["adapt_steps_fraction"] = fraction
    p = validate(p)
    assert adaptation_iterations(p, "Sp-Df-f-end") == steps
    summary = adapt_deepf(p, "Sp-Df-f-end", 0, out, base, progress=False)
    assert summary is not None and summary["steps"] == steps
    state = torch.load(out / "adapt" / "last.pt", weights_only=False)["state"]
    assert int(state["step"]) == steps


def test_no_fraction_turns_on_an_adaptation_that_e2e_adapt_turns_off(run_dir, default_params, root):
    out, base = run_dir
    p = _params(default_params, root, 0)
    p["variants"]["Sp-Df-f-end"]["adapt_steps_fraction"] = 2.0
    p = validate(p)
    assert adaptation_iterations(p, "Sp-Df-f-end") == 0
    assert adapt_deepf(p, "Sp-Df-f-end", 0, out, base, progress=False) is None and not (out / "adapt").exists()


def test_adapt_steps_fraction_belongs_to_end_to_end_variants(default_params):
    from deepfepe.config import ConfigError

    p = copy.deepcopy(default_params)
    p["variants"]["Sp-Df-f"]["adapt_steps_fraction"] = 2.0
    with pytest.raises(ConfigError, match=r"variants\.Sp-Df-f\.adapt_steps_fraction: .*not end-to-end"):
        validate(p)


def _summary(start_score: float | None) -> dict:
    start = None if start_score is None else {"step": 0.0, "score": start_score, "rot_median": 0.3, "trans_median": 3.0}
    return {"best_step": 6, "published_step": 6, "steps": 6, "skipped_steps": 0, "start": start,
            "best": {"step": 6.0, "score": 0.4}, "published": {"step": 6.0, "score": 0.4}}


def _adapted(score: float) -> dict:
    return {"best_step": 4, "published_step": 4, "steps": 4, "skipped_steps": 0, "best": {"step": 4.0, "score": score},
            "published": {"step": 4.0, "score": score}}


@pytest.mark.parametrize("rule, start_score, adapted_score, published", [
    ("better", 0.6, 0.5, "start"), ("better", 0.5, 0.5, "start"), ("better", 0.4, 0.5, "adapted"), ("better", None, 0.1, "adapted"),
    ("last", 0.6, 0.5, "adapted"), ("last", 0.9, 0.1, "adapted")])
def test_the_publish_rule_keeps_the_adapted_networks_or_the_start(run_dir, default_params, tmp_path, rule, start_score, adapted_score,
                                                                  published):
    """choose_publication: with `better` the adapted networks stay only when their published
    step's validation score beats the start's (ties keep the start, as for every fine-tuning
    step), with `last` always; publishing the start puts the two starting files in place and
    reports it as step 0, as blockers.py reads it."""
    out, base = run_dir
    init = tmp_path / "init_deepf.pt"
    torch.manual_seed(1)
    save_checkpoint(init, make_model({"model": default_params["pe"]["model"]}), None, TrainState(), "y")
    before = {n: (out / n).read_bytes() for n in ("superpoint.pt", "deepf.pt")}
    got = choose_publication(_summary(start_score), _adapted(adapted_score), out, base, init, rule)
    assert got["published"] == published
    assert got["adapt"]["published"]["score"] == adapted_score
    if published == "start":
        assert (out / "superpoint.pt").read_bytes() == base.read_bytes() and (out / "deepf.pt").read_bytes() == init.read_bytes()
        assert got["published_step"] == got["best_step"] == 0 and got["best"]["score"] == start_score
    else:
        assert {n: (out / n).read_bytes() for n in before} == before
        assert got["published_step"] == 6 and got["best"]["score"] == 0.4


def test_without_adaptation_the_image_steps_publish(run_dir, tmp_path):
    out, base = run_dir
    before = (out / "deepf.pt").read_bytes()
    got = choose_publication(_summary(0.9), None, out, base, tmp_path / "absent.pt", "better")
    assert got["published"] == "image steps" and got["adapt"] is None and got["published_step"] == 6
    assert (out / "deepf.pt").read_bytes() == before
    with pytest.raises(ValueError, match="e2e.adapt.publish"):
        choose_publication(_summary(0.9), None, out, base, tmp_path / "absent.pt", "best")


@pytest.mark.parametrize("key, value", [("publish", "best"), ("iterations", -1), ("publish", 1)])
def test_a_bad_adapt_setting_is_rejected_naming_its_key(default_params, key, value):
    from deepfepe.config import ConfigError

    p = copy.deepcopy(default_params)
    p["e2e"]["adapt"][key] = value
    with pytest.raises(ConfigError, match=f"e2e.adapt.{key}"):
        validate(p)
