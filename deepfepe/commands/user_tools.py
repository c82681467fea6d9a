"""Argument parsing shared by the user tools (estimate, trajectory, kitti-metric): intrinsics,
segment lengths, and running from any folder against the project's parameters."""
from __future__ import annotations

import argparse
import contextlib
import math
import os
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from deepfepe.errors import UserError

# The checkout this package runs from (an editable install): its params.yaml names the pipeline's
# data folders relative to it.
PROJECT_ROOT = Path(__file__).resolve().parents[2]


def parse_intrinsics(text: str) -> np.ndarray:
    """``--intrinsics`` "fx,fy,cx,cy" -> K (3, 3)."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"--intrinsics: expected four numbers fx,fy,cx,cy, got {text!r}") from None
    if len(vals) != 4 or not all(np.isfinite(vals)) or vals[0] <= 0 or vals[1] <= 0:
        raise UserError(f"--intrinsics: expected fx,fy,cx,cy with fx, fy > 0, got {text!r}")
    fx, fy, cx, cy = vals
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])


def parse_lengths(text: str) -> list[float]:
    """``--lengths`` "100,200" -> [100.0, 200.0]: positive numbers of metres."""
    try:
        lengths = [float(x) for x in text.split(",")]
    except ValueError:
        raise UserError(f"--lengths must be comma-separated numbers of metres, e.g. 100,200,400; got {text!r}") from None
    if not all(math.isfinite(v) and v > 0 for v in lengths):
        raise UserError(f"--lengths must be positive (metres); got {text!r}")
    return lengths


@contextlib.contextmanager
def in_folder(folder: Path) -> Iterator[None]:
    """The current folder set to ``folder`` for the block (contextlib.chdir needs Python 3.11)."""
    before = Path.cwd()
    os.chdir(folder)
    try:
        yield
    finally:
        os.chdir(before)


def project_folder(args: argparse.Namespace, path_args: Sequence[str]) -> Path:
    """Let a user tool run from any folder: the path arguments ``path_args`` and the parameter
    files become absolute (against the current folder), and the folder of the first parameter file
    is returned: the relative data paths in the parameters point there. Without ``--configfile``
    and without a params.yaml here, the parameters are the project's own (``PROJECT_ROOT``)."""
    for name in path_args:
        if getattr(args, name, None):
            setattr(args, name, str(Path(getattr(args, name)).resolve()))
    files = [Path(f) for f in args.configfile]
    if args.configfile == ["params.yaml"] and not files[0].is_file():
        if not (PROJECT_ROOT / "params.yaml").is_file():
            raise UserError(f"no params.yaml in {Path.cwd()} nor in the project folder {PROJECT_ROOT}; "
                            "pass --configfile with the pipeline's parameter files")
        files = [PROJECT_ROOT / "params.yaml"]
    files = [f.resolve() for f in files]
    args.configfile = [str(f) for f in files]
    return files[0].parent


def checkpoint_flags(sp: argparse.ArgumentParser) -> None:
    """--checkpoint / --superpoint of the user tools that run a variant's networks."""
    sp.add_argument("--checkpoint", help="DeepF checkpoint (default: the pipeline's for the variant)")
    sp.add_argument("--superpoint", help="SuperPoint checkpoint (default: the pipeline's for the variant)")
