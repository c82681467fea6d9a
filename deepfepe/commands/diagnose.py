"""`deepfepe diagnose`: does DeepF learn? the weighted 8-point under reference weights and the trained network."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import (check_choice, load_params, reuse_args, reuse_requested, seed_tag, stage_run, unrecorded,
                                     variant_cache_args)
from deepfepe.errors import UserError

SUMMARY = "does DeepF learn? the weighted 8-point under reference weights and the trained network"
DESCRIPTION = ("Reads: --cache (test split of --domain) and --model (a trained DeepF), params evaluation.diagnose,\n"
               "estimators.ransac. Writes: --out (JSON: pose errors and weight mass on true inliers of uniform,\n"
               "oracle and RANSAC-inlier weights and of each of the network's passes). With the --reuse-* files (an\n"
               "end-to-end variant's init), copies that diagnosis when the cache bytes and DeepF weights are identical.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    variant_cache_args(sp)
    sp.add_argument("--model", required=True, help="the trained DeepF checkpoint")
    sp.add_argument("--seed", type=int, help="the run seed the model belongs to (MLflow tag)")
    sp.add_argument("--out", required=True)
    reuse_args(sp, "--reuse-diagnosis")
    sp.add_argument("--ransac-pairs", help="the RANSAC evaluation's per-pair table on --ransac-cache: its inlier sets are "
                                           "used when that cache is --cache's bytes (instead of running RANSAC again)")
    sp.add_argument("--ransac-cache", help="the cache --ransac-pairs was evaluated on")


def run(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.diagnose import diagnose
    from deepfepe.evaluate.reuse import identical_inputs
    from deepfepe.io import read_json, write_json

    p = load_params(args)
    check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
    if p["variants"][args.variant]["pose"] != "deepf":
        raise UserError(f"variant {args.variant} does not estimate with DeepF; the diagnostic is for the *-Df-* variants")
    reuse = reuse_requested(args, "reuse_diagnosis")
    if (args.ransac_pairs is None) != (args.ransac_cache is None):
        raise UserError("--ransac-pairs and --ransac-cache go together: give both or neither")
    with stage_run(p, "diagnose", args.variant, args.domain, variant=args.variant, domain=args.domain, **seed_tag(args)) as tracked:
        reused = reuse and identical_inputs(args.cache, args.model, args.reuse_cache, args.reuse_model)
        if reused:
            result = read_json(args.reuse_diagnosis)
            if result.get("domain") != args.domain:
                raise UserError(f"{args.reuse_diagnosis} diagnoses domain {result.get('domain')!r}, not {args.domain!r}")
            print(f"{args.cache} and {args.model} are identical to {args.reuse_cache} and {args.reuse_model}: copied {args.reuse_diagnosis}")
        else:
            result = diagnose(p, args.cache, args.model, progress=not args.quiet, ransac_pairs=ransac_table(args))
        tracked.log_metrics({"reused_diagnosis": float(reused)})
        result.update(variant=args.variant, domain=args.domain, cache=str(args.cache))
        write_json(args.out, result)
        tracked.log_metrics({r["weights"].split(" ")[0]: {k: v for k, v in r.items() if k != "weights"} for r in result["rows"]})
        tracked.log_artifact(args.out)
    for r in result["rows"]:
        print(f"{r['weights']:>18}: rot {r['rot_median']:.3f} / trans {r['trans_median']:.2f} deg, inlier mass {r['inlier_mass']:.3f}, "
              f"{r['effective_points']:.0f} effective points")


def ransac_table(args: argparse.Namespace):
    """The RANSAC evaluation's per-pair table when it was computed on this job's cache (same bytes), else None."""
    if args.ransac_pairs is None:
        return None
    import pandas as pd

    from deepfepe.evaluate.reuse import same_file

    if not same_file(args.cache, args.ransac_cache):
        print(f"{args.cache} differs from {args.ransac_cache}: running RANSAC for its inlier sets")
        return None
    print(f"RANSAC inlier sets from {args.ransac_pairs}")
    return pd.read_csv(args.ransac_pairs, dtype={"seq": str, "inlier_mask": str}, keep_default_na=False)
