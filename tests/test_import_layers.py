"""Imports point one way: cli -> commands / user tools -> train / evaluate / report -> features /
pose -> geometry / data -> shared plumbing. Read from the source (lazy imports inside functions
count), so a new upward import fails here before it makes a cycle."""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

from tests.conftest import REPO

PACKAGE = REPO / "deepfepe"
# Lowest first. A module may import its own room and any lower layer.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("deepfepe", "errors", "io", "memory", "progress", "paths", "config", "checkpoint_files", "precision", "param_reads", "mlflow_spool", "tracking", "stages"),
    ("geometry", "scenes", "sequences", "fe_data"),
    ("features", "pose"),
    ("train", "evaluate", "report"),
    ("estimate", "trajectory", "registry", "mlflow_model", "dvc_yaml", "dvc_commit", "code_deps", "schedule", "scheduler_timer", "commands", "cli"),
)
# The stage packages neither import each other: what they share lives below them.
INDEPENDENT = ("train", "evaluate", "report")


def room(module: str) -> str:
    """deepfepe.a.b -> 'a'; the package itself -> 'deepfepe'."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "deepfepe"


LAYER_OF = {r: i for i, rooms in enumerate(LAYERS) for r in rooms}


def modules() -> dict[str, Path]:
    out = {}
    for f in sorted(PACKAGE.rglob("*.py")):
        parts = f.relative_to(REPO).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = f
    return out


def imports(path: Path) -> set[str]:
    """The deepfepe modules a file imports, anywhere in it."""
    out = set()
    for n in ast.walk(ast.parse(path.read_text())):
        if isinstance(n, ast.ImportFrom) and n.module and n.level == 0 and n.module.split(".")[0] == "deepfepe":
            out.add(n.module)
        elif isinstance(n, ast.ImportFrom) and n.level:
            out.add("deepfepe." + room(".".join(path.relative_to(REPO).with_suffix("").parts)))  # relative: own room
        elif isinstance(n, ast.Import):
            out.update(a.name for a in n.names if a.name.split(".")[0] == "deepfepe")
    return out


def violations(graph: dict[str, set[str]]) -> list[str]:
    bad = []
    for mod, deps in sorted(graph.items()):
        src = room(mod)
        for dep in sorted(deps):
            dst = room(dep)
            if dst == src:
                continue
            if dst not in LAYER_OF or src not in LAYER_OF:
                bad.append(f"{mod} -> {dep}: room {dst if dst not in LAYER_OF else src!r} is in no layer of {__name__}.LAYERS")
            elif LAYER_OF[dst] > LAYER_OF[src]:
                bad.append(f"{mod} -> {dep}: {src} (layer {LAYER_OF[src]}) imports up into {dst} (layer {LAYER_OF[dst]})")
            elif src in INDEPENDENT and dst in INDEPENDENT:
                bad.append(f"{mod} -> {dep}: {src} and {dst} must not import each other")
    return bad


def room_cycles(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """Pairs of rooms that import each other (directly)."""
    edges = {(room(m), room(d)) for m, ds in graph.items() for d in ds if room(m) != room(d)}
    return sorted((a, b) for a, b in edges if (b, a) in edges and a < b)


def test_every_room_has_a_layer():
    missing = sorted({room(m) for m in modules()} - set(LAYER_OF))
    assert not missing, f"add {missing} to a layer in tests/test_import_layers.py (and CONTRIBUTING.md)"


def test_imports_point_down_and_stage_packages_stay_apart():
    graph = {m: imports(f) for m, f in modules().items()}
    assert violations(graph) == []
    assert room_cycles(graph) == []


@pytest.mark.parametrize("edge, expected", [
    (("deepfepe.evaluate.pose_eval", "deepfepe.train.deepf"), "must not import each other"),
    (("deepfepe.geometry.pose", "deepfepe.pose.deepf"), "imports up"),
    (("deepfepe.sequences.apolloscape", "deepfepe.estimate"), "imports up"),
])
def test_the_check_catches_the_imports_it_exists_for(edge, expected):
    """The cycles and upward imports this layout removed would each be reported."""
    mod, dep = edge
    (msg,) = violations({mod: {dep}})
    assert expected in msg
