"""`deepfepe benchmarks-report`: per-rule time and memory from Snakemake's benchmark files."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import load_params
from deepfepe.errors import UserError

SUMMARY = "per-rule time and memory from Snakemake's benchmark files"
DESCRIPTION = ("Reads: data/<profile>/benchmarks/**.tsv. Writes: --out (markdown; Snakemake writes it after every run).")
NEEDS_TORCH = False  # runs no network: torch stays unimported (~2 s per job)


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--out", default="reports/benchmarks.md")


def run(args: argparse.Namespace) -> None:
    from deepfepe.io import write_text
    from deepfepe.report.benchmarks import benchmarks_markdown

    from deepfepe.paths import data_dir

    p = load_params(args)
    bench = Path(data_dir(p)) / "benchmarks"
    try:
        write_text(args.out, benchmarks_markdown(p, bench, Path(args.out).with_name("micro-benchmarks.md")))
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {args.out}")
