"""The whole pipeline on the `ci` profile, run by Snakemake in a temporary copy of the project."""
from __future__ import annotations

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.slow

PROJECT_FILES = ("Snakefile", "params.yaml", "workflow")


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{env.get('PATH', '')}"
    env.update(DVC_NO_ANALYTICS="1", MLFLOW_DISABLE_TELEMETRY="true")
    return env


def _copy_project(dst: Path) -> Path:
    for name in PROJECT_FILES:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, symlinks=False)
        else:
            shutil.copy2(src, dst / name)
    return dst


def _snakemake(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, "-m", "snakemake", "-c2", *args]
    return subprocess.run(cmd, cwd=cwd, env=_env(), capture_output=True, text=True, timeout=1500)


@pytest.fixture(scope="module")
def ci_run(tmp_path_factory) -> Path:
    work = _copy_project(tmp_path_factory.mktemp("pipeline"))
    r = _snakemake(work, "reports/tables.tex", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    return work


def _numbers(row: str) -> list[float]:
    cells = row.split("&")[1:]
    return [float(re.sub(r"\\textbf\{|\}|\\\\.*", "", c).strip()) for c in cells]


def test_tables_have_the_baseline_rows(ci_run):
    tex = (ci_run / "reports/tables.tex").read_text()
    assert tex.count(r"\begin{table}") == 6
    assert tex.count("Base(Si-Ran) &") == 3 and tex.count("Base(Si-MAGSAC) &") == 3  # Tables III, V, VI
    assert re.search(r"^Si-Ran & ", tex, re.M)  # Table VII (SIFT correspondences)
    assert tex.count("no variant of this table is defined") == 2  # Tables II and IV: no learned model yet
    assert "profile \\texttt{ci}" in tex and "rendered synth-kitti" in tex and "rendered synth-apollo" in tex
    for line in tex.splitlines():
        if line.startswith(("Base(", "Si-Ran &")):
            vals = _numbers(line)
            assert vals and all(math.isfinite(v) for v in vals), line


def test_metrics_are_finite_and_si_magsac_is_accurate(ci_run):
    m = json.loads((ci_run / "reports/metrics.json").read_text())
    for v in ("Si-Ran", "Si-MAGSAC"):
        for d in ("synth-kitti", "synth-apollo"):
            h = m[v][d]
            assert h["n_pairs"] > 20 and all(math.isfinite(x) for x in h.values())
            assert 0.0 <= h["rot_inlier_0.1"] <= 1.0
        for seq, vo in m[v]["vo"].items():
            assert math.isfinite(vo["t_err_percent"]) and vo["t_err_percent"] > 0
    # Data, ground truth and evaluation agree: a wrong pose, intrinsics or frame convention
    # would give errors of degrees to tens of degrees.
    k = m["Si-MAGSAC"]["synth-kitti"]
    assert k["rot_median"] < 0.2, k
    assert k["trans_median"] < 3.0, k
    c = m["correspondences"]["sift"]["inlier_ratio"]
    assert c["0.2"] < c["0.5"] < c["1"] < c["2"] <= 1.0 and c["2"] > 0.5


def test_rules_keep_logs_and_benchmarks_and_rerun_nothing(ci_run):
    assert list((ci_run / "data/ci/logs").rglob("*.log"))
    bench = list((ci_run / "data/ci/benchmarks").rglob("*.tsv"))
    assert len(bench) >= 6
    r = _snakemake(ci_run, "-n", "reports/tables.tex", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0 and "Nothing to be done" in (r.stdout + r.stderr)


def test_bad_parameter_stops_before_any_job(tmp_path):
    work = _copy_project(tmp_path)
    (work / "bad.yaml").write_text("profile: bad\nestimators:\n  ransac:\n    threshold_px: 1e-4\n")
    r = _snakemake(work, "reports/tables.tex", "--configfile", "workflow/params/ci.yaml", "bad.yaml")
    assert r.returncode != 0
    out = r.stdout + r.stderr
    assert "estimators.ransac.threshold_px" in out and "1.0e-4" in out
    assert not (work / "data").exists() and not (work / "reports").exists()
