"""reports/benchmarks.md: wall time, CPU time and peak memory of every job, from Snakemake's
benchmark files (``data/<profile>/benchmarks/**.tsv``: ``s`` wall seconds, ``max_rss`` MB,
``cpu_time`` seconds; the last row is the job's latest run)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import pandas as pd

from deepfepe.report import host_speed  # torch is imported only when a reading is taken

# Budgets of the default profile on a 2-core CPU (the project's targets): whole pipeline and per job.
WALL_BUDGET_S = 30 * 60
RSS_BUDGET_MB = 4096


def job_table(bench_dir: str | Path) -> pd.DataFrame:
    """One row per job: stage (first path component), job (path), wall_s, cpu_s, max_rss_mb, end (file mtime, s)."""
    bench_dir = Path(bench_dir)
    rows = []
    for f in sorted(bench_dir.rglob("*.tsv")):
        df = pd.read_csv(f, sep="\t")
        if df.empty:
            continue
        last = df.iloc[-1]
        rel = f.relative_to(bench_dir).with_suffix("")
        rows.append({"stage": rel.parts[0], "job": str(rel), "wall_s": float(last["s"]),
                     "cpu_s": float(last.get("cpu_time", float("nan"))), "max_rss_mb": float(last["max_rss"]),
                     "end": f.stat().st_mtime})
    return pd.DataFrame(rows, columns=["stage", "job", "wall_s", "cpu_s", "max_rss_mb", "end"])


def stage_table(jobs: pd.DataFrame) -> pd.DataFrame:
    """Per stage: jobs, wall_total_s, wall_max_s, cpu_total_s, peak_rss_mb (max over its jobs), by total wall time."""
    g = jobs.groupby("stage", sort=False)
    out = pd.DataFrame({"jobs": g.size(), "wall_total_s": g["wall_s"].sum(), "wall_max_s": g["wall_s"].max(),
                        "cpu_total_s": g["cpu_s"].sum(), "peak_rss_mb": g["max_rss_mb"].max()})
    return out.sort_values("wall_total_s", ascending=False)


def span_s(jobs: pd.DataFrame) -> float:
    """From the earliest job start (end - wall) to the latest job end: the pipeline's wall time when
    every job ran in one run (a run from clean); longer when the files come from several runs."""
    return float(jobs["end"].max() - (jobs["end"] - jobs["wall_s"]).min()) if len(jobs) else 0.0


def benchmarks_markdown(params: Mapping[str, Any], bench_dir: str | Path, micro: str | Path | None = None,
                        host_gflops: float | None = None, fe_dtype: str | None = None) -> str:
    """The report: totals against the budgets, per stage and per job, then the micro-benchmarks
    file ``micro`` (written by benchmarks/run_all.py) when it exists. ``host_gflops``: the host's
    one-thread float32 matrix-product rate (:func:`deepfepe.report.host_speed.matmul_gflops`),
    printed beside the wall time when given; ``fe_dtype``: what ``fe.precision`` resolves to on
    this host (:func:`deepfepe.precision.compute_dtype`), printed when given."""
    jobs = job_table(bench_dir)
    if jobs.empty:
        raise FileNotFoundError(f"no benchmark files under {bench_dir}: run the pipeline first")
    st = stage_table(jobs)
    span = span_s(jobs)
    peak = jobs.loc[jobs["max_rss_mb"].idxmax()]
    fmt = markdown_table
    lines = [f"# Pipeline resources, profile `{params['profile']}`", "",
             "Generated from Snakemake's benchmark files; do not edit. Times in seconds, memory is peak resident set size in MB.", "",
             f"- Jobs: {len(jobs)}; job time {jobs['wall_s'].sum():.0f} s, CPU time {jobs['cpu_s'].sum():.0f} s.",
             f"- Wall time, first job start to last job end: {span:.0f} s ({span / 60:.1f} min; budget {WALL_BUDGET_S / 60:.0f} min "
             "for the default profile on 2 cores). This is the pipeline's wall time for a run from clean; when the files come "
             "from several runs it spans them all.",
             *([f"- Host: one-thread float32 matrix products at {host_gflops:.1f} GFLOP/s, read after the run "
                f"({host_speed.SIZE} x {host_speed.SIZE}, best of {host_speed.REPEATS}). The stages are mostly such arithmetic, so the same work takes longer on a host "
                "that reads lower: compare two runs' times together with their readings."] if host_gflops is not None else []),
             *([f"- SuperPoint's convolutions run in {fe_dtype} on this host (`fe.precision: {params['fe']['precision']}`; "
                "`auto` is bfloat16 where the processor multiplies it natively)."] if fe_dtype is not None else []),
             f"- Largest peak memory: {peak['max_rss_mb']:.0f} MB ({peak['job']}; budget {RSS_BUDGET_MB} MB per job).", "",
             "## Per stage", "", fmt(st), "", "## Per job", "",
             fmt(jobs.drop(columns=["end"]).set_index("job").sort_values("wall_s", ascending=False)), ""]
    if micro is not None and Path(micro).is_file():
        lines += [Path(micro).read_text().strip(), ""]
    return "\n".join(lines)


def markdown_table(df: pd.DataFrame) -> str:
    """A GitHub-markdown table of ``df`` with its index as the first column (floats to 1 decimal)."""
    cell = lambda v: f"{v:.1f}" if isinstance(v, float) else str(v)
    head = [df.index.name or ""] + [str(c) for c in df.columns]
    rows = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    rows += ["| " + " | ".join([str(i)] + [cell(v) for v in r]) + " |" for i, r in zip(df.index, df.itertuples(index=False))]
    return "\n".join(rows)
