"""An end-to-end variant that published its start copies its init's evaluation and diagnosis
(deepfepe.evaluate.reuse): only when the cache bytes and the DeepF weights are identical, and then
with exactly what computing would have written."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from deepfepe.checkpoint_files import TrainState, save_checkpoint
from deepfepe.config import load_params
from deepfepe.evaluate.reuse import identical_inputs, same_file, same_weights
from deepfepe.features.cache import CacheWriter, PairRecord
from deepfepe.pose.deepf import make_model
from tests.conftest import run_cli
from tests.pose import synthetic_two_view as S

# The CLI sets the process's thread counts (deepfepe.cli.main): restore them for the tests after.
pytestmark = pytest.mark.usefixtures("keep_thread_settings")

REPO = Path(__file__).resolve().parents[2]
PARAMS = str(REPO / "params.yaml")
N_MAX = 200


def write_cache(path: Path, seed: int) -> None:
    scenes = [S.make_scene(seed + i, n=150, noise_px=0.2, outlier_frac=0.3) for i in range(6)]
    with CacheWriter(path, len(scenes), N_MAX, {"features": "superpoint", "feature_params": {}, "domain": "synth-kitti", "split": "test"}) as w:
        for i, sc in enumerate(scenes):
            p1 = np.zeros((N_MAX, 2), np.float32)
            p2 = np.zeros((N_MAX, 2), np.float32)
            p1[:150], p2[:150] = sc.x1, sc.x2
            valid = np.arange(N_MAX) < 150
            w.add(PairRecord(p1, p2, valid * 0.5, valid, 150, sc.K1, sc.K2, sc.R, sc.t, "09", i, i + 1, (128, 416)))


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("reuse")
    params = load_params([PARAMS])
    write_cache(d / "base.h5", 500)
    shutil.copyfile(d / "base.h5", d / "copy.h5")  # what the e2e_cache stage writes for a published start
    write_cache(d / "other.h5", 600)
    torch.manual_seed(0)
    net = make_model(params["pe"])
    save_checkpoint(d / "init.pt", net, None, TrainState(step=600), "pe-train")
    # The end-to-end export of the same weights: another file (other step, hash), the same tensors.
    save_checkpoint(d / "start.pt", net, None, TrainState(step=0), "e2e")
    with torch.no_grad():
        next(net.parameters()).add_(1e-3)
    save_checkpoint(d / "moved.pt", net, None, TrainState(step=50), "e2e")
    return {"dir": d, "base": d / "base.h5", "copy": d / "copy.h5", "other": d / "other.h5",
            "init": d / "init.pt", "start": d / "start.pt", "moved": d / "moved.pt"}


def test_identity_checks_compare_content_not_names(files):
    assert same_file(files["base"], files["copy"]) and not same_file(files["base"], files["other"])
    assert same_weights(files["init"], files["start"]) and not same_weights(files["init"], files["moved"])
    assert identical_inputs(files["copy"], files["start"], files["base"], files["init"])
    assert not identical_inputs(files["copy"], files["moved"], files["base"], files["init"])
    assert not identical_inputs(files["other"], files["start"], files["base"], files["init"])


def _evaluate(out: Path, variant: str, cache: Path, model: Path, capsys, reuse: dict[str, Path] | None = None) -> tuple[int, str, str]:
    args = ["evaluate", "--configfile", PARAMS, "--variant", variant, "--seed", "0", "--domain", "synth-kitti", "--cache", str(cache),
            "--model", str(model), "--pairs", str(out / "pairs.csv"), "--metrics", str(out / "metrics.json"), "--quiet"]
    for k, v in (reuse or {}).items():
        args += [f"--reuse-{k}", str(v)]
    return run_cli(args, capsys)


def _diagnose(out: Path, variant: str, cache: Path, model: Path, capsys, reuse: dict[str, Path] | None = None) -> tuple[int, str, str]:
    args = ["diagnose", "--configfile", PARAMS, "--variant", variant, "--seed", "0", "--domain", "synth-kitti", "--cache", str(cache),
            "--model", str(model), "--out", str(out / "diagnose.json"), "--quiet"]
    for k, v in (reuse or {}).items():
        args += [f"--reuse-{k}", str(v)]
    return run_cli(args, capsys)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    mp.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path_factory.mktemp('store') / 'mlflow.db'}")
    yield
    mp.undo()


def _load(out: Path) -> tuple[bytes, dict, dict]:
    return (out / "pairs.csv").read_bytes(), json.loads((out / "metrics.json").read_text()), json.loads((out / "diagnose.json").read_text())


def _run_both(out: Path, variant: str, cache: Path, model: Path, capsys, reuse: dict[str, Path] | None) -> str:
    out.mkdir()
    ev = None if reuse is None else {"pairs": reuse["dir"] / "pairs.csv", "metrics": reuse["dir"] / "metrics.json",
                                     "cache": reuse["cache"], "model": reuse["model"]}
    code, stdout, err = _evaluate(out, variant, cache, model, capsys, ev)
    assert code == 0, err
    dg = None if reuse is None else {"diagnosis": reuse["dir"] / "diagnose.json", "cache": reuse["cache"], "model": reuse["model"]}
    code, stdout2, err = _diagnose(out, variant, cache, model, capsys, dg)
    assert code == 0, err
    return stdout + stdout2


def test_a_published_start_copies_exactly_what_computing_writes_and_a_moved_model_computes(files, store, capsys):
    d = files["dir"]
    _run_both(d / "init", "Sp-Df-f", files["base"], files["init"], capsys, None)
    src = {"dir": d / "init", "cache": files["base"], "model": files["init"]}
    # The reference: the end-to-end variant computed from scratch on its copied cache and exported start.
    _run_both(d / "computed", "Sp-Df-fp-end", files["copy"], files["start"], capsys, None)
    said = _run_both(d / "reused", "Sp-Df-fp-end", files["copy"], files["start"], capsys, src)
    assert said.count("copied") == 2
    pairs_c, metrics_c, diag_c = _load(d / "computed")
    pairs_r, metrics_r, diag_r = _load(d / "reused")
    assert pairs_r == pairs_c and metrics_r == metrics_c and diag_r == diag_c
    assert metrics_r["variant"] == "Sp-Df-fp-end" and metrics_r["cache"] == str(files["copy"])
    # Fine-tuned weights: computed, and not the init's numbers.
    said = _run_both(d / "moved", "Sp-Df-fp-end", files["copy"], files["moved"], capsys, src)
    assert "copied" not in said
    pairs_m, metrics_m, _ = _load(d / "moved")
    pairs_i, _, _ = _load(d / "init")
    assert pairs_m != pairs_i and metrics_m["variant"] == "Sp-Df-fp-end"


def test_reuse_flags_go_together(files, store, tmp_path, capsys):
    code, _, err = _evaluate(tmp_path, "Sp-Df-fp-end", files["copy"], files["start"], capsys, {"cache": files["base"]})
    assert code == 2 and "--reuse-pairs" in err and "go together" in err, err
    assert not (tmp_path / "pairs.csv").exists()
    code, _, err = _diagnose(tmp_path, "Sp-Df-fp-end", files["copy"], files["start"], capsys, {"model": files["init"]})
    assert code == 2 and "--reuse-diagnosis" in err, err
    assert not (tmp_path / "diagnose.json").exists()


def test_fine_tuned_variants_reuse_the_init_that_scores_the_same_cache():
    from deepfepe.paths import reusable_source

    p = load_params([PARAMS])
    assert {v: reusable_source(p, v) for v in p["variants"]} == {
        "Si-Ran": None, "Si-MAGSAC": None, "Sp-Ran": None, "Si-Df-f": None, "Si-Df-p": None, "Si-Df-fp": "Si-Df-f",
        "Sp-Df-f": None, "Sp-Df-p": None, "Sp-Df-fp": "Sp-Df-f", "Sp-Df-f-end": "Sp-Df-f", "Sp-Df-p-end": "Sp-Df-p",
        "Sp-Df-fp-end": "Sp-Df-fp"}
    # An init that is itself end-to-end has its own cache, and one on other features another: no reuse.
    p["variants"]["Sp-Df-x-end"] = {**p["variants"]["Sp-Df-fp-end"], "init": "Sp-Df-f-end"}
    p["variants"]["Sp-Df-x"] = {**p["variants"]["Sp-Df-f"], "init": "Si-Df-f"}
    assert reusable_source(p, "Sp-Df-x-end") is None and reusable_source(p, "Sp-Df-x") is None
