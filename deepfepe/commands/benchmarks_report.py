"""`deepfepe benchmarks-report`: per-rule time and memory from Snakemake's benchmark files."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import load_params
from deepfepe.errors import UserError

SUMMARY = "per-rule time and memory from Snakemake's benchmark files"
DESCRIPTION = ("Reads: data/<profile>/benchmarks/**.tsv. Writes: --out (markdown; Snakemake writes it after every run),\n"
               "with the host's one-thread float32 matrix-product rate measured now (about 3 s; --no-host-reading skips it)\n"
               "and the precision `fe.precision` runs SuperPoint in on this host.")
NEEDS_TORCH = False  # torch is imported only for the host reading


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--out", default="reports/benchmarks.md")
    sp.add_argument("--no-host-reading", action="store_true", help="leave the host's matrix-product rate out of the report")


def run(args: argparse.Namespace) -> None:
    from deepfepe.io import write_text
    from deepfepe.report.benchmarks import benchmarks_markdown

    from deepfepe.paths import data_dir

    p = load_params(args)
    bench = Path(data_dir(p)) / "benchmarks"
    host = fe_dtype = None
    if not args.no_host_reading and any(bench.rglob("*.tsv")):  # no reading for a report that cannot be written
        from deepfepe.checkpoint_files import device
        from deepfepe.precision import compute_dtype, dtype_name
        from deepfepe.report.host_speed import matmul_gflops

        host = matmul_gflops()
        fe_dtype = dtype_name(compute_dtype(p["fe"]["precision"], device()))
    try:
        write_text(args.out, benchmarks_markdown(p, bench, Path(args.out).with_name("micro-benchmarks.md"), host, fe_dtype))
    except FileNotFoundError as exc:
        raise UserError(str(exc)) from None
    print(f"wrote {args.out}")
