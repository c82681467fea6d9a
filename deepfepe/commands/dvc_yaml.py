"""`deepfepe dvc-yaml`: generate dvc.yaml from the Snakefile (one DVC stage per Snakemake job)."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.errors import UserError

SUMMARY = "generate dvc.yaml from the Snakefile (one DVC stage per Snakemake job)"
DESCRIPTION = ("Reads: the Snakefile's DAG (snakemake --detailed-summary) under --configfile, deepfepe/stages.py.\n"
               "Writes: --out (default dvc.yaml); with --check, only verifies it is up to date.")
USER_TOOL = True  # run by hand; every other command is a pipeline stage
NEEDS_TORCH = False  # runs no network: torch stays unimported (~2 s per job)


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--out", default="dvc.yaml")
    sp.add_argument("--check", action="store_true")


def run(args: argparse.Namespace) -> None:
    from deepfepe.dvc_yaml import build
    from deepfepe.io import write_text

    text = build(args.configfile)
    if args.check:
        current = Path(args.out).read_text() if Path(args.out).is_file() else ""
        if current != text:
            raise UserError(f"{args.out} is out of date with the Snakefile; regenerate it with `deepfepe dvc-yaml`")
        print(f"{args.out} is up to date")
        return
    write_text(args.out, text)
    print(f"wrote {args.out}")
