"""`deepfepe evaluate`: estimate and score the pose of every pair of a cache for one variant."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import check_choice, load_params, seed_tag, stage_run, unrecorded, variant_cache_args
from deepfepe.errors import UserError

SUMMARY = "estimate and score the pose of every pair of a cache for one variant"
DESCRIPTION = ("Reads: --cache (test split of --domain), params variants.<variant>, estimators, evaluation.\n"
               "Writes: --pairs (CSV: per-pair estimates and errors) and --metrics (JSON: inlier ratios at\n"
               "evaluation.thresholds_deg, mean, median, headline numbers).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    variant_cache_args(sp)
    sp.add_argument("--pairs", required=True)
    sp.add_argument("--metrics", required=True)
    sp.add_argument("--model", help="the trained DeepF checkpoint (deepf variants)")
    sp.add_argument("--seed", type=int, help="the run seed (see `seeds` in params.yaml) the model belongs to (MLflow tag)")


def run(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.pose_eval import estimate_pairs, summarize
    from deepfepe.io import atomic_path, write_json

    p = load_params(args)
    check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
    with stage_run(p, "evaluate", args.variant, args.domain, variant=args.variant, domain=args.domain, **seed_tag(args)) as tracked:
        if p["variants"][args.variant]["pose"] == "deepf" and not args.model:
            raise UserError(f"variant {args.variant} estimates with DeepF: --model (its trained checkpoint) is required")
        df = estimate_pairs(p, args.variant, args.cache, progress=not args.quiet, model=args.model)
        metrics = summarize(df, p["evaluation"])
        metrics.update(variant=args.variant, domain=args.domain, cache=str(args.cache))
        with atomic_path(args.pairs) as tmp:
            df.to_csv(tmp, index=False, float_format="%.10g")
        write_json(args.metrics, metrics)
        tracked.log_metrics({k: v for k, v in metrics.items() if k in ("rotation", "translation", "headline", "n_pairs", "n_failed")})
        tracked.log_artifact(args.metrics)
        tracked.log_artifact(args.pairs)
    h = metrics["headline"]
    print(f"{args.variant} on {args.domain}: " + ", ".join(f"{k}={v:.3f}" for k, v in h.items()))
