"""`deepfepe tables`: write the paper's Tables II-VII from the metrics files."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import load_params, stage_run

SUMMARY = "write the paper's Tables II-VII from the metrics files"
DESCRIPTION = ("Reads: data/<profile>/eval/**/{metrics,vo}.json and correspondence metrics of the listed variants.\n"
               "Writes: --out (LaTeX, default reports/tables.tex) and --metrics (reports/metrics.json).")
NEEDS_TORCH = False  # runs no network: torch stays unimported (~2 s per job)


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--out", default="reports/tables.tex")
    sp.add_argument("--metrics", default="reports/metrics.json")
    sp.add_argument("--pdf", default="reports/tables.pdf", help="also compile this PDF when a LaTeX engine is installed ('' to skip)")


def run(args: argparse.Namespace) -> None:
    from deepfepe.io import write_json, write_text
    from deepfepe.report.tables import collect, headline_metrics, render_tables

    p = load_params(args)
    with stage_run(p, "tables", "all", "all") as tracked:
        pose, vo, corr = collect(p)
        write_text(args.out, render_tables(p, pose, vo, corr))
        write_json(args.metrics, headline_metrics(p, pose, vo, corr))
        tracked.log_artifact(args.out)
        tracked.log_artifact(args.metrics)
    print(f"wrote {args.out} and {args.metrics}")
    if args.pdf:
        from deepfepe.report.latex import build_pdf

        print(build_pdf(args.out, args.pdf))  # optional: needs a LaTeX engine; never fails the stage
