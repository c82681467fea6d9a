"""`deepfepe summary`: what the numbers say against the paper's claims, and the paired bootstrap."""
from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from deepfepe.commands.common import load_params, stage_run

SUMMARY = "what the numbers say against the paper's claims, and the paired bootstrap"
DESCRIPTION = ("Reads: every variant's metrics and per-pair files on report.source_domain and report.target_domain,\n"
               "the diagnose stage's files and the DeepF training summaries (what blocks a claim that does not hold).\n"
               "Writes: --out (reports/summary.md: a verdict per claim with its numbers) and --bootstrap (LaTeX:\n"
               "Sp-Df-fp-end minus each other variant, 95 % paired-bootstrap intervals of the headline metrics).")
NEEDS_TORCH = False  # runs no network: torch stays unimported (~2 s per job)


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--out", default="reports/summary.md")
    sp.add_argument("--bootstrap", default="reports/bootstrap.tex")


def alias_best_model(tracked, p: dict[str, Any]) -> str | None:
    """Point the registry's ``best`` alias at the trained variant with the best test score on the
    source domain (first seed); returns "<variant> (version N)", or None when no variant is trained."""
    from deepfepe import paths
    from deepfepe.registry import best_variant, set_best

    seed = str(p["seeds"][0])
    files = {v: paths.path(p, "metrics", variant=v, domain=p["report"]["source_domain"], seed=seed)
             for v, d in p["variants"].items() if d["pose"] == "deepf"}
    metrics = {v: json.loads(f.read_text()) for v, f in files.items() if f.is_file()}
    v = best_variant(metrics, p["variants"])
    if v is None:
        return None
    from mlflow.exceptions import MlflowException

    from deepfepe.tracking import wait_for_spool

    wait_for_spool()  # in a pipeline run, the training runs' models are registered by the pipeline's process

    try:
        version = set_best(tracked.client, str(p["profile"]), v, seed)
    except MlflowException as exc:  # a store whose training runs predate the registry
        print(f"no registered model of {v} seed {seed} to alias as best: {str(exc).splitlines()[0]}", file=sys.stderr)
        return None
    tracked.log_metrics({"best_model_version": float(version)})
    return f"{v} (version {version})"


def run(args: argparse.Namespace) -> None:
    from deepfepe.io import write_text
    from deepfepe.report.blockers import load_training
    from deepfepe.report.claims import bootstrap_all, bootstrap_table, claim_pairs, claim_verdicts, summary_markdown
    from deepfepe.report.diagnostics import load_diagnostics
    from deepfepe.report.tables import collect

    p = load_params(args)
    with stage_run(p, "summary", "all", "all", spool=False) as tracked:  # moves model aliases
        pose, _, _ = collect(p)
        pairs = claim_pairs(p)
        boot = bootstrap_all(p, pairs)
        write_text(args.out, summary_markdown(p, pose, boot, pairs, load_diagnostics(p), load_training(p)))
        write_text(args.bootstrap, bootstrap_table(p, boot, {d: len(next(iter(v.values()))[0]) for d, v in pairs.items()}))
        verdicts = claim_verdicts(p, pose, pairs)
        tracked.log_metrics({f"claim_{i}_holds": float(c["verdict"] == "holds") for i, c in enumerate(verdicts)})
        tracked.log_artifact(args.out)
        tracked.log_artifact(args.bootstrap)
        best = alias_best_model(tracked, p)
    for c in verdicts:
        print(f"{c['verdict']:>13}: {c['claim']}")
    if best:
        print(f"models:/deepfepe@best is {best}")
    print(f"wrote {args.out} and {args.bootstrap}")
