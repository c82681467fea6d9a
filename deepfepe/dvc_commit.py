"""``dvc commit`` with each parameter file parsed once: ``python -m deepfepe.dvc_commit [dvc commit args]``.

DVC reads a stage's parameter values by parsing the whole parameter file again for every stage
that lists it, with ruamel.yaml's pure-Python parser, and once more for the stage's run-cache
entry. For the default profile's 84 stages that was 249 parses of params.yaml, about 15 of the
34 s that recording a pipeline run in dvc.lock took at its end (deepfepe.dvc_yaml.record_in_dvc).
During a commit no parameter file changes, so each (path, modification time, size) is parsed once
here and every reader gets its own deep copy; dvc.lock comes out byte for byte the same
(tests/test_dvc_pipeline.py compares it with plain ``dvc commit``'s).

The memo replaces ``dvc.dependency.param.load_path``, the name DVC's parameter dependencies read
files with (DVC 3). Should a DVC release stop using it, the commit is as slow as plain
``dvc commit`` and still correct.
"""
from __future__ import annotations

import copy
import os
import sys
from typing import Any, Callable

Loader = Callable[..., Any]


def memoised(load: Loader) -> Loader:
    """``load(path, fs, **kwargs)`` parsed once per (path, mtime, size, kwargs); a deep copy each call."""
    memo: dict[tuple[Any, ...], Any] = {}

    def load_once(path, fs, **kwargs):
        try:
            st = os.stat(path)
        except OSError:  # not a local file (or missing): DVC's own error handling applies
            return load(path, fs, **kwargs)
        key = (os.fspath(path), st.st_mtime_ns, st.st_size, repr(sorted(kwargs.items())))
        if key not in memo:
            memo[key] = load(path, fs, **kwargs)
        return copy.deepcopy(memo[key])

    return load_once


def main(argv: list[str] | None = None) -> int:
    """Run ``dvc commit <argv>`` in this process with the memoised parameter reads; its exit code."""
    import dvc.dependency.param as param
    from dvc.cli import main as dvc_main

    param.load_path = memoised(param.load_path)
    return int(dvc_main(["commit", *(sys.argv[1:] if argv is None else argv)]) or 0)


if __name__ == "__main__":
    sys.exit(main())
