"""`deepfepe correspondences`: epipolar quality of cached matches (Table VII)."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import load_params, seed_tag, stage_run, tag_variant

SUMMARY = "epipolar quality of cached matches (Table VII)"
DESCRIPTION = ("Reads: --cache. Writes: --out (JSON: fractions under evaluation.epipolar_thresholds_px, match counts).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--features", required=True, help="tag of the MLflow run")
    sp.add_argument("--domain", required=True, help="tag of the MLflow run")
    sp.add_argument("--variant", help="the end-to-end variant the cache belongs to (MLflow tag)")
    sp.add_argument("--seed", type=int, help="the run seed of that variant (MLflow tag)")
    sp.add_argument("--cache", required=True)
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.correspondence_quality import correspondence_quality
    from deepfepe.io import write_json

    p = load_params(args)
    tag = tag_variant(p, args, args.features)
    with stage_run(p, "correspondences", tag, args.domain, features=args.features, domain=args.domain, **seed_tag(args)) as tracked:
        m = correspondence_quality(args.cache, p["evaluation"]["epipolar_thresholds_px"])
        write_json(args.out, m)
        tracked.log_metrics(m)
        tracked.log_artifact(args.out)
    print(f"{args.cache}: " + ", ".join(f"<{k}px {v:.3f}" for k, v in m["inlier_ratio"].items()) + f", matches mean {m['matches_mean']:.1f}")
