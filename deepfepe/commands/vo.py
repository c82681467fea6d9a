"""`deepfepe vo`: visual odometry of one variant on the test sequences (KITTI metric)."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import check_choice, load_params, seed_tag, stage_run, unrecorded

SUMMARY = "visual odometry of one variant on the test sequences (KITTI metric)"
DESCRIPTION = ("Reads: --pairs (the evaluate stage's CSV on evaluation.vo.domain) and the ground-truth poses.\n"
               "Writes: --out (JSON per sequence: t_err %, r_err deg/100m) and <seq>.txt KITTI trajectories beside it.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--variant", required=True)
    sp.add_argument("--seed", type=int, help="the run seed of the evaluated variant (MLflow tag)")
    sp.add_argument("--pairs", required=True)
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.evaluate.vo import evaluate_vo
    from deepfepe.io import write_json

    p = load_params(args)
    check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
    out = Path(args.out)
    with stage_run(p, "vo", args.variant, p["evaluation"]["vo"]["domain"], variant=args.variant, **seed_tag(args)) as tracked:
        result = evaluate_vo(p, args.pairs, out.parent)
        write_json(out, result)
        tracked.log_metrics({f"seq_{s}": {k: v for k, v in m.items()} for s, m in result.items()})
        tracked.log_artifact(out)
    for s, m in result.items():
        print(f"seq {s}: t_err {m['t_err_percent']:.3f} %, r_err {m['r_err_deg_per_100m']:.3f} deg/100m over {m['num_segments']} segments")
