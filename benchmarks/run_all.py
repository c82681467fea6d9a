"""Run every micro-benchmark and record what they print in reports/micro-benchmarks.md, which
reports/benchmarks.md (written after each pipeline run) includes.

    python benchmarks/run_all.py [--configfile params.yaml ...] [--threads 1] [--only NAME ...] [--scaling | --scaling-full]

Run it after the pipeline (the benchmarks read its rendered frames, caches and checkpoints).
--scaling adds bench_scaling.py on the classical part of the ci DAG (render -> SIFT cache ->
RANSAC / MAGSAC evaluation) at 1x, 2x and 4x the frames (minutes); --scaling-full runs the whole
ci DAG at each factor (about half an hour on 2 cores). --only runs the named benchmarks (render,
features, pe, e2e, inference, real-pair, scaling, scaling-full) and keeps the other sections already
recorded in the file.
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


def _sections(path: Path) -> dict[str, str]:
    """The ``### title`` sections already recorded in ``path`` (title -> its text), in order."""
    if not path.exists():
        return {}
    text = path.read_text()
    # A file written before sections carried their own date has one line for all of them.
    common = next((ln for ln in text.split("\n### ")[0].splitlines() if ln.startswith("Measured ")), None)
    out: dict[str, str] = {}
    for chunk in text.split("\n### ")[1:]:
        title, body = chunk.split("\n", 1)
        if common and not body.lstrip().startswith("Measured "):
            body = f"\n{common}\n" + body
        out[title.strip()] = f"### {title.strip()}\n{body.rstrip()}\n"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--scaling", action="store_true")
    ap.add_argument("--scaling-full", action="store_true")
    ap.add_argument("--only", nargs="+", choices=["render", "features", "pe", "e2e", "inference", "real-pair", "scaling", "scaling-full"])
    args = ap.parse_args()
    common = ["--configfile", *args.configfile, "--threads", str(args.threads)]
    runs = {"render": ("render", ["bench_render.py", "--configfile", *args.configfile]),
            "features": ("feature extraction and FE training", ["bench_features.py", *common]),
            "pe": ("DeepF: cache reading, training, inference", ["bench_pe.py", *common]),
            "e2e": ("end-to-end training step", ["bench_e2e.py", *common]),
            "inference": ("image pair to pose: Si-MAGSAC vs Sp-Df-fp-end", ["bench_inference.py", *common]),
            "real-pair": ("every variant on a real calibrated photograph pair (sideways stereo)", ["bench_real_pair.py", *common]),
            "scaling": ("scaling with the number of frames (ci profile, classical part of the DAG)",
                        ["bench_scaling.py", "--target", *SCALING_TARGETS]),
            "scaling-full": ("scaling with the number of frames (ci profile, whole DAG)", ["bench_scaling.py"])}
    chosen = args.only or ["render", "features", "pe", "e2e", "inference", "real-pair"] + ["scaling"] * args.scaling + ["scaling-full"] * args.scaling_full
    sections = _sections(OUT) if args.only else {}
    header = (f"on {platform.node()} ({os.cpu_count()} CPUs, {platform.processor() or platform.machine()}), "
              f"torch {torch.__version__}, {args.threads} thread(s), parameters {' + '.join(args.configfile)}")
    for key in chosen:
        title, cmd = runs[key]
        print(f"== {title}", flush=True)
        r = subprocess.run([sys.executable, str(REPO / "benchmarks" / cmd[0]), *cmd[1:]], cwd=REPO, capture_output=True, text=True)
        text = r.stdout.strip() if r.returncode == 0 else f"failed ({r.returncode}):\n{r.stderr.strip()[-1500:]}"
        print(text, flush=True)
        sections[title] = "\n".join([f"### {title}", "", f"Measured {dt.date.today().isoformat()} {header}.", "", "```", text, "```", ""])
    lines = ["## Micro-benchmarks", "", "Printed by `python benchmarks/run_all.py`; each section says when and where it was measured.", "",
             *sections.values()]
    tmp = OUT.with_name(f".{OUT.name}.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, OUT)
    subprocess.run([sys.executable, "-m", "deepfepe.cli", "benchmarks-report", "--configfile", *args.configfile,
                    "--out", "reports/benchmarks.md"], cwd=REPO, check=True)
    print(f"wrote {OUT.relative_to(REPO)} (included in reports/benchmarks.md)")


if __name__ == "__main__":
    main()
