"""`deepfepe mlflow-init`: create the MLflow store and the 'deepfepe' experiment (once, before parallel jobs)."""
from __future__ import annotations

import argparse


SUMMARY = "create the MLflow store and the 'deepfepe' experiment (once, before parallel jobs)"
DESCRIPTION = ("Reads: MLFLOW_TRACKING_URI if set, else uses sqlite:///<repo>/mlflow.db.\n"
               "Writes: the store (if new) and --out (JSON: tracking URI and experiment id).")
NEEDS_TORCH = False  # runs no network: torch stays unimported (~2 s per job)


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.io import write_json
    from deepfepe.tracking import EXPERIMENT, init_store, store_description, tracking_uri

    exp_id = init_store()
    # Every stage depends on this file: no absolute path in it, so clones elsewhere hash the same.
    write_json(args.out, {"store": store_description(), "experiment": EXPERIMENT, "experiment_id": exp_id})
    print(f"MLflow store {tracking_uri()}, experiment {EXPERIMENT!r} ({exp_id})")
