"""`deepfepe diagnose`: does DeepF learn? the weighted 8-point under reference weights and the trained network."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import check_choice, load_params, seed_tag, stage_run, unrecorded, variant_cache_args
from deepfepe.errors import UserError

SUMMARY = "does DeepF learn? the weighted 8-point under reference weights and the trained network"
DESCRIPTION = ("Reads: --cache (test split of --domain) and --model (a trained DeepF), params evaluation.diagnose,\n"
               "estimators.ransac. Writes: --out (JSON: pose errors and weight mass on true inliers of uniform,\n"
               "oracle and RANSAC-inlier weights and of each of the network's passes).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    variant_cache_args(sp)
    sp.add_argument("--model", required=True, help="the trained DeepF checkpoint")
    sp.add_argument("--seed", type=int, help="the run seed the model belongs to (MLflow tag)")
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.diagnose import diagnose
    from deepfepe.io import write_json

    p = load_params(args)
    check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
    if p["variants"][args.variant]["pose"] != "deepf":
        raise UserError(f"variant {args.variant} does not estimate with DeepF; the diagnostic is for the *-Df-* variants")
    with stage_run(p, "diagnose", args.variant, args.domain, variant=args.variant, domain=args.domain, **seed_tag(args)) as tracked:
        result = diagnose(p, args.cache, args.model, progress=not args.quiet)
        result.update(variant=args.variant, domain=args.domain, cache=str(args.cache))
        write_json(args.out, result)
        tracked.log_metrics({r["weights"].split(" ")[0]: {k: v for k, v in r.items() if k != "weights"} for r in result["rows"]})
        tracked.log_artifact(args.out)
    for r in result["rows"]:
        print(f"{r['weights']:>18}: rot {r['rot_median']:.3f} / trans {r['trans_median']:.2f} deg, inlier mass {r['inlier_mass']:.3f}")
