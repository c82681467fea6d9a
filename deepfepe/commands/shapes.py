"""`deepfepe shapes`: generate one split of the synthetic-shapes dataset."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import check_choice, load_params, stage_run

SUMMARY = "generate one split of the synthetic-shapes dataset"
DESCRIPTION = ("Reads: params fe.shapes.\n"
               "Writes: --out (HDF5: images, keypoints, primitive labels).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--split", required=True)
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.train.fe_stages import run_shapes

    p = load_params(args)
    check_choice(args.split, ["train", "val", "test"], "split")
    with stage_run(p, "shapes", "none", "shapes", split=args.split) as tracked:
        n = run_shapes(p, args.split, args.out)
        tracked.log_metrics({"images": n})
    print(f"wrote {n} shapes images to {args.out}")
