"""benchmarks/run_all.py --only: re-running some benchmarks keeps the other recorded sections."""
from __future__ import annotations

from tests.conftest import load_benchmark


def _run_all():
    return load_benchmark("run_all")


def test_recorded_sections_are_kept_with_their_date(tmp_path):
    old = tmp_path / "micro.md"
    old.write_text("## Micro-benchmarks\n\nMeasured 2026-01-02 on vm; printed by run_all.\n\n"
                   "### render\n\n```\n6.8 frames/s\n```\n\n### scaling\n\nMeasured 2026-03-04 here.\n\n```\n1x 325 s\n```\n")
    sections = _run_all()._sections(old)
    assert list(sections) == ["render", "scaling"]
    # A section from the older layout gets the file's one date line; a dated one keeps its own.
    assert sections["render"] == "### render\n\nMeasured 2026-01-02 on vm; printed by run_all.\n\n```\n6.8 frames/s\n```\n"
    assert sections["scaling"] == "### scaling\n\nMeasured 2026-03-04 here.\n\n```\n1x 325 s\n```\n"
    assert "Measured 2026-01-02" not in sections["scaling"]
    assert _run_all()._sections(tmp_path / "missing.md") == {}
