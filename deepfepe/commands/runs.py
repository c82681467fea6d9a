"""`deepfepe runs`: list the latest finished MLflow run per job (stage, variant, domain, sequence/split)."""
from __future__ import annotations

import argparse
import json


SUMMARY = "list the latest finished MLflow run per job (stage, variant, domain, sequence/split)"
DESCRIPTION = ("Reads: the MLflow store (MLFLOW_TRACKING_URI or sqlite:///<repo>/mlflow.db).\n"
               "Prints: one line per run (or JSON).")
USER_TOOL = True  # run by hand; every other command is a pipeline stage
NEEDS_TORCH = False  # runs no network: torch stays unimported (~2 s per job)


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--stage", default=None, help="only this stage (e.g. evaluate)")
    sp.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> None:
    from deepfepe.tracking import latest_runs, tracking_uri

    runs = latest_runs(args.stage)
    if args.json:
        print(json.dumps(runs, indent=2, default=str))
        return
    if not runs:
        print(f"no finished runs in {tracking_uri()}")
        return
    print(f"latest finished run per job in {tracking_uri()}")
    print(f"{'profile':8} {'stage':16} {'variant':12} {'domain':13} {'seq/split':9} run_id                            headline")
    for r in runs:
        m = r["metrics"]
        head = ", ".join(f"{k[len('headline.'):]}={m[k]:.3f}" for k in sorted(m) if k.startswith("headline.") and ("median" in k or "inlier" in k))
        print(f"{r['profile']:8} {r['stage']:16} {r['variant']:12} {r['domain']:13} {r['seq'] or r['split']:9} {r['run_id']}  {head}")
