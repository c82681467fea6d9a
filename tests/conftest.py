"""Shared fixtures: the repository root and validated parameter sets."""
from __future__ import annotations

import copy
import os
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
    """The whole ci-profile pipeline (`snakemake -c2 reports/tables.tex`) from clean, once per
    session, in a git + DVC checkout (tests.pipeline.ci_checkout) whose dvc.lock the run records.

    Tests that change or rerun anything work on copies. DEEPFEPE_TEST_CI_RUN=<dir> reuses (and
    brings up to date) an earlier run's checkout instead: for iterating on the pipeline tests,
    never set in CI.
    """
    from tests.pipeline import ci_checkout, snakemake

    reuse = os.environ.get("DEEPFEPE_TEST_CI_RUN")
    work = ci_checkout(Path(reuse) if reuse else tmp_path_factory.mktemp("pipeline"))
    r = snakemake(work, "reports/tables.tex", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    if reuse:  # a run with nothing to do skips `onsuccess`, which records dvc.lock
        from deepfepe.dvc_yaml import record_in_dvc

        record_in_dvc(["params.yaml", "workflow/params/ci.yaml"], root=work)
    return work


@pytest.fixture
def one_thread():
    """torch on one thread for the test (float32 sums that depend on the thread count), restored after."""
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture
def keep_thread_settings():
    """deepfepe.cli.main() sets torch / OpenCV thread counts (and OMP/MKL_NUM_THREADS) for the
    process; restore them for the tests that follow (some compare float32 results that depend on
    the thread count). Modules that call main() use it for every test."""
    import os

    import cv2
    import torch

    n_torch, n_cv = torch.get_num_threads(), cv2.getNumThreads()
    env = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    yield
    torch.set_num_threads(n_torch)
    cv2.setNumThreads(n_cv)
    for k, v in env.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v


def run_cli(argv: list[str], capsys) -> tuple[int, str, str]:
    """Run the `deepfepe` CLI in-process; (exit status, stdout, stderr)."""
    from deepfepe.cli import main

    try:
        main(argv)
        code = 0
    except SystemExit as exc:
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    out, err = capsys.readouterr()
    return code, out, err


def load_benchmark(name: str):
    """The module of ``benchmarks/<name>.py`` (benchmarks/ is not a package)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod
