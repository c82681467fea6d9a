"""Print the CPU time of Snakemake's own process on a synthetic workflow, with and without
deepfepe/scheduler_timer.py (one pending re-evaluation timer instead of one more per finished job).

    python benchmarks/bench_scheduler.py [--jobs 40] [--inputs 40] [--seconds 2] [--cores 2]

The workflow: ``--jobs`` independent jobs that each sleep ``--seconds`` (no CPU of their own) and
list ``--inputs`` input files, as the pipeline's jobs list their code files, run on ``--cores``
cores with the project's rate limit (``max-jobs-per-timespan`` of workflow/profiles/default), so
that jobs wait for a core most of the time, as on the default profile. Snakemake's CPU is what
its process and the sleeps used (the sleeps use next to none); the wall time shows the schedule is
the same.
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[1]

SNAKEFILE = """\
{patch}
INPUTS = [f"in/{{i}}.txt" for i in range({inputs})]

rule all:
    input: expand("out/{{j}}.txt", j=range({jobs}))

rule job:
    input: INPUTS
    output: "out/{{j}}.txt"
    shell: "sleep {seconds}; touch {{output}}"
"""
PATCH = "from deepfepe import scheduler_timer\nscheduler_timer.patch_snakemake()\n"


def rate_limit() -> str:
    """The ``max-jobs-per-timespan`` of the project's default workflow profile."""
    cfg = yaml.safe_load((REPO / "workflow/profiles/default/config.yaml").read_text())
    return str(cfg.get("max-jobs-per-timespan", "100/1s"))


def run(patched: bool, jobs: int, inputs: int, seconds: float, cores: int) -> tuple[float, float]:
    """(CPU seconds of Snakemake and its jobs, wall seconds) of one run from clean."""
    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "in").mkdir()
        for i in range(inputs):
            (d / "in" / f"{i}.txt").write_text("x")
        (d / "Snakefile").write_text(SNAKEFILE.format(patch=PATCH if patched else "", inputs=inputs, jobs=jobs, seconds=seconds))
        env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "snakemake", "-c", str(cores), "-q", "--max-jobs-per-timespan", rate_limit()],
                       cwd=d, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime), wall


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=int, default=40)
    ap.add_argument("--inputs", type=int, default=40)
    ap.add_argument("--seconds", type=float, default=2.0)
    ap.add_argument("--cores", type=int, default=2)
    a = ap.parse_args(argv)
    print(f"{a.jobs} jobs of {a.seconds:g} s sleep, {a.inputs} inputs each, -c {a.cores}, max-jobs-per-timespan {rate_limit()}")
    print("| scheduler | Snakemake CPU (s) | wall (s) |")
    print("|---|---|---|")
    for patched in (False, True):
        cpu, wall = run(patched, a.jobs, a.inputs, a.seconds, a.cores)
        print(f"| {'one pending timer (deepfepe)' if patched else 'Snakemake as released'} | {cpu:.1f} | {wall:.1f} |")


if __name__ == "__main__":
    main()
