"""Run every micro-benchmark and record what they print in reports/micro-benchmarks.md, which
reports/benchmarks.md (written after each pipeline run) includes.

    python benchmarks/run_all.py [--configfile params.yaml ...] [--threads 1] [--scaling]

Run it after the pipeline (the benchmarks read its rendered frames, caches and checkpoints).
--scaling adds bench_scaling.py on the classical part of the ci DAG (render -> SIFT cache ->
RANSAC / MAGSAC evaluation) at 1x, 2x and 4x the frames.
"""
from __future__ import annotations

import argparse
import datetime as dt
import os
import platform
import subprocess
import sys
from pathlib import Path

import torch

REPO = Path(__file__).resolve().parents[1]
OUT = REPO / "reports/micro-benchmarks.md"
SCALING_TARGETS = [f"data/ci/eval/{v}/{d}/seed0/metrics.json" for v in ("Si-Ran", "Si-MAGSAC") for d in ("synth-kitti", "synth-apollo")]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scaling", action="store_true")
    args = ap.parse_args()
    common = ["--configfile", *args.configfile, "--threads", str(args.threads)]
    runs = [("render", ["bench_render.py", "--configfile", *args.configfile]),
            ("feature extraction and FE training", ["bench_features.py", *common]),
            ("DeepF: cache reading, training, inference", ["bench_pe.py", *common]),
            ("end-to-end training step", ["bench_e2e.py", *common]),
            ("image pair to pose: Si-MAGSAC vs Sp-Df-fp-end", ["bench_inference.py", *common])]
    if args.scaling:
        runs.append(("scaling with the number of frames (ci profile, classical part of the DAG)",
                     ["bench_scaling.py", "--target", *SCALING_TARGETS]))
    lines = ["## Micro-benchmarks", "",
             f"Measured {dt.date.today().isoformat()} on {platform.node()} ({os.cpu_count()} CPUs, {platform.processor() or platform.machine()}), "
             f"torch {torch.__version__}, {args.threads} thread(s), parameters {' + '.join(args.configfile)}; "
             "printed by `python benchmarks/run_all.py`.", ""]
    for title, cmd in runs:
        print(f"== {title}", flush=True)
        r = subprocess.run([sys.executable, str(REPO / "benchmarks" / cmd[0]), *cmd[1:]], cwd=REPO, capture_output=True, text=True)
        text = r.stdout.strip() if r.returncode == 0 else f"failed ({r.returncode}):\n{r.stderr.strip()[-1500:]}"
        print(text, flush=True)
        lines += [f"### {title}", "", "```", text, "```", ""]
    tmp = OUT.with_name(f".{OUT.name}.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, OUT)
    subprocess.run([sys.executable, "-m", "deepfepe.cli", "benchmarks-report", "--configfile", *args.configfile,
                    "--out", "reports/benchmarks.md"], cwd=REPO, check=True)
    print(f"wrote {OUT.relative_to(REPO)} (included in reports/benchmarks.md)")


if __name__ == "__main__":
    main()
