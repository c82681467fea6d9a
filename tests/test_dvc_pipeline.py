"""DVC on the `ci` profile in a temporary git clone: reruns exactly what changed, and works on the
same checkout as Snakemake without either redoing the other's finished work."""
from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.pipeline import git_env

pytestmark = pytest.mark.slow
CI = ["--configfile", "workflow/params/ci.yaml"]


def sh(cwd: Path, *cmd: str, check: bool = True) -> str:
    r = subprocess.run(list(cmd), cwd=cwd, env=git_env(), capture_output=True, text=True, timeout=1200)
    if check and r.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}")
    return r.stdout + r.stderr


def ran_stages(out: str) -> set[str]:
    return set(re.findall(r"Running stage '([^']+)'", out))


def lock_hashes(work: Path) -> dict[str, dict[str, str]]:
    lock = yaml.safe_load((work / "dvc.lock").read_text())["stages"]
    return {name: {o["path"]: o.get("md5") for o in st.get("outs", [])} for name, st in lock.items()}


def edit(path: Path, old: str, new: str) -> None:
    text = path.read_text()
    assert text.count(old) == 1, old
    path.write_text(text.replace(old, new))


@pytest.fixture(scope="module")
def repo(ci_run, tmp_path_factory) -> Path:
    """A copy of the session's ci run: a git clone of the project with the ci profile's dvc.yaml,
    after one `snakemake -c2` from clean (jobs in parallel) whose `onsuccess` recorded every stage
    in dvc.lock. The tests below then drive DVC on it.

    (A `dvc repro` from clean runs the same jobs one Snakemake start per stage, 78 of them: the
    edits below exercise that path on subsets.)
    """
    work = tmp_path_factory.mktemp("dvcrepo") / "work"
    shutil.copytree(ci_run, work, symlinks=True)
    sh(work, "git", "add", "-A")
    sh(work, "git", "commit", "-q", "--allow-empty", "-m", "first run")
    return work


def test_snakemake_recorded_every_stage_in_dvc_lock(repo):
    stages = yaml.safe_load((repo / "dvc.yaml").read_text())["stages"]
    lock = lock_hashes(repo)
    assert set(lock) == set(stages) and len(stages) > 50
    assert all(all(h.values()) for h in lock.values()), "an output without its md5 in dvc.lock"
    assert "up to date" in sh(repo, "dvc", "status")


def test_the_memoised_commit_writes_what_plain_dvc_commit_writes(repo, tmp_path):
    # record_in_dvc commits through deepfepe.dvc_commit (each parameter file parsed once). On a
    # copy, plain `dvc commit` must leave the lock it recorded as it is, and both must write the
    # same bytes when a stage has to be recorded anew.
    work = tmp_path / "work"
    shutil.copytree(repo, work, symlinks=True)
    lock = work / "dvc.lock"
    recorded = lock.read_bytes()
    sh(work, sys.executable, "-m", "dvc", "commit", "--force", "--quiet")
    assert lock.read_bytes() == recorded
    edit(lock, "\n  mlflow_init:\n", "\n  mlflow_init_renamed:\n")
    edited = lock.read_bytes()
    sh(work, sys.executable, "-m", "dvc", "commit", "--force", "--quiet")
    plain = lock.read_bytes()
    lock.write_bytes(edited)
    sh(work, sys.executable, "-m", "deepfepe.dvc_commit", "--force", "--quiet")
    assert b"\n  mlflow_init:\n" in plain and lock.read_bytes() == plain


def test_second_repro_runs_nothing_and_snakemake_agrees(repo):
    out = sh(repo, "dvc", "repro")
    assert ran_stages(out) == set() and "up to date" in out
    out = sh(repo, sys.executable, "-m", "snakemake", "-n", "-c1", *CI)
    assert "Nothing to be done" in out
    assert json.loads((repo / "reports/metrics.json").read_text())["Si-MAGSAC"]["synth-kitti"]["n_pairs"] > 0


def test_dvc_plots_show_draws_the_cdfs_and_training_curves_as_data(repo):
    r = subprocess.run(["dvc", "plots", "show", "--json"], cwd=repo, env=git_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    shown = json.loads(r.stdout)
    for name in ("cdf_rotation_synth-kitti", "cdf_translation_synth-apollo", "training_loss_pe", "training_validation_e2e"):
        assert name in json.dumps(shown), name
    text = json.dumps(shown)
    assert "threshold_deg" in text and "Si-MAGSAC" in text and "Sp-Df-fp-end" in text


def _stage_rule(name: str, dvc_yaml: dict) -> str:
    return re.search(r"--allowed-rules (\w+)", dvc_yaml["stages"][name]["cmd"]).group(1)


@pytest.mark.parametrize("source, touched", [
    ("deepfepe/report/tables.py", {"tables", "summary"}),
    # VO reads the evaluations' per-pair files and runs no DeepF: it reruns through those inputs only.
    ("deepfepe/pose/deepf.py", {"pe_train", "e2e_train", "evaluate", "diagnose"}),
])
def test_a_code_edit_reruns_the_stages_that_run_it_in_both_tools(repo, source, touched):
    """An edit of one source file: `dvc status` names exactly the stages whose command runs it
    (deepfepe.code_deps), `snakemake -n` plans those jobs and what reads their outputs, and
    neither tool touches the rest (no rendering, no feature training for these two files)."""
    from deepfepe.code_deps import rule_sources

    f = repo / source
    before, stat = f.read_bytes(), f.stat()
    runs_it = {rule for rule, files in rule_sources(repo).items() if source in files}
    assert touched <= runs_it
    dvc_yaml = yaml.safe_load((repo / "dvc.yaml").read_text())
    try:
        f.write_bytes(before + b"\n# an edit\n")
        status = sh(repo, "dvc", "status")
        dvc_rules = {_stage_rule(n, dvc_yaml) for n in re.findall(r"^(\S+):$", status, flags=re.M) if n in dvc_yaml["stages"]}
        assert dvc_rules == runs_it, status[-3000:]
        assert source in status
        plan = sh(repo, sys.executable, "-m", "snakemake", "-n", "-c1", *CI)
        snake_rules = set(re.findall(r"^(?:local)?rule (\w+):", plan, flags=re.M)) - {"all"}
        assert runs_it <= snake_rules, plan[-3000:]
        untouched = {"render", "shapes", "magicpoint", "ha_labels", "superpoint", "mlflow_init"} - runs_it
        assert not snake_rules & untouched and not dvc_rules & untouched, (snake_rules, dvc_rules)
        if source.endswith("tables.py"):
            assert snake_rules == runs_it, "nothing but the tables and the summary read the tables' code"
        if source.endswith("deepf.py"):
            assert "vo" in snake_rules and "vo" not in runs_it, "VO reruns because its inputs do, not for its code"
    finally:
        f.write_bytes(before)
        import os

        os.utime(f, ns=(stat.st_atime_ns, stat.st_mtime_ns))
    assert "up to date" in sh(repo, "dvc", "status")
    assert "Nothing to be done" in sh(repo, sys.executable, "-m", "snakemake", "-n", "-c1", *CI)


def test_evaluation_parameter_reruns_evaluation_only(repo):
    before = lock_hashes(repo)
    edit(repo / "params.yaml", "    threshold_px: 0.3\n", "    threshold_px: 0.45\n")
    diff = sh(repo, "dvc", "params", "diff")
    assert re.search(r"estimators\.magsac\.threshold_px\s+0\.3\s+0\.45", diff), diff
    out = sh(repo, "dvc", "repro")
    ran = ran_stages(out)
    assert {"evaluate_Si-MAGSAC_synth-kitti_0", "evaluate_Si-MAGSAC_synth-apollo_0", "tables"} <= ran
    # estimators.magsac is a `params` entry of the MAGSAC evaluations only (dvc.yaml); what reads
    # their outputs (pairs.csv, metrics.json) may rerun too: that variant's VO (vo_Si-MAGSAC_*
    # reads its pairs.csv), the figures, the paper figures (its vo.json), tables and summary.
    # Nothing else may: not the data, feature or training stages (render, cache, shapes,
    # magicpoint, ha_labels, superpoint, correspondences, mlflow_init, pe_train, e2e_train /
    # e2e_cache / e2e_correspondences), not the other variants' evaluations (RANSAC and every
    # DeepF one), their VO and diagnoses, nor the keypoint figures.
    may_rerun = ("evaluate_Si-MAGSAC_", "vo_Si-MAGSAC_", "figures_", "paper_figures", "tables", "summary")
    must_not = ("render", "cache", "shapes", "magicpoint", "ha_labels", "superpoint", "correspondences", "mlflow",
                "pe_train", "e2e_", "evaluate_Si-Ran", "evaluate_Sp-Ran", "evaluate_Si-Df", "evaluate_Sp-Df", "diagnose",
                "keypoint", "vo_")
    stages = yaml.safe_load((repo / "dvc.yaml").read_text())["stages"]
    # Every stage is classified (a new rule or variant must be sorted into one of the two lists).
    assert all(s.startswith(may_rerun + must_not) for s in stages), [s for s in stages if not s.startswith(may_rerun + must_not)]
    assert not any(s.startswith(must_not) and not s.startswith(may_rerun) for s in ran), ran
    after = lock_hashes(repo)
    for name in before:
        if name.startswith(("render", "cache")):
            assert after[name] == before[name], name
    assert after["evaluate_Si-MAGSAC_synth-kitti_0"] != before["evaluate_Si-MAGSAC_synth-kitti_0"]
    metrics = sh(repo, "dvc", "metrics", "show")
    assert "Si-MAGSAC" in metrics and "rot_median" in metrics
    sh(repo, "git", "add", "-A")
    sh(repo, "git", "commit", "-qm", "threshold")


def test_renderer_parameter_reruns_everything_downstream(repo):
    """The target domain's renderer: its test renders, both feature caches of it, its evaluations
    and figures rerun; the source domain (and with it the FE training chain) is untouched."""
    before = lock_hashes(repo)
    edit(repo / "params.yaml", "        noise_std: 3.0\n", "        noise_std: 4.0\n")
    out = sh(repo, "dvc", "repro")
    ran = ran_stages(out)
    expect = {"render_synth-apollo_00", "render_synth-apollo_01", "cache_sift_synth-apollo_test", "cache_superpoint_synth-apollo_test",
              "evaluate_Si-Ran_synth-apollo_0", "evaluate_Si-MAGSAC_synth-apollo_0", "evaluate_Sp-Ran_synth-apollo_0",
              "e2e_cache_Sp-Df-fp-end_0_synth-apollo_test", "evaluate_Sp-Df-fp-end_synth-apollo_0", "figures_synth-apollo", "tables"}
    assert expect <= ran, expect - ran
    assert not any("synth-kitti" in s or s.startswith(("magicpoint", "superpoint", "ha_labels", "shapes", "vo_", "pe_train", "e2e_train"))
                   for s in ran), ran
    after = lock_hashes(repo)
    assert after["render_synth-apollo_00"] != before["render_synth-apollo_00"]
    assert after["render_synth-kitti_09"] == before["render_synth-kitti_09"]
    assert after["superpoint"] == before["superpoint"]
    sh(repo, "git", "add", "-A")
    sh(repo, "git", "commit", "-qm", "noise")


def test_snakemake_then_dvc_redoes_nothing(repo):
    # A reporting parameter: Snakemake reruns the tables and the summary only.
    edit(repo / "params.yaml", "  bootstrap: {resamples: 1000, seed: 0}", "  bootstrap: {resamples: 500, seed: 0}")
    out = sh(repo, sys.executable, "-m", "snakemake", "-c2", *CI)
    assert "rule summary:" in out and "rule tables:" in out
    assert "rule evaluate:" not in out and "rule pe_train:" not in out and "rule e2e_train:" not in out
    assert "recorded" in out and "in dvc.lock" in out
    assert "up to date" in sh(repo, "dvc", "status")
    assert ran_stages(sh(repo, "dvc", "repro")) == set()
    assert "Nothing to be done" in sh(repo, sys.executable, "-m", "snakemake", "-n", "-c1", *CI)
    sh(repo, "git", "add", "-A")
    sh(repo, "git", "commit", "-qm", "bootstrap resamples")


def test_experiment_sweep_of_an_evaluation_parameter(repo):
    out = sh(repo, "dvc", "exp", "run", "-S", "estimators.magsac.threshold_px=0.6", "-n", "thr06")
    assert ran_stages(out) >= {"evaluate_Si-MAGSAC_synth-kitti_0", "tables"}
    shown = sh(repo, "dvc", "exp", "show", "--no-pager", "--md")
    assert "thr06" in shown and "0.6" in shown
