"""`deepfepe trajectory`: visual odometry over a folder of images or a video."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from deepfepe.commands.common import check_choice, load_params, unrecorded
from deepfepe.commands.user_tools import checkpoint_flags, in_folder, parse_intrinsics, parse_lengths, project_folder
from deepfepe.errors import UserError

SUMMARY = "visual odometry over a folder of images or a video"
DESCRIPTION = ("Reads: SOURCE, a folder of images (sorted by file name) or a video file OpenCV decodes, all frames of\n"
               "one size from one camera; for learned variants the pipeline's checkpoints (or --checkpoint / --superpoint).\n"
               "Each consecutive pair gets the variant's relative pose (as `deepfepe estimate`), and the poses are chained\n"
               "with unit steps (--step-m metres); a failed pair counts as no rotation and one step straight ahead,\n"
               "the rule of the vo stage.\n"
               "Writes: --out (KITTI poses, camera-to-world, 12 numbers a row), --pairs (CSV: per-pair matches, inliers,\n"
               "failed; default: --out with .pairs.csv), --plot (top view). Prints: JSON summary, and with --gt the\n"
               "KITTI metric after Sim(3) alignment (segment lengths and step of evaluation.vo unless given).")
USER_TOOL = True  # run by hand; every other command is a pipeline stage


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("source", help="folder of images or a video file")
    sp.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy in pixels of the frames")
    sp.add_argument("--variant", default="Si-Ran", help="any variant of params.yaml (default: Si-Ran)")
    sp.add_argument("--out", default="trajectory.txt", help="KITTI pose file to write (default: trajectory.txt)")
    sp.add_argument("--pairs", help="per-pair CSV to write (default: --out with the suffix .pairs.csv)")
    sp.add_argument("--plot", help="write a PNG top view here")
    sp.add_argument("--step-m", type=float, default=1.0, help="metres per step (default 1: unit steps)")
    sp.add_argument("--gt", help="ground-truth KITTI pose file of the same frames: print the KITTI metric")
    sp.add_argument("--lengths", default="", help="with --gt: comma-separated segment lengths in metres")
    sp.add_argument("--step", type=int, default=0, help="with --gt: frames between segment starts")
    checkpoint_flags(sp)


def run(args: argparse.Namespace) -> None:
    from deepfepe.sequences.kitti_poses import KittiFormatError, read_kitti_poses, write_kitti_poses
    from deepfepe.estimate import EstimateError
    from deepfepe.evaluate.odometry import kitti_metric
    from deepfepe.io import atomic_path
    from deepfepe.trajectory import TrajectoryError, plot_trajectory, run_trajectory

    project = project_folder(args, ("source", "out", "plot", "pairs", "gt", "checkpoint", "superpoint"))
    K = parse_intrinsics(args.intrinsics)
    lengths = parse_lengths(args.lengths) if args.lengths else None
    gt = None
    if args.gt:
        try:
            gt = read_kitti_poses(args.gt)
        except KittiFormatError as exc:
            raise UserError(str(exc)) from None
    with in_folder(project):
        p = load_params(args)
        check_choice(args.variant, list(unrecorded(p)["variants"]), "variant")
        try:
            res = run_trajectory(p, args.variant, args.source, K, superpoint=args.superpoint, deepf=args.checkpoint,
                                 step_m=args.step_m, progress=not args.quiet)
        except (TrajectoryError, EstimateError) as exc:
            raise UserError(str(exc)) from None
    vo = p["evaluation"]["vo"]
    metric = None
    if gt is not None:
        if len(gt) != res["n_frames"]:
            raise UserError(f"--gt {args.gt} has {len(gt)} poses, the sequence {res['n_frames']} frames")
        try:
            m = kitti_metric(gt, res["poses"], lengths=lengths or vo["lengths_m"], step=args.step or int(vo["step_frames"]), align=True)
        except ValueError as exc:
            raise UserError(f"KITTI metric: {exc} (shorter --lengths fit shorter sequences)") from None
        metric = {"t_err_percent": float(m["t_err_percent"]), "r_err_deg_per_100m": float(m["r_err_deg_per_100m"]),
                  "num_segments": int(m["num_segments"])}
    write_kitti_poses(args.out, res["poses"])
    pairs_path = args.pairs or str(Path(args.out).with_suffix(".pairs.csv"))
    with atomic_path(pairs_path, suffix=".csv") as tmp:
        res["pairs"].to_csv(tmp, index=False)
    if args.plot:
        plot_trajectory(res["poses"], args.plot, gt, title=f"{args.variant}: {res['n_frames']} frames")
    inl = res["pairs"]["inliers"]
    print(json.dumps({"variant": args.variant, "frames": res["n_frames"], "failed_pairs": res["n_failed"],
                      "failed_rule": "a failed pair counts as no rotation and one step straight ahead (as the vo stage)",
                      "step_m": args.step_m, "inliers": {"mean": float(inl.mean()), "min": int(inl.min())},
                      "resolution": res["resolution"], "poses": args.out, "pairs": pairs_path, "plot": args.plot,
                      "kitti_metric": metric}, indent=2))
