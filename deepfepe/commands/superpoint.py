"""`deepfepe superpoint`: train SuperPoint (detector + descriptor) on pseudo-labelled frame pairs."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import load_params, stage_run
from deepfepe.commands.training_runs import record_detector_training

SUMMARY = "train SuperPoint (detector + descriptor) on pseudo-labelled frame pairs"
DESCRIPTION = ("Reads: --train / --val pseudo-label files (and their frames), --init (MagicPoint), params fe.superpoint, fe.precision.\n"
               "Writes: --out-dir/best.pt (best validation fe.superpoint.select_by), last.pt (resume), metrics.json.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--train", nargs="+", required=True)
    sp.add_argument("--val", nargs="*", default=[])
    sp.add_argument("--init", required=True)
    sp.add_argument("--out-dir", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_superpoint

    p = load_params(args)
    with stage_run(p, "superpoint", "superpoint", p["fe"]["adaptation"]["domain"]) as tracked:
        log = tracked.step_logger()
        summary = run_superpoint(p, args.train, args.val, args.init, args.out_dir, log, progress=not args.quiet)
        log.flush()
        record_detector_training(tracked, p, "superpoint", Path(args.out_dir), summary)
    print(f"SuperPoint: best step {summary['best_step']}: {summary['best']}")
