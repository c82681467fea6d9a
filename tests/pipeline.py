"""Helpers for tests that run the Snakemake pipeline in a temporary copy of the project."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from tests.conftest import REPO

PROJECT_FILES = ("Snakefile", "params.yaml", "workflow", "dvc.yaml")


def env() -> dict[str, str]:
    """This environment without tracking overrides, with the venv's executables first, telemetry off."""
    e = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "DEEPFEPE_ROOT", "DEEPFEPE_FROM_DVC")}
    e["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{e.get('PATH', '')}"
    e.update(DVC_NO_ANALYTICS="1", MLFLOW_DISABLE_TELEMETRY="true")
    return e


def copy_project(dst: Path) -> Path:
    """The files a pipeline run needs (no data, no reports), copied into ``dst``."""
    for name in PROJECT_FILES:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, symlinks=False)
        else:
            shutil.copy2(src, dst / name)
    return dst


def snakemake(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``snakemake -c2 <args>`` in ``cwd`` (output captured)."""
    cmd = [sys.executable, "-m", "snakemake", "-c2", *args]
    return subprocess.run(cmd, cwd=cwd, env=env(), capture_output=True, text=True, timeout=1500)
