"""Print wall time, CPU time and peak memory of every pipeline job of a profile, grouped by stage.

    python benchmarks/stage_resources.py [--profile default] [--stages magicpoint ha_labels ...]

Reads the benchmark files Snakemake writes for each job (``data/<profile>/benchmarks/**.tsv``,
columns ``s`` = wall seconds, ``max_rss`` = peak resident memory in MB, ``cpu_time`` = seconds) of
the last run of each job, so run the pipeline first. Per stage: job count, total and longest wall
time, total CPU time and the largest peak RSS of any of its jobs.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd


def job_table(bench_dir: Path) -> pd.DataFrame:
    """One row per job: stage (first path component), job (path), wall_s, cpu_s, max_rss_mb."""
    rows = []
    for f in sorted(bench_dir.rglob("*.tsv")):
        df = pd.read_csv(f, sep="\t")
        if df.empty:
            continue
        last = df.iloc[-1]
        rel = f.relative_to(bench_dir).with_suffix("")
        rows.append({"stage": rel.parts[0], "job": str(rel), "wall_s": float(last["s"]),
                     "cpu_s": float(last.get("cpu_time", float("nan"))), "max_rss_mb": float(last["max_rss"])})
    return pd.DataFrame(rows, columns=["stage", "job", "wall_s", "cpu_s", "max_rss_mb"])


def stage_table(jobs: pd.DataFrame) -> pd.DataFrame:
    """Per stage: jobs, wall_total_s, wall_max_s, cpu_total_s, peak_rss_mb (max over its jobs)."""
    g = jobs.groupby("stage", sort=False)
    out = pd.DataFrame({"jobs": g.size(), "wall_total_s": g["wall_s"].sum(), "wall_max_s": g["wall_s"].max(),
                        "cpu_total_s": g["cpu_s"].sum(), "peak_rss_mb": g["max_rss_mb"].max()})
    return out.sort_values("wall_total_s", ascending=False)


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
    print(f"profile {args.profile}: {len(jobs)} jobs from {bench}")
    print(table.round(1).to_string())
    fe = table.loc[[s for s in ("shapes", "magicpoint", "ha_labels", "superpoint") if s in table.index]]
    if len(fe):
        print(f"feature-extraction stages (shapes + MagicPoint + HA + SuperPoint): {fe['wall_total_s'].sum():.0f} s of job time, "
              f"peak {fe['peak_rss_mb'].max():.0f} MB")


if __name__ == "__main__":
    main()
