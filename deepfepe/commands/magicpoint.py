"""`deepfepe magicpoint`: train MagicPoint (detector only) on synthetic shapes."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import load_params, stage_run
from deepfepe.commands.training_runs import record_detector_training

SUMMARY = "train MagicPoint (detector only) on synthetic shapes"
DESCRIPTION = ("Reads: --train / --val shapes files, params fe.magicpoint, fe.homography, fe.photometric, fe.width, fe.precision.\n"
               "Writes: --out-dir/best.pt (best validation F1), last.pt (resume), metrics.json. Resumes from last.pt.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--train", required=True)
    sp.add_argument("--val", required=True)
    sp.add_argument("--out-dir", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_magicpoint

    p = load_params(args)
    with stage_run(p, "magicpoint", "magicpoint", "shapes") as tracked:
        log = tracked.step_logger()  # per-step metrics in batches: one SQLite transaction per 50 steps, not per step
        summary = run_magicpoint(p, args.train, args.val, args.out_dir, log, progress=not args.quiet)
        log.flush()
        record_detector_training(tracked, p, "magicpoint", Path(args.out_dir), summary)
    print(f"MagicPoint: best step {summary['best_step']}: {summary['best']}")
