"""Print wall time, CPU time and peak memory of every pipeline job of a profile, grouped by stage.

    python benchmarks/stage_resources.py [--profile default] [--stages magicpoint ha_labels ...]

Reads the benchmark files Snakemake writes for each job (``data/<profile>/benchmarks/**.tsv``) of
the last run of each job, so run the pipeline first (the pipeline's own summary is
reports/benchmarks.md). Per stage: job count, total and longest wall time, total CPU time and the
largest peak RSS of any of its jobs.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

from deepfepe.report.benchmarks import job_table, span_s, stage_table


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="default")
    ap.add_argument("--stages", nargs="*", help="only these stages (benchmark sub-folder or file names)")
    args = ap.parse_args()
    bench = Path("data") / args.profile / "benchmarks"
    if not bench.is_dir():
        raise SystemExit(f"no benchmark files under {bench}: run `snakemake -c2 reports/tables.tex` for this profile first")
    jobs = job_table(bench)
    if args.stages:
        jobs = jobs[jobs["stage"].isin(args.stages)]
    table = stage_table(jobs)
    pd.set_option("display.width", 120)
    print(f"profile {args.profile}: {len(jobs)} jobs from {bench}; first start to last end {span_s(jobs):.0f} s")
    print(table.round(1).to_string())
    fe = table.loc[[s for s in ("shapes", "magicpoint", "ha_labels", "superpoint") if s in table.index]]
    if len(fe):
        print(f"feature-extraction stages (shapes + MagicPoint + HA + SuperPoint): {fe['wall_total_s'].sum():.0f} s of job time, "
              f"peak {fe['peak_rss_mb'].max():.0f} MB")


if __name__ == "__main__":
    main()
