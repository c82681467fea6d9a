"""`deepfepe cache`: match consecutive frames of a split into the HDF5 correspondence cache."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import check_choice, load_params, seed_tag, stage_run, tag_variant, unrecorded
from deepfepe.errors import UserError

SUMMARY = "match consecutive frames (and stereo pairs) of a split into the HDF5 correspondence cache"
DESCRIPTION = ("Reads: the KITTI-layout sequences of <domain>/<split> (and their right camera's frames where\n"
               "domains.<domain>.stereo lists the split; for a train split only where pe.train.stereo_pairs is pose_loss\n"
               "or all) and params features.<features>.\n"
               "Writes: --out, one HDF5 file (schema in deepfepe/features/cache.py and the README).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--features", required=True)
    sp.add_argument("--domain", required=True)
    sp.add_argument("--split", required=True)
    sp.add_argument("--out", required=True)
    sp.add_argument("--model", default=None, help="SuperPoint checkpoint (features superpoint)")
    sp.add_argument("--variant", help="the end-to-end variant whose fine-tuned SuperPoint --model is (MLflow tag)")
    sp.add_argument("--seed", type=int, help="the run seed of that variant (MLflow tag)")
    sp.add_argument("--reuse-cache", default=None,
                    help="a cache built with --reuse-model: copied instead of extracting when --model has the same weights")
    sp.add_argument("--reuse-model", default=None, help="the SuperPoint checkpoint --reuse-cache was built with")


def run(args: argparse.Namespace) -> None:
    from deepfepe.features.correspondences import FEATURES, build_cache, reuse_cache

    p = load_params(args)
    check_choice(args.features, list(FEATURES), "features")
    check_choice(args.domain, list(unrecorded(p)["domains"]), "domain")
    check_choice(args.split, ["train", "val", "test"], "split")
    if args.features == "superpoint" and not args.model:
        raise UserError("--model is required for --features superpoint (the trained SuperPoint checkpoint)")
    if bool(args.reuse_cache) != bool(args.reuse_model) or (args.reuse_cache and args.features != "superpoint"):
        raise UserError("--reuse-cache and --reuse-model go together, with --features superpoint")
    tag = tag_variant(p, args, args.features)
    with stage_run(p, "cache", tag, args.domain, features=args.features, domain=args.domain, split=args.split, **seed_tag(args)) as tracked:
        reused = bool(args.reuse_cache) and reuse_cache(p, args.domain, args.split, args.model, args.reuse_cache, args.reuse_model, args.out)
        if reused:
            print(f"{args.model} has the weights of {args.reuse_model}: copied {args.reuse_cache}")
            out = Path(args.out)
        else:
            from deepfepe.paths import cache_stage_stereo

            out = build_cache(p, args.features, args.domain, args.split, args.out, progress=not args.quiet, model=args.model,
                              with_stereo=cache_stage_stereo(p, args.split))
        tracked.log_metrics({"reused_base_cache": float(reused)})
        from deepfepe.features.cache import CorrespondenceCache

        with CorrespondenceCache(out) as c:
            d = c.read(fields=("n_matches", "valid"))
        tracked.log_metrics({"pairs": len(d["n_matches"]), "matches_mean": float(d["n_matches"].mean()) if len(d["n_matches"]) else 0.0,
                             "valid_mean": float(d["valid"].sum(1).mean()) if len(d["n_matches"]) else 0.0})
    print(f"wrote {out}")
