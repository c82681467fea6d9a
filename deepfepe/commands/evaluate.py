"""`deepfepe evaluate`: estimate and score the pose of every pair of a cache for one variant."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import (check_choice, load_params, reuse_args, reuse_requested, seed_tag, stage_run, unrecorded,
                                     variant_cache_args)
from deepfepe.errors import UserError

SUMMARY = "estimate and score the pose of every pair of a cache for one variant"
DESCRIPTION = ("Reads: --cache (test split of --domain), params variants.<variant>, estimators, evaluation.\n"
               "Writes: --pairs (CSV: per-pair estimates and errors) and --metrics (JSON: inlier ratios at\n"
               "evaluation.thresholds_deg, mean, median, headline numbers). With the --reuse-* files (an end-to-end\n"
               "variant's init), copies that evaluation when the cache bytes and DeepF weights are identical.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    variant_cache_args(sp)
    sp.add_argument("--pairs", required=True)
    sp.add_argument("--metrics", required=True)
    sp.add_argument("--model", help="the trained DeepF checkpoint (deepf variants)")
    sp.add_argument("--seed", type=int, help="the run seed (see `seeds` in params.yaml) the model belongs to (MLflow tag)")
    reuse_args(sp, "--reuse-pairs", "--reuse-metrics")


def run(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.pose_eval import estimate_pairs, summarize
    from deepfepe.evaluate.reuse import identical_inputs
    from deepfepe.io import atomic_path, copy_file, read_json, write_json

    p = load_params(args)
    check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
    reuse = reuse_requested(args, "reuse_pairs", "reuse_metrics")
    with stage_run(p, "evaluate", args.variant, args.domain, variant=args.variant, domain=args.domain, **seed_tag(args)) as tracked:
        if p["variants"][args.variant]["pose"] == "deepf" and not args.model:
            raise UserError(f"variant {args.variant} estimates with DeepF: --model (its trained checkpoint) is required")
        reused = reuse and identical_inputs(args.cache, args.model, args.reuse_cache, args.reuse_model)
        if reused:
            metrics = read_json(args.reuse_metrics)
            if metrics.get("domain") != args.domain:
                raise UserError(f"{args.reuse_metrics} scores domain {metrics.get('domain')!r}, not {args.domain!r}")
            copy_file(args.reuse_pairs, args.pairs)
            print(f"{args.cache} and {args.model} are identical to {args.reuse_cache} and {args.reuse_model}: copied {args.reuse_pairs}")
        else:
            df = estimate_pairs(p, args.variant, args.cache, progress=not args.quiet, model=args.model)
            metrics = summarize(df, p["evaluation"])
            with atomic_path(args.pairs) as tmp:
                df.to_csv(tmp, index=False, float_format="%.10g")
        metrics.update(variant=args.variant, domain=args.domain, cache=str(args.cache))
        write_json(args.metrics, metrics)
        tracked.log_metrics({"reused_evaluation": float(reused)})
        tracked.log_metrics({k: v for k, v in metrics.items() if k in ("rotation", "translation", "headline", "n_pairs", "n_failed")})
        tracked.log_artifact(args.metrics)
        tracked.log_artifact(args.pairs)
    h = metrics["headline"]
    print(f"{args.variant} on {args.domain}: " + ", ".join(f"{k}={v:.3f}" for k, v in h.items()))
