"""`deepfepe keypoint-figure`: detected keypoints: SIFT and SuperPoint on a test frame, MagicPoint on shapes."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import load_params, stage_run
from deepfepe.errors import UserError

SUMMARY = "detected keypoints: SIFT and SuperPoint on a test frame, MagicPoint on shapes"
DESCRIPTION = ("Reads: --superpoint and --magicpoint checkpoints, --shapes (the shapes test split) and the middle\n"
               "frame of the source domain's first test sequence.\n"
               "Writes: --out (PNG, three panels). Logged to MLflow.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--superpoint", required=True)
    sp.add_argument("--magicpoint", required=True)
    sp.add_argument("--shapes", required=True)
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.report.keypoints_figure import keypoints_figure

    p = load_params(args)
    for f in (args.superpoint, args.magicpoint, args.shapes):
        if not Path(f).is_file():
            raise UserError(f"missing input {f}; run the pipeline stage that writes it first")
    with stage_run(p, "keypoint_figure", "superpoint", p["report"]["source_domain"]) as tracked:
        shown = keypoints_figure(p, args.superpoint, args.magicpoint, args.shapes, args.out)
        tracked.log_metrics({k: v for k, v in shown.items() if isinstance(v, (int, float))})
        tracked.log_artifact(args.out, "figures")
    print(f"wrote {args.out}: {shown}")
