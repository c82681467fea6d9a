"""`deepfepe kitti-metric`: KITTI odometry metric between two KITTI pose files."""
from __future__ import annotations

import argparse
import json

from deepfepe.commands.user_tools import parse_lengths
from deepfepe.errors import UserError

SUMMARY = "KITTI odometry metric between two KITTI pose files"
DESCRIPTION = ("Reads: GT_POSES and EST_POSES (KITTI poses/XX.txt format, same number of rows).\n"
               "Prints: JSON with t_err_percent, r_err_deg_per_100m, num_segments, per-length values.")
USER_TOOL = True  # run by hand; every other command is a pipeline stage
STANDARD_FLAGS = False  # no parameters, threads or progress bar


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("gt_poses")
    sp.add_argument("est_poses")
    sp.add_argument("--lengths", default="", help="comma-separated segment lengths in metres (default 100,...,800)")
    sp.add_argument("--step", type=int, default=10, help="frames between segment starts")
    sp.add_argument("--no-align", action="store_true", help="skip the Sim(3) Umeyama alignment")


def run(args: argparse.Namespace) -> None:
    from deepfepe.sequences.kitti_poses import KittiFormatError
    from deepfepe.evaluate.odometry import kitti_metric_files

    lengths = parse_lengths(args.lengths) if args.lengths else None
    kw = {"lengths": lengths} if lengths else {}
    try:
        m = kitti_metric_files(args.gt_poses, args.est_poses, step=args.step, align=not args.no_align, **kw)
    except (KittiFormatError, ValueError) as exc:
        raise UserError(str(exc)) from None
    m = {k: v for k, v in m.items() if k != "per_length"} | {"per_length": {f"{k:g}": v for k, v in m["per_length"].items()}}
    print(json.dumps(m, indent=2, default=float))
