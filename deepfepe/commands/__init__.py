"""One module per `deepfepe` command, beside nothing else: ``deepfepe.commands.<name>`` (dashes as
underscores) holds the command's ``SUMMARY``, ``DESCRIPTION``, ``add_arguments(parser)`` and
``run(args)``, and may set

- ``USER_TOOL = True`` for a command a user runs by hand (every other one is a pipeline stage);
- ``NEEDS_TORCH = False`` for one that runs no network (torch stays unimported);
- ``STANDARD_FLAGS = False`` for one without --configfile, --threads and --quiet.

A command imports what it drives inside ``run``, so building the parser stays cheap and each
stage's source files (deepfepe.code_deps) are the ones its ``run`` reaches.

Adding a command: its module here and its name in ``COMMANDS``.
"""
from __future__ import annotations

# In the order `deepfepe --help` lists them: the pipeline's stages, then the user tools.
COMMANDS: tuple[str, ...] = (
    "render", "cache", "shapes", "magicpoint", "ha-labels", "superpoint", "evaluate", "diagnose", "pe-train",
    "e2e-train", "vo", "correspondences", "tables", "summary", "paper-figures", "keypoint-distribution",
    "benchmarks-report", "figures", "keypoint-figure", "mlflow-init",
    "runs", "dvc-yaml", "estimate", "trajectory", "convert-apolloscape", "kitti-metric",
)


def module_name(command: str) -> str:
    """``pe-train`` -> ``deepfepe.commands.pe_train``."""
    return f"{__name__}.{command.replace('-', '_')}"
