"""`deepfepe e2e-train`: fine-tune SuperPoint and DeepF end to end from image pairs."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import check_choice, load_params, stage_run, unrecorded
from deepfepe.commands.training_runs import record_training, register_pose_model
from deepfepe.errors import UserError

SUMMARY = "fine-tune SuperPoint and DeepF end to end from image pairs"
DESCRIPTION = ("Reads: --superpoint (the superpoint stage), --init (the DeepF of variants.<variant>.init), the train\n"
               "and val frames of pe.domain, optionally --val-cache (its val-split SuperPoint cache, which scores the\n"
               "starting networks), params e2e, fe.extract, pe.model, pe.train, pe.f_loss, pe.pose_loss.\n"
               "Writes: --out-dir/superpoint.pt and deepf.pt (best validation score), best.pt / last.pt (both\n"
               "networks; last.pt resumes), metrics.json. With e2e.adapt.iterations > 0 and a fine-tuned SuperPoint,\n"
               "DeepF then continues on pe.domain's train / val splits extracted with it (--out-dir/adapt/), and\n"
               "e2e.adapt.publish says whether the adapted networks or the start are published. Logged to MLflow.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--variant", required=True)
    sp.add_argument("--seed", type=int, default=0, help="run seed: training uses the stage seed + this (see `seeds`)")
    sp.add_argument("--superpoint", required=True)
    sp.add_argument("--init", required=True)
    sp.add_argument("--out-dir", required=True)
    sp.add_argument("--val-cache", help="pe.domain's val-split SuperPoint cache, extracted with --superpoint: the starting "
                                        "networks are validated on it instead of on the frames (the same matches)")


def run(args: argparse.Namespace) -> None:
    from deepfepe.train.adaptation import adapt_deepf, choose_publication
    from deepfepe.train.deepf import read_pairs
    from deepfepe.train.end_to_end import read_image_pairs, train_end_to_end, trainer_config

    p = load_params(args)
    check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
    if not p["variants"][args.variant]["end_to_end"]:
        raise UserError(f"variant {args.variant} is not end-to-end (variants.{args.variant}.end_to_end is false)")
    from deepfepe.train.end_to_end import check_gradient_path

    try:
        check_gradient_path(p["e2e"])
    except ValueError as exc:
        raise UserError(str(exc)) from None
    for f in (args.superpoint, args.init) + ((args.val_cache,) if args.val_cache else ()):
        if not Path(f).is_file():
            raise UserError(f"missing input {f}; run the pipeline stage that writes it first")
    dom = p["pe"]["domain"]
    if args.val_cache:
        from deepfepe.features.correspondences import cache_mismatch

        wrong = cache_mismatch(p, args.val_cache, "superpoint", dom, "val")
        if wrong:
            raise UserError(f"--val-cache {args.val_cache} is not pe.domain's ({dom}) val-split SuperPoint cache of the "
                            f"current fe.extract settings: {wrong}")
    with stage_run(p, "e2e_train", args.variant, dom, variant=args.variant, seed=str(args.seed)) as tracked:
        try:
            train, val = read_image_pairs(p, dom, "train"), read_image_pairs(p, dom, "val")
        except ValueError as exc:
            raise UserError(str(exc)) from None
        # Only a run that validates its start reads the cache.
        start_val = read_pairs(args.val_cache) if args.val_cache and p["e2e"]["train"]["validate_start"] else None
        log = tracked.step_logger()
        summary = train_end_to_end(trainer_config(p, args.variant, args.seed), train, val, p["evaluation"], args.superpoint, args.init,
                                   args.out_dir, log, progress=not args.quiet, start_val=start_val)
        log.flush()
        adapted = adapt_deepf(p, args.variant, args.seed, args.out_dir, args.superpoint, log, progress=not args.quiet)
        log.flush()
        summary = choose_publication(summary, adapted, args.out_dir, args.superpoint, args.init, p["e2e"]["adapt"]["publish"])
        record_training(tracked, Path(args.out_dir), summary, len(train), len(val), ("superpoint.pt", "deepf.pt", "last.pt"))
        register_pose_model(tracked, p, args.variant, args.seed,
                             {"superpoint": Path(args.out_dir) / "superpoint.pt", "deepf": Path(args.out_dir) / "deepf.pt"})
    print(f"end-to-end {args.variant}: best step {summary['best_step']}: {summary['best']} ({summary['skipped_steps']} skipped steps)")
