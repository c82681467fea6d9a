"""Untrusted files cannot run code: checkpoints load with weights_only, YAML through safe loaders,
and the documented MLflow UI listens on localhost only."""
from __future__ import annotations

import re

import pytest
import torch

from deepfepe.features.superpoint import SuperPoint
from deepfepe.errors import CheckpointError
from deepfepe.checkpoint_files import TrainState, load_checkpoint, save_checkpoint
from tests.conftest import REPO

SOURCES = [p for d in ("deepfepe", "benchmarks", "workflow") for p in (REPO / d).rglob("*") if p.suffix in (".py", ".smk")] + [REPO / "Snakefile"]


def test_sources_load_yaml_safely_and_torch_with_weights_only():
    bad = []
    for p in SOURCES:
        text = p.read_text()
        for m in re.finditer(r"yaml\.(load|unsafe_load|full_load)\([^)]*\)|torch\.load\([^)]*\)|\bpickle\b", text):
            if m.group(0).startswith("torch.load") and "weights_only=True" in m.group(0):
                continue
            if m.group(0).startswith("yaml.load(") and "Loader=_SafeLoader)" in m.group(0):
                continue  # deepfepe.config's libyaml safe loader, checked below
            bad.append(f"{p.relative_to(REPO)}: {m.group(0)}")
    assert bad == []
    import yaml

    from deepfepe import config

    assert config._SafeLoader in (yaml.SafeLoader, getattr(yaml, "CSafeLoader", None))
    with pytest.raises(yaml.YAMLError):  # a safe loader constructs no Python object
        config.safe_load("!!python/object/apply:os.system ['echo hi']")


class _Payload:
    """An object a pickle-based load would construct (and could run code through)."""

    def __reduce__(self):
        return (print, ("code ran",))


def test_checkpoint_with_an_arbitrary_object_is_refused(tmp_path):
    sp = SuperPoint(width=0.25)
    save_checkpoint(tmp_path / "ok.pt", sp, None, TrainState(), "h")
    load_checkpoint(tmp_path / "ok.pt", SuperPoint(width=0.25))  # a real checkpoint loads
    payload = torch.load(tmp_path / "ok.pt", weights_only=True)
    payload["state"] = _Payload()
    torch.save(payload, tmp_path / "evil.pt")
    with pytest.raises(CheckpointError, match="evil.pt is unreadable"):
        load_checkpoint(tmp_path / "evil.pt", SuperPoint(width=0.25))


def test_documented_mlflow_ui_binds_to_localhost():
    readme = (REPO / "README.md").read_text()
    cmds = [ln for ln in readme.splitlines() if ln.strip().startswith("mlflow ui")]
    assert cmds and all("--host 127.0.0.1" in c for c in cmds)
