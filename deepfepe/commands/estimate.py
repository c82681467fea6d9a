"""`deepfepe estimate`: relative pose of any image pair."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from deepfepe.commands.common import check_choice, load_params, unrecorded
from deepfepe.commands.user_tools import checkpoint_flags, in_folder, parse_intrinsics, project_folder
from deepfepe.errors import UserError

SUMMARY = "relative pose of any image pair"
DESCRIPTION = ("Reads: two images (any size, colour or grey, any format OpenCV decodes) and, for learned variants,\n"
               "the pipeline's checkpoints (or --checkpoint / --superpoint); learned variants resize both images to\n"
               "about the pixel count of their training frames, keeping the aspect ratio, and scale the intrinsics\n"
               "with them.\n"
               "Prints: JSON with R (3x3), t (unit 3-vector), rotation angle and vector (deg), keypoint/match/inlier\n"
               "counts, the resolution used and a summary of DeepF's weights.\n"
               "Convention: X2 = R X1 + t, i.e. R, t map points from camera-1 to camera-2 coordinates.\n"
               "Exit status 3 when no pose could be estimated.")
USER_TOOL = True  # run by hand; every other command is a pipeline stage
DEFAULT_VARIANT = "Sp-Df-fp-end"


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("image1")
    sp.add_argument("image2")
    sp.add_argument("--intrinsics", required=True, help="fx,fy,cx,cy in pixels of both images (of image 1 with --intrinsics2)")
    sp.add_argument("--intrinsics2", help="fx,fy,cx,cy of image 2 when its camera differs (e.g. a rectified stereo pair's right view)")
    sp.add_argument("--variant", default=None, help=f"any variant of params.yaml (default: {DEFAULT_VARIANT})")
    sp.add_argument("--model", help="a registered model instead of the pipeline's checkpoints, e.g. models:/deepfepe@best "
                                    "or models:/deepfepe@default-Sp-Df-fp-end-seed0 (deepfepe/registry.py)")
    checkpoint_flags(sp)
    sp.add_argument("--plot", help="write a PNG of the matches and epipolar lines here")


def run(args: argparse.Namespace) -> None:
    from deepfepe.sequences.kitti import KittiLayoutError, read_image
    from deepfepe.estimate import EstimateError, estimate_pair, plot_estimate

    project = project_folder(args, ("image1", "image2", "plot", "checkpoint", "superpoint"))
    K = parse_intrinsics(args.intrinsics)
    K2 = parse_intrinsics(args.intrinsics2) if args.intrinsics2 else None
    with in_folder(project):  # the checkpoints and training frames the parameters name
        if args.model:
            from deepfepe.registry import ModelError, model_files

            if args.checkpoint or args.superpoint:
                raise UserError("--model brings its own networks: leave out --checkpoint and --superpoint")
            try:
                spec, p, files = model_files(args.model)
            except ModelError as exc:
                raise UserError(str(exc)) from None
            if spec["kind"] != "pose":
                raise UserError(f"--model {args.model} is a {spec['kind']} model, not a pose model (models:/deepfepe@...)")
            if args.variant and args.variant != spec["variant"]:
                raise UserError(f"--model {args.model} is variant {spec['variant']}, not --variant {args.variant}")
            variant, superpoint, deepf = spec["variant"], files.get("superpoint"), files.get("deepf")
        else:
            p = load_params(args)
            variant, superpoint, deepf = args.variant or DEFAULT_VARIANT, args.superpoint, args.checkpoint
            check_choice(variant, list(unrecorded(p)["variants"]), "variant")
        try:
            img1, img2 = read_image(Path(args.image1)), read_image(Path(args.image2))
            result = estimate_pair(p, variant, img1, img2, K, superpoint=superpoint, deepf=deepf, K2=K2)
        except (KittiLayoutError, EstimateError) as exc:
            raise UserError(str(exc)) from None
        if args.model:
            result["model"] = args.model
    if args.plot:
        plot_estimate(result, args.plot)
    print(json.dumps({k: v for k, v in result.items() if not k.startswith("_")}, indent=2))
    if not result["ok"]:
        print(f"estimation failed: {result['matches']} matches (need at least 8 consistent ones)", file=sys.stderr)
        sys.exit(3)
