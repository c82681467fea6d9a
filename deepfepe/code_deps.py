"""The source files each pipeline stage runs, derived from the code (never listed by hand).

Each Snakemake rule runs one ``deepfepe <command>`` (its ``shell:`` line in workflow/rules/*.smk).
That command is the module ``deepfepe.commands.<command>`` (deepfepe/cli.py dispatches to it),
whose ``run`` imports what it needs. The files a stage depends on are therefore:

1. ``deepfepe/cli.py``, the command's module and the package ``__init__`` files on the way to
   every module below;
2. everything those modules import from deepfepe, transitively (imports anywhere in a file count,
   also those inside functions: a lazy import is still code the stage may run);
3. the package data the code reads (the parameter schema, with :mod:`deepfepe.config`).

The other command modules are imported to build the parser but only define arguments there, so
they are not part of a stage. Snakemake takes the list as each rule's ``code`` input and dvc.yaml
as each stage's ``deps``, so an edit of deepfepe/report/tables.py reruns the tables job (and what
reads its output) in both tools, and nothing else.
"""
from __future__ import annotations

import ast
import re
from functools import lru_cache
from pathlib import Path
from typing import Iterable

PACKAGE = "deepfepe"
ROOT = Path(__file__).resolve().parents[1]
# Package data read at run time by a module: module -> files (relative to the project root).
DATA_FILES = {"deepfepe.config": ("deepfepe/config/params.schema.yaml",),
              "deepfepe.registry": ("deepfepe/mlflow_model.py",)}  # copied into every logged model


def _module_file(module: str, root: Path) -> Path | None:
    """``deepfepe.a.b`` -> deepfepe/a/b.py or deepfepe/a/b/__init__.py (None when neither exists)."""
    base = root.joinpath(*module.split("."))
    for f in (base.with_suffix(".py"), base / "__init__.py"):
        if f.is_file():
            return f
    return None


def _imports(tree: ast.AST, module: str, is_package: bool) -> set[str]:
    """The deepfepe modules an AST imports: ``import deepfepe.x``, ``from deepfepe.x import y``
    (y itself when it is a submodule), relative imports resolved against ``module``."""
    out: set[str] = set()
    pkg = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.split(".")[0] == PACKAGE)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                parts = pkg.split(".")
                base = ".".join(parts[: len(parts) - node.level + 1])
                name = f"{base}.{node.module}" if node.module else base
            else:
                name = node.module or ""
            if name.split(".")[0] != PACKAGE:
                continue
            out.add(name)
            out.update(f"{name}.{a.name}" for a in node.names)  # kept below only if it is a module
    return out


@lru_cache(maxsize=None)
def _parse(path: Path) -> ast.Module:
    return ast.parse(path.read_text(), filename=str(path))


@lru_cache(maxsize=None)
def _module_imports(path: Path, module: str) -> frozenset[str]:
    return frozenset(_imports(_parse(path), module, path.name == "__init__.py"))


def module_closure(modules: Iterable[str], root: Path = ROOT) -> set[str]:
    """The deepfepe modules ``modules`` import, transitively, with the packages that hold them."""
    seen: set[str] = set()
    todo = list(modules)
    while todo:
        m = todo.pop()
        if m in seen or _module_file(m, root) is None:
            continue
        seen.add(m)
        todo.extend(_module_imports(_module_file(m, root), m))
        parts = m.split(".")
        todo.extend(".".join(parts[:i]) for i in range(1, len(parts)))  # importing a.b.c runs a and a.b
    return seen


def command_modules(command: str, root: Path = ROOT) -> set[str]:
    """The modules ``deepfepe <command>`` starts from: deepfepe.cli and the command's own module."""
    module = f"{PACKAGE}.commands.{command.replace('-', '_')}"
    if _module_file(module, root) is None:
        raise KeyError(f"deepfepe/commands/ has no module for the command {command!r}")
    return {f"{PACKAGE}.cli", module}


def command_sources(command: str, root: Path = ROOT) -> list[str]:
    """The files ``deepfepe <command>`` runs: sorted paths relative to ``root``."""
    mods = module_closure(command_modules(command, root), root)
    files = {str(_module_file(m, root).relative_to(root)) for m in mods}
    for m in mods:
        files.update(DATA_FILES.get(m, ()))
    return sorted(files)


_RULE = re.compile(r"^rule (\w+):", re.M)
_COMMAND = re.compile(r'"deepfepe ([a-z][a-z0-9-]*)')


def rule_commands(root: Path = ROOT) -> dict[str, str]:
    """Rule name -> the ``deepfepe`` command its ``shell:`` runs, read from workflow/rules/*.smk."""
    out: dict[str, str] = {}
    for f in sorted((root / "workflow" / "rules").glob("*.smk")):
        text = f.read_text()
        starts = [(m.start(), m.group(1)) for m in _RULE.finditer(text)] + [(len(text), "")]
        for (a, rule), (b, _) in zip(starts, starts[1:]):
            cmd = _COMMAND.search(text, a, b)
            if cmd:
                out[rule] = cmd.group(1)
    return out


def rule_sources(root: Path = ROOT) -> dict[str, list[str]]:
    """Rule name -> the source files of the command it runs (relative to ``root``)."""
    return {rule: command_sources(cmd, root) for rule, cmd in rule_commands(root).items()}


def workflow_sources(workflow_dir: Path) -> dict[str, list[str]]:
    """:func:`rule_sources` for the Snakefile in ``workflow_dir``: relative paths when the package
    sits beside it (a checkout), else absolute paths into the installed package (:data:`ROOT`),
    whose rule files are read from ``workflow_dir``."""
    workflow_dir = Path(workflow_dir)
    if (workflow_dir / PACKAGE / "cli.py").is_file():
        return rule_sources(workflow_dir)
    commands = rule_commands(workflow_dir)
    return {rule: [str(ROOT / f) for f in command_sources(cmd, ROOT)] for rule, cmd in commands.items()}
