"""`deepfepe convert-apolloscape`: ApolloScape road folder to the KITTI odometry layout."""
from __future__ import annotations

import argparse
import json
import re
import sys

from deepfepe.errors import UserError

SUMMARY = "ApolloScape road folder to the KITTI odometry layout"
DESCRIPTION = ("Reads: SRC, one ApolloScape road folder: image/<day>/<Record>/Camera N/*.jpg with\n"
               "pose/<day>/<Record>/Camera N.txt (self-localization; rows: name roll,pitch,yaw,x,y,z), or\n"
               "ColorImage/<Record>/Camera N/*.jpg with Pose/<Record>/Camera N/pose.txt (rows: 4x4 camera-to-world, name).\n"
               "Writes: DST/sequences/XX/image_2/NNNNNN.png, calib.txt (the camera's intrinsics, scaled to the written\n"
               "size, as P0 and P2), times.txt; DST/poses/XX.txt (KITTI convention, relative to the first frame);\n"
               "DST/mapping.json (sequence -> record). One sequence per record; images without a pose are reported\n"
               "and left out.")
USER_TOOL = True  # run by hand; every other command is a pipeline stage


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("src", help="an ApolloScape road folder, e.g. .../Road11")
    sp.add_argument("dst", help="the KITTI-layout root to write (point a disk domain's root at it)")
    sp.add_argument("--camera", type=int, default=5, help="camera number (default 5, the paper's)")
    sp.add_argument("--records", nargs="+", help="records to convert, e.g. Record001 Record002 (default: all)")
    sp.add_argument("--resize", help="write the images at WIDTHxHEIGHT, e.g. 800x600 (default: their own size)")


def parse_resize(text: str) -> tuple[int, int]:
    """``--resize`` "800x600" (width x height) -> (h, w)."""
    m = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not m or int(m.group(1)) < 16 or int(m.group(2)) < 16:
        raise UserError(f"--resize: expected WIDTHxHEIGHT in pixels (each at least 16), e.g. 800x600; got {text!r}")
    return int(m.group(2)), int(m.group(1))


def run(args: argparse.Namespace) -> None:
    from deepfepe.sequences.apolloscape import ApolloScapeError, convert
    from deepfepe.progress import progress_bar

    resize = parse_resize(args.resize) if args.resize else None
    bar = progress_bar(None, "convert-apolloscape", enabled=not args.quiet)
    try:
        mapping = convert(args.src, args.dst, camera=args.camera, records=args.records, resize=resize,
                          progress=lambda n, rec: bar.update(1))
    except ApolloScapeError as exc:
        raise UserError(str(exc)) from None
    finally:
        bar.close()
    for seq, m in mapping.items():
        if m["missing_poses"]:
            print(f"sequence {seq} ({m['record']}): {len(m['missing_poses'])} image(s) without a pose left out, e.g. "
                  f"{', '.join(m['missing_poses'][:3])}", file=sys.stderr)
    print(json.dumps({"dst": args.dst, "sequences": {s: {k: m[k] for k in ("record", "frames", "size", "intrinsics")}
                                                     for s, m in mapping.items()},
                      "missing_poses": sum(len(m["missing_poses"]) for m in mapping.values())}, indent=2))
