"""dvc.yaml is generated from the Snakefile: regenerating reproduces it, and it names the same
jobs, inputs and outputs as Snakemake's own dry run."""
from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from deepfepe.config import load_params

from deepfepe.dvc_yaml import build, configfiles_of, generated_for
from deepfepe.stages import STAGES, stage_keys
from tests.conftest import REPO

def _dry_run_jobs(cwd: Path, *args: str) -> dict[tuple[str, frozenset], set[str]]:
    """{(rule, outputs): inputs} parsed from `snakemake -n --forceall` (an independent reading)."""
    env = {k: v for k, v in os.environ.items() if k != "DEEPFEPE_FROM_DVC"}
    env["DEEPFEPE_FROM_DVC"] = "1"
    r = subprocess.run([sys.executable, "-m", "snakemake", "-n", "--forceall", "-c1", *args], cwd=cwd, capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    jobs = {}
    for block in re.split(r"\n(?=(?:local)?rule \w+:)", r.stdout + r.stderr):
        m = re.match(r"(?:local)?rule (\w+):", block)
        if not m or m.group(1) == "all":
            continue
        field = lambda name: set(filter(None, (re.search(rf"^\s+{name}: (.*)$", block, re.M) or [None, ""])[1].split(", ")))
        jobs[(m.group(1), frozenset(field("output")))] = field("input")
    return jobs


def _dvc_jobs(text: str) -> dict[tuple[str, frozenset], set[str]]:
    out = {}
    for name, st in yaml.safe_load(text)["stages"].items():
        rule = re.search(r"--allowed-rules (\w+)", st["cmd"]).group(1)
        outs = set()
        for kind in ("outs", "metrics", "plots"):
            outs |= {next(iter(o)) if isinstance(o, dict) else o for o in st.get(kind, [])}
        deps = {d for d in st["deps"] if not d.startswith("workflow/rules/")}
        out[(rule, frozenset(outs))] = deps
        assert st["cmd"].endswith("-- " + " ".join(sorted(outs, key=st["cmd"].index)))
    return out


def test_committed_dvc_yaml_is_what_the_generator_writes():
    assert (REPO / "dvc.yaml").read_text() == build(["params.yaml"], REPO)
    assert generated_for(REPO / "dvc.yaml") == ["params.yaml"]


def test_dvc_yaml_names_the_same_jobs_inputs_and_outputs_as_snakemake():
    dvc = _dvc_jobs((REPO / "dvc.yaml").read_text())
    smk = _dry_run_jobs(REPO)
    assert dvc == smk
    rules = {r for r, _ in dvc}
    assert rules == {"mlflow_init", "render", "cache", "correspondences", "evaluate", "vo", "figures", "tables",
                     "shapes", "magicpoint", "ha_labels", "superpoint", "keypoint_figure", "pe_train",
                     "e2e_train", "e2e_cache", "diagnose", "e2e_correspondences", "summary", "paper_figures", "keypoint_distribution"}


def test_ci_profile_dvc_yaml_tracks_overlay_params():
    text = build(["params.yaml", "workflow/params/ci.yaml"], REPO)
    assert configfiles_of(text) == ["params.yaml", "workflow/params/ci.yaml"]
    st = yaml.safe_load(text)["stages"]
    render = st["render_synth-kitti_09"]
    # The overlay sets test frames and splits; a test sequence reads its own split's of both.
    assert {"workflow/params/ci.yaml": ["domains.synth-kitti.render.frames.test", "domains.synth-kitti.splits.test"]} in render["params"]
    assert "domains.synth-kitti.render.image_size" in render["params"][0]["params.yaml"]
    assert not any("frames.train" in k or "splits.val" in k for f in render["params"] for k in next(iter(f.values())))
    assert "--configfile workflow/params/ci.yaml" in render["cmd"]
    assert "data/ci/scenes/synth-kitti/poses/09.txt" in render["outs"]
    assert st["tables"]["metrics"] == [{"reports/metrics.json": {"cache": False}}]
    assert _dvc_jobs(text) == _dry_run_jobs(REPO, "--configfile", "workflow/params/ci.yaml")


@pytest.mark.parametrize("stage", sorted(STAGES))
def test_stage_keys_exist_in_params(stage, default_params):
    """Every key a stage declares is a real parameter (DVC and Snakemake would track nothing otherwise)."""
    from deepfepe.stages import lookup

    w = {"domain": "synth-kitti", "features": "sift", "split": "test", "variant": "Si-Ran", "seq": "09"}
    for key in stage_keys(default_params, stage, w):
        lookup(default_params, key)


def test_several_seeds_train_and_evaluate_each_deepf_variant_once_per_seed(tmp_path):
    """seeds [0, 2]: every pe_train / e2e_train / DeepF evaluation job exists for both seeds, each
    -fp (and end-to-end) run starts from its init variant's run of the same seed, and the classical
    variants and the feature-extraction chain run once."""
    (tmp_path / "seeds.yaml").write_text("seeds: [0, 2]\n")
    jobs = _dry_run_jobs(REPO, "--configfile", "workflow/params/ci.yaml", str(tmp_path / "seeds.yaml"))
    by_rule: dict[str, list[tuple[frozenset, set]]] = {}
    for (rule, outs), ins in jobs.items():
        by_rule.setdefault(rule, []).append((outs, ins))
    assert len(by_rule["pe_train"]) == 2 * 6 and len(by_rule["e2e_train"]) == 2 * 3
    assert len(by_rule["magicpoint"]) == 1 and len(by_rule["superpoint"]) == 1
    evaluated = sorted(o for outs, _ in by_rule["evaluate"] for o in outs if o.endswith("metrics.json"))
    assert "data/ci/eval/Si-Ran/synth-kitti/seed0/metrics.json" in evaluated
    assert not any("Si-Ran" in o and "seed2" in o for o in evaluated)
    assert "data/ci/eval/Sp-Df-fp-end/synth-apollo/seed2/metrics.json" in evaluated
    assert len(evaluated) == 2 * (3 + 2 * 9)  # two domains: 3 classical once, 9 deepf variants per seed
    (fp,) = [ins for outs, ins in by_rule["pe_train"] if "data/ci/pe/Si-Df-fp/seed2/best.pt" in outs]
    assert "data/ci/pe/Si-Df-f/seed2/best.pt" in fp and "data/ci/pe/Si-Df-f/seed0/best.pt" not in fp
    (end,) = [ins for outs, ins in by_rule["e2e_train"] if "data/ci/e2e/Sp-Df-fp-end/seed2/deepf.pt" in outs]
    assert "data/ci/pe/Sp-Df-fp/seed2/best.pt" in end
    (sp_fp,) = [ins for outs, ins in by_rule["pe_train"] if "data/ci/pe/Sp-Df-fp/seed2/best.pt" in outs]
    assert "data/ci/pe/Sp-Df-f/seed2/best.pt" in sp_fp
    (tables,) = [ins for _, ins in by_rule["tables"]]
    assert {"data/ci/eval/Si-Df-p/synth-kitti/seed0/metrics.json", "data/ci/eval/Si-Df-p/synth-kitti/seed2/metrics.json",
            "data/ci/e2e/Sp-Df-p-end/seed2/correspondences/synth-kitti.json"} <= tables


def test_plot_definitions_draw_stage_outputs_per_variant():
    """Top-level `plots:` for `dvc plots show / diff`: each reads a CSV some stage writes (as an
    uncached plot output), with one line per variant."""
    doc = yaml.safe_load((REPO / "dvc.yaml").read_text())
    params = load_params([REPO / "params.yaml"])
    written = {next(iter(o)) for st in doc["stages"].values() for o in st.get("plots", []) if isinstance(o, dict)}
    names = [next(iter(d)) for d in doc["plots"]]
    assert {f"cdf_{e}_{d}" for e in ("rotation", "translation") for d in params["evaluation"]["domains"]} <= set(names)
    assert {"training_loss_pe", "training_validation_pe", "training_loss_e2e", "training_validation_e2e"} <= set(names)
    for d in doc["plots"]:
        (name, spec), = d.items()
        (f, fields), = spec["y"].items()
        assert f in written, f"{name}: {f} is no stage's plot output"
        assert set(fields) <= set(params["variants"]) and fields, name
        if name.startswith("cdf_"):
            assert spec["x"] == "threshold_deg" and fields == list(params["variants"])
        else:
            assert spec["x"] == "step" and all(params["variants"][v]["pose"] == "deepf" for v in fields)
