"""`deepfepe pe-train`: train DeepF (pose estimation) from the correspondence cache with the F- or pose-loss."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import check_choice, load_params, stage_run, unrecorded
from deepfepe.commands.training_runs import record_training, register_pose_model
from deepfepe.errors import UserError

SUMMARY = "train DeepF (pose estimation) from the correspondence cache with the F- or pose-loss"
DESCRIPTION = ("Reads: --train / --val caches (train and val splits of pe.domain for the variant's features), --init\n"
               "(the checkpoint of the variant named by variants.<variant>.init), params pe, variants.<variant>.\n"
               "Writes: --out-dir/best.pt (best validation score), last.pt (resume), metrics.json. Logged to MLflow.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--variant", required=True)
    sp.add_argument("--seed", type=int, default=0, help="run seed: training uses the stage seed + this (see `seeds`)")
    sp.add_argument("--train", required=True)
    sp.add_argument("--val", required=True)
    sp.add_argument("--init")
    sp.add_argument("--out-dir", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.train.deepf import read_pairs, train_deepf, trainer_config, uses_stereo_pairs

    p = load_params(args)
    check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
    v = p["variants"][args.variant]
    if v["pose"] != "deepf":
        raise UserError(f"variant {args.variant} uses pose {v['pose']!r}: only deepf variants are trained")
    if v["end_to_end"]:
        raise UserError(f"variant {args.variant} is end-to-end: it is trained from images by `deepfepe e2e-train`")
    if v["init"] != "none" and not args.init:
        raise UserError(f"variant {args.variant} starts from the checkpoint of {v['init']}: pass it with --init")
    for f in [args.train, args.val] + ([args.init] if args.init else []):
        if not Path(f).is_file():
            raise UserError(f"missing input {f}; run the pipeline stage that writes it first")
    with stage_run(p, "pe_train", args.variant, p["pe"]["domain"], variant=args.variant, seed=str(args.seed)) as tracked:
        cfg = trainer_config(p, args.variant, args.seed)
        train, val = read_pairs(args.train, stereo=uses_stereo_pairs(cfg)), read_pairs(args.val)
        log = tracked.step_logger()
        summary = train_deepf(cfg, train, val, p["evaluation"], args.init, args.out_dir, log,
                              progress=not args.quiet)
        log.flush()
        record_training(tracked, Path(args.out_dir), summary, len(train), len(val), ("best.pt", "last.pt"))
        from deepfepe import paths

        ckpts = {"deepf": Path(args.out_dir) / "best.pt"}
        if v["features"] == "superpoint":
            ckpts["superpoint"] = paths.path(p, "superpoint")  # the frozen SuperPoint of the caches
        register_pose_model(tracked, p, args.variant, args.seed, ckpts)
    print(f"DeepF {args.variant}: best step {summary['best_step']}: {summary['best']}; best.pt holds step "
          f"{summary['published_step']} ({summary['skipped_steps']} skipped steps)")
