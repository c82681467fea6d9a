"""deepfepe.dvc_commit: the parameter-file memo under `dvc commit` (the same values, parsed once)."""
from __future__ import annotations

import os

import yaml

from deepfepe.dvc_commit import memoised


def test_a_parameter_file_is_parsed_once_and_every_reader_gets_its_own_copy(tmp_path):
    f = tmp_path / "params.yaml"
    f.write_text("a: {b: [1, 2]}\n")
    calls = []

    def load(path, fs, **kwargs):
        calls.append((path, kwargs))
        return yaml.safe_load(open(path))

    load_once = memoised(load)
    first = load_once(str(f), None)
    first["a"]["b"].append(3)  # a reader that edits what it got must not change what the next one gets
    assert load_once(str(f), None) == {"a": {"b": [1, 2]}}
    assert len(calls) == 1
    assert load_once(str(f), None, typ="safe") == {"a": {"b": [1, 2]}} and len(calls) == 2  # other loader options

    f.write_text("a: {b: [1, 2, 3, 4]}\n")  # another size: parsed again
    os.utime(f, ns=(1, 1))
    assert load_once(str(f), None) == {"a": {"b": [1, 2, 3, 4]}} and len(calls) == 3


def test_a_missing_file_is_left_to_the_loader(tmp_path):
    def load(path, fs, **kwargs):
        raise FileNotFoundError(path)

    try:
        memoised(load)(str(tmp_path / "none.yaml"), None)
    except FileNotFoundError as exc:
        assert "none.yaml" in str(exc)
    else:
        raise AssertionError("the loader's error was swallowed")


def test_dvc_parses_yaml_with_ruamels_c_parser_into_the_same_data():
    """ruamel.yaml.clib is installed, so the safe loader DVC reads dvc.yaml and dvc.lock with uses
    the C parser; on the project's own files it gives what the pure-Python parser gives."""
    from pathlib import Path

    from ruamel.yaml import YAML
    from ruamel.yaml.clib._ruamel_yaml import CParser

    from dvc.utils.serialize._yaml import parse_yaml

    assert YAML(typ="safe").Parser is CParser
    root = Path(__file__).resolve().parents[1]
    for name in ("dvc.yaml", "dvc.lock"):
        text = (root / name).read_text()
        fast = parse_yaml(text, name)
        assert fast == YAML(typ="safe", pure=True).load(text) and len(fast["stages"]) >= 80
