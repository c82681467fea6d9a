"""Determinism: two full ci-profile runs from clean on CPU, with the same seeds and the same threads
per job, write byte-identical tables, metrics, bootstrap table and summary.

The first run is the session's `ci_run`. The single-node Slurm test's run through `--executor slurm`
(tests/test_slurm.py) is a second run from clean and compares the same files, so a third full run
here would only repeat it. This test leaves the comparison to it only where that test is sure to
make the comparison or fail: DEEPFEPE_TEST_SLURM=1 (set by .ci/run, where it turns every reason
the cluster could not be set up into a failure, not a skip) and the Slurm test selected in this
session (not deselected by `-m "not slurm"`, `-k` or a narrower path). Everywhere else, including
a root machine with apt-get but without DEEPFEPE_TEST_SLURM=1 (where the Slurm test may skip),
this test makes the second run locally: determinism is always checked by one of the two.
"""
from __future__ import annotations

import os
from pathlib import Path

import pytest

import tests.test_slurm
from tests.pipeline import copy_project, snakemake
from tests.test_slurm import REPORTS

pytestmark = pytest.mark.slow

SLURM_RUN = "test_ci_profile_through_slurm_equals_the_local_run"  # in tests/test_slurm.py


def slurm_test_compares_or_fails(session: pytest.Session) -> bool:
    """DEEPFEPE_TEST_SLURM=1 (the Slurm test cannot skip) and the Slurm run is selected here."""
    if os.environ.get("DEEPFEPE_TEST_SLURM") != "1":
        return False
    module = Path(tests.test_slurm.__file__).resolve()
    return any(Path(item.path).resolve() == module and item.name == SLURM_RUN for item in session.items)


def test_two_runs_from_clean_write_byte_identical_reports(request, tmp_path):
    if slurm_test_compares_or_fails(request.session):
        pytest.skip("the Slurm test's run from clean is the second run here (tests/test_slurm.py, DEEPFEPE_TEST_SLURM=1)")
    ci_run = request.getfixturevalue("ci_run")
    work = copy_project(tmp_path / "second")
    r = snakemake(work, "reports/tables.tex", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    for name in REPORTS:
        assert (work / name).read_bytes() == (ci_run / name).read_bytes(), name
