"""`deepfepe ha-labels`: homography-adaptation pseudo-labels for the frames of a split."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import check_choice, load_params, stage_run, unrecorded

SUMMARY = "homography-adaptation pseudo-labels for the frames of a split"
DESCRIPTION = ("Reads: --model (MagicPoint), the domain's frames, params fe.adaptation, fe.homography, fe.precision.\n"
               "Writes: --out (HDF5: keypoints per frame).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--domain", required=True)
    sp.add_argument("--split", required=True)
    sp.add_argument("--model", required=True)
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_ha_labels

    p = load_params(args)
    check_choice(args.domain, list(unrecorded(p)["domains"]), "domain")
    with stage_run(p, "ha_labels", "magicpoint", args.domain, domain=args.domain, split=args.split) as tracked:
        n = run_ha_labels(p, args.domain, args.split, args.model, args.out, progress=not args.quiet)
        tracked.log_metrics({"frames": n})
    print(f"wrote pseudo-labels of {n} frames to {args.out}")
