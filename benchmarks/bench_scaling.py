"""Print how the pipeline's wall time grows with the amount of data: the ci profile with every
split's frame count multiplied by 1, 2 and 4, each run from clean in a temporary copy.

    python benchmarks/bench_scaling.py [--factors 1 2 4] [--cores 2] [--target reports/tables.tex ...]

Per run: the wall time of `snakemake -c<cores> <targets>`, and per stage the summed job time from
Snakemake's benchmark files. Data-bound stages (render, cache, ha_labels, evaluate) should grow
linearly with the factor; training stages run a fixed number of steps and stay flat. With
``--target`` a part of the DAG is timed (e.g. the classical evaluations, minutes instead of hours
at 4x).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd
import yaml

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from deepfepe.config import load_params  # noqa: E402
from deepfepe.report.benchmarks import job_table, stage_table  # noqa: E402

PROJECT_FILES = ("Snakefile", "params.yaml", "workflow")


def overlay(factor: int) -> dict:
    """Every rendered split of the ci profile with ``factor`` times its frames."""
    p = load_params([REPO / "params.yaml", REPO / "workflow/params/ci.yaml"])
    doms = {}
    for name, d in p["domains"].items():
        if d["source"] == "render":
            doms[name] = {"render": {"frames": {s: int(n) * factor for s, n in d["render"]["frames"].items()}}}
    return {"domains": doms}


def run(factor: int, cores: int, targets: list[str]) -> tuple[float, pd.DataFrame]:
    with tempfile.TemporaryDirectory(prefix=f"scaling{factor}x-") as tmp:
        work = Path(tmp)
        for name in PROJECT_FILES:
            src = REPO / name
            (shutil.copytree if src.is_dir() else shutil.copy2)(src, work / name)
        (work / "scale.yaml").write_text(yaml.safe_dump(overlay(factor)))
        cmd = [sys.executable, "-m", "snakemake", f"-c{cores}", *targets, "--configfile", "workflow/params/ci.yaml", "scale.yaml"]
        # The stage commands (`deepfepe ...`) are found beside this interpreter, activated or not.
        env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}",
                   DVC_NO_ANALYTICS="1", MLFLOW_DISABLE_TELEMETRY="true")
        env.pop("MLFLOW_TRACKING_URI", None)
        env.pop("DEEPFEPE_ROOT", None)
        t0 = time.perf_counter()
        r = subprocess.run(cmd, cwd=work, capture_output=True, text=True, env=env)
        wall = time.perf_counter() - t0
        if r.returncode != 0:
            logs = "".join(f"\n--- {q.relative_to(work)}\n{q.read_text()[-800:]}" for q in (work / "data/ci/logs").rglob("*.log")
                           if "rror" in q.read_text())
            raise SystemExit(f"{factor}x failed:\n{r.stderr[-2000:]}{logs}")
        return wall, stage_table(job_table(work / "data/ci/benchmarks"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--factors", type=int, nargs="+", default=[1, 2, 4])
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--target", nargs="+", default=["reports/tables.tex"])
    args = ap.parse_args()
    walls, stages = {}, {}
    for f in args.factors:
        walls[f], table = run(f, args.cores, args.target)
        stages[f] = table["wall_total_s"]
        print(f"{f}x frames: {walls[f]:.0f} s wall", flush=True)
    df = pd.DataFrame(stages).fillna(0.0)
    base = args.factors[0]
    for f in args.factors[1:]:
        df[f"{f}x/{base}x"] = df[f] / df[base].where(df[base] > 0)
    df.columns = [f"{c}x job s" if isinstance(c, int) else c for c in df.columns]
    print(df.round(2).to_string())
    print("wall: " + ", ".join(f"{f}x {walls[f]:.0f} s ({walls[f] / walls[base]:.2f} of {base}x)" for f in args.factors))


if __name__ == "__main__":
    main()
