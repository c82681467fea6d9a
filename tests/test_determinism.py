"""Determinism: two full ci-profile runs from clean on CPU, with the same seeds and the same threads
per job, write byte-identical tables, metrics, bootstrap table and summary.

The first run is the session's `ci_run`. Where the single-node Slurm test can run (CI, as root with
apt-get), its run through `--executor slurm` is the second run from clean and it compares the same
files (tests/test_slurm.py); a third full run here would only repeat it. Elsewhere this test makes
the second run locally.
"""
from __future__ import annotations

import pytest

from tests.pipeline import copy_project, snakemake
from tests.test_slurm import REPORTS, setup_possible

pytestmark = pytest.mark.slow


def test_two_runs_from_clean_write_byte_identical_reports(request, tmp_path):
    if setup_possible():
        pytest.skip("the Slurm test's run from clean is the second run here (tests/test_slurm.py)")
    ci_run = request.getfixturevalue("ci_run")
    work = copy_project(tmp_path / "second")
    r = snakemake(work, "reports/tables.tex", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    for name in REPORTS:
        assert (work / name).read_bytes() == (ci_run / name).read_bytes(), name
