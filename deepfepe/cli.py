"""`deepfepe <command> ...`: discovery and dispatch of the commands in :mod:`deepfepe.commands`.

Stage commands are thin: parse arguments, load and validate parameters, call the library, write
outputs atomically. Snakemake rules call exactly these commands.
"""
from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys
from types import ModuleType
from typing import Any, Sequence

from deepfepe import package_version
from deepfepe.commands import COMMANDS, module_name
from deepfepe.errors import UserError
from deepfepe.memory import keep_freed_memory

CONFIG_HELP = ("parameter files merged in order (default: params.yaml); the same files Snakemake takes "
               "with --configfile, e.g. params.yaml workflow/params/ci.yaml")


def command_module(command: str) -> ModuleType:
    """The module of ``deepfepe <command>``."""
    if command not in COMMANDS:
        raise KeyError(f"no deepfepe command {command!r}; the commands are {', '.join(COMMANDS)}")
    return importlib.import_module(module_name(command))


def user_tools() -> tuple[str, ...]:
    """The commands a user runs by hand; every other one is a pipeline stage that Snakemake runs."""
    return tuple(c for c in COMMANDS if getattr(command_module(c), "USER_TOOL", False))


def _threads(n: int, command: str = "") -> None:
    """Hold torch and OpenCV to the job's thread budget (Snakemake's `threads`).

    Commands with ``NEEDS_TORCH = False`` leave torch unimported; should they import it anyway,
    it starts with at most ``n`` threads from OMP_NUM_THREADS.
    """
    n = max(1, n)
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = str(n)
    needs_torch = getattr(command_module(command), "NEEDS_TORCH", True) if command in COMMANDS else True
    if needs_torch or "torch" in sys.modules:
        import torch

        torch.set_num_threads(n)
    import cv2

    cv2.setNumThreads(n)


def _grouped_help(summaries: dict[str, str], tools: Sequence[str]) -> str:
    """The top-level help's command list: pipeline stages first, then the user tools."""
    width = max(map(len, summaries)) + 2
    lines = ["pipeline stages (Snakemake and `dvc repro` run these):"]
    lines += [f"  {n:<{width}}{summaries[n]}" for n in summaries if n not in tools]
    lines += ["", "user tools:"]
    lines += [f"  {n:<{width}}{summaries[n]}" for n in summaries if n in tools]
    lines += ["", "`deepfepe <command> --help` says what a command reads and writes."]
    return "\n".join(lines)


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="deepfepe", description="DeepFEPE ablation pipeline: stage commands and user tools.",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--version", action="version", version=f"%(prog)s {package_version()}")
    sub = ap.add_subparsers(dest="command", required=True, metavar="<command>")
    summaries: dict[str, str] = {}
    for name in COMMANDS:
        mod = command_module(name)
        summaries[name] = mod.SUMMARY
        # No help= to argparse: its flat list would repeat the grouped one in the epilog.
        sp = sub.add_parser(name, description=mod.DESCRIPTION, formatter_class=argparse.RawDescriptionHelpFormatter)
        if getattr(mod, "STANDARD_FLAGS", True):
            sp.add_argument("--configfile", nargs="+", default=["params.yaml"], metavar="FILE", help=CONFIG_HELP)
            sp.add_argument("--threads", type=int, default=int(os.environ.get("DEEPFEPE_THREADS", "1")),
                            help="CPU threads (torch, OpenCV)")
            sp.add_argument("--quiet", action="store_true", help="no progress bar")
        else:
            sp.set_defaults(threads=1)
        mod.add_arguments(sp)
        sp.set_defaults(func=mod.run)
    ap.epilog = _grouped_help(summaries, user_tools())
    return ap


def _terminated(signum: int, frame: Any) -> None:
    raise SystemExit(128 + signum)


def main(argv: Sequence[str] | None = None) -> None:
    from deepfepe.config import ConfigError
    from deepfepe.errors import CacheError, CheckpointError, KittiLayoutError, LabelsFileError, ShapesFileError

    args = build_parser().parse_args(argv)
    # A terminated job (Snakemake stopping on Ctrl-C or an error, Slurm's scancel) unwinds like
    # Ctrl-C, so the writers remove their temporary files instead of leaving them behind.
    signal.signal(signal.SIGTERM, _terminated)
    keep_freed_memory()  # before the first large tensor: speed only (deepfepe/memory.py)
    try:
        _threads(args.threads, args.command)
        args.func(args)
    except (UserError, ConfigError, CacheError, KittiLayoutError, FileNotFoundError, ShapesFileError, CheckpointError,
            LabelsFileError) as exc:
        print(f"deepfepe {args.command}: error: {exc}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        print(f"deepfepe {args.command}: interrupted; nothing unfinished was kept under its final name "
              "(a training job resumes from its last checkpoint when rerun)", file=sys.stderr)
        sys.exit(130)
    except SystemExit as exc:
        if exc.code == 128 + signal.SIGTERM:
            print(f"deepfepe {args.command}: terminated; nothing unfinished was kept under its final name "
                  "(a training job resumes from its last checkpoint when rerun)", file=sys.stderr)
        raise


if __name__ == "__main__":
    main()
