"""A stage reads only the parameters it declares: the recorder, the coverage rule, and a stage
command that reads an undeclared key failing under DEEPFEPE_STRICT_PARAMS=1."""
from __future__ import annotations

import copy
import json

import pytest

from deepfepe.commands.common import check_declared_reads, job_parameters
from deepfepe.errors import UserError
from deepfepe.param_reads import RecordingDict, covered, plain, undeclared

PARAMS = {"profile": "ci", "pe": {"train": {"lr": 1.0e-4, "steps": 10}, "model": {"width": 0.25}},
          "variants": {"A": {"pose": "deepf"}, "B": {"pose": "ransac"}}, "seeds": [0, 1]}


def test_lookups_are_recorded_by_dotted_path_and_the_data_stays_a_dict():
    p = RecordingDict(PARAMS)
    assert p["pe"]["train"]["lr"] == 1.0e-4
    assert p["variants"].get("C", "none") == "none"
    assert sorted(p["variants"]) == ["A", "B"]  # iterating keys reads no value
    assert p.reads == {"pe", "pe.train", "pe.train.lr", "variants", "variants.C"}
    assert isinstance(p, dict) and json.loads(json.dumps(p)) == PARAMS
    assert plain(p) == PARAMS and type(plain(p)["pe"]) is dict
    assert copy.deepcopy(p) == PARAMS and type(copy.deepcopy(p)) is dict


@pytest.mark.parametrize("read, ok", [
    ("pe.train.lr", True),       # under a declared key
    ("pe", True),                # on the way to one
    ("pe.model.width", False),   # beside it
    ("variants.A", True),
    ("variants.B.pose", False),
    ("profile", True),           # names folders and tags only
    ("seeds", False),
])
def test_a_read_is_covered_at_below_or_above_a_declared_key(read, ok):
    assert covered(read, ["pe.train", "variants.A"]) is ok


def test_undeclared_reads_name_each_subtree_once():
    assert undeclared({"pe", "pe.model", "pe.model.width", "pe.train.lr", "seeds"}, ["pe.train"]) == ["pe.model", "seeds"]


def test_an_undeclared_read_warns_and_fails_in_strict_mode(monkeypatch, capsys):
    p = RecordingDict(PARAMS)
    _ = p["pe"]["train"]["lr"], p["seeds"]
    monkeypatch.delenv("DEEPFEPE_STRICT_PARAMS", raising=False)
    check_declared_reads(p, "pe_train", ["pe"])
    assert "stage pe_train read parameters it does not declare in deepfepe/stages.py: seeds" in capsys.readouterr().err
    monkeypatch.setenv("DEEPFEPE_STRICT_PARAMS", "1")
    with pytest.raises(UserError, match="seeds"):
        check_declared_reads(p, "pe_train", ["pe"])
    check_declared_reads(p, "pe_train", ["pe", "seeds"])  # declared: silent


def test_declaring_a_job_reads_nothing_the_job_does_not_declare(default_params):
    """Finding a sequence's split scans every split's list: that is the declaration's lookup, so a
    render job of a test sequence has read only its own split (and what else it declares)."""
    p = RecordingDict(default_params)
    seq = default_params["domains"]["synth-kitti"]["splits"]["test"][0]
    declared, values = job_parameters(p, "render", {"domain": "synth-kitti", "seq": seq})
    assert "domains.synth-kitti.splits.test" in declared and "domains.synth-kitti.splits.train" not in declared
    assert values["domains.synth-kitti.splits.test"] == default_params["domains"]["synth-kitti"]["splits"]["test"]
    assert undeclared(p.reads, declared) == []
