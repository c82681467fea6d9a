"""Shared fixtures: the repository root and validated parameter sets."""
from __future__ import annotations

import copy
import os
import shutil
from pathlib import Path

import pytest

os.environ.setdefault("DVC_NO_ANALYTICS", "1")
os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def _default_params() -> dict:
    from deepfepe.config import load_params

    return load_params([REPO / "params.yaml"])


@pytest.fixture(scope="session")
def _ci_params() -> dict:
    from deepfepe.config import load_params

    return load_params([REPO / "params.yaml", REPO / "workflow/params/ci.yaml"])


@pytest.fixture
def default_params(_default_params) -> dict:
    """params.yaml, validated (a fresh deep copy per test)."""
    return copy.deepcopy(_default_params)


@pytest.fixture
def ci_params(_ci_params) -> dict:
    """params.yaml + the ci overlay, validated (a fresh deep copy per test)."""
    return copy.deepcopy(_ci_params)


@pytest.fixture(scope="session")
def ci_run(tmp_path_factory) -> Path:
    """The whole ci-profile pipeline (`snakemake -c2 reports/tables.tex`), once per session, in a copy.

    DEEPFEPE_TEST_CI_RUN=<dir> reuses (and brings up to date) an earlier run's copy instead: for
    iterating on the pipeline tests, never set in CI.
    """
    from tests.pipeline import copy_project, snakemake

    reuse = os.environ.get("DEEPFEPE_TEST_CI_RUN")
    if reuse and not Path(reuse).exists():
        work = copy_project(Path(reuse))
    elif reuse:
        work = Path(reuse)
        for name in ("Snakefile", "params.yaml", "dvc.yaml"):
            shutil.copy2(REPO / name, work / name)
        shutil.rmtree(work / "workflow")
        shutil.copytree(REPO / "workflow", work / "workflow")
    else:
        work = copy_project(tmp_path_factory.mktemp("pipeline"))
    r = snakemake(work, "reports/tables.tex", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    return work
