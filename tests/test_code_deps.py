"""Each stage's source files, derived from the imports: checked against the standard library's
modulefinder (an independent reading of the same imports), and wired into both tools."""
from __future__ import annotations

import ast
import modulefinder
import re
from pathlib import Path

import yaml

from deepfepe import code_deps
from tests.conftest import REPO


def _modulefinder_sources(modules: set[str]) -> set[str]:
    """The deepfepe files that modulefinder (which scans bytecode, nested functions included) finds
    when a script imports ``modules``."""
    class OnlyDeepfepe(modulefinder.ModuleFinder):
        def find_module(self, name, path, parent=None):
            full = f"{parent.__name__}.{name}" if parent else name
            if name != "__init__" and full.split(".")[0] != "deepfepe":
                raise ImportError(full)  # third-party and stdlib: recorded as missing, not scanned
            return super().find_module(name, path, parent)

    finder = OnlyDeepfepe(path=[str(REPO)])
    for m in sorted(modules):
        try:
            finder.import_hook(m)
        except ImportError:
            finder.import_hook(m.rpartition(".")[0])  # an attribute (deepfepe.x.Name), not a module
    files = set()
    for name, mod in finder.modules.items():
        if name.split(".")[0] == "deepfepe" and mod.__file__:
            f = Path(mod.__file__).resolve()
            files.add(str((f / "__init__.py" if f.is_dir() else f).relative_to(REPO)))
    return files


def test_closure_equals_modulefinder_for_every_command():
    for rule, command in code_deps.rule_commands(REPO).items():
        direct = code_deps.command_modules(command, REPO)
        ours = set(code_deps.command_sources(command, REPO)) - {f for fs in code_deps.DATA_FILES.values() for f in fs}
        assert ours == _modulefinder_sources(direct), rule


def test_every_rule_with_a_command_is_mapped_and_files_exist():
    rules = {}
    for f in (REPO / "workflow" / "rules").glob("*.smk"):
        for block in re.split(r"(?m)^(?=rule \w+:)", f.read_text()):
            m = re.match(r"rule (\w+):", block)
            if m and '"deepfepe ' in block:
                rules[m.group(1)] = re.search(r'"deepfepe ([a-z0-9-]+)', block).group(1)
    assert code_deps.rule_commands(REPO) == rules
    assert rules["e2e_cache"] == "cache" and rules["pe_train"] == "pe-train"
    for rule, files in code_deps.rule_sources(REPO).items():
        assert files == sorted(set(files)) and all((REPO / f).is_file() for f in files), rule


def test_stages_depend_on_what_they_run_and_not_on_the_rest():
    src = code_deps.rule_sources(REPO)
    assert "deepfepe/report/tables.py" in src["tables"]
    assert not any(f.startswith(("deepfepe/train/", "deepfepe/pose/", "deepfepe/features/")) for f in src["tables"]), src["tables"]
    assert "deepfepe/pose/deepf.py" in src["pe_train"] and "deepfepe/train/deepf.py" in src["pe_train"]
    assert "deepfepe/pose/deepf.py" in src["e2e_train"] and "deepfepe/pose/deepf.py" in src["evaluate"]
    assert "deepfepe/pose/deepf.py" not in src["render"] and "deepfepe/report/tables.py" not in src["render"]
    assert "deepfepe/config/params.schema.yaml" in src["render"], "the schema validates every stage's parameters"
    # Every job needs the tracking marker, so the marker's code must stay small: an edit of the
    # shapes generator (whose error type the CLI catches) must not rerun the whole pipeline.
    assert src["mlflow_init"] == ["deepfepe/__init__.py", "deepfepe/cli.py", "deepfepe/commands/__init__.py",
                                  "deepfepe/commands/mlflow_init.py", "deepfepe/config/__init__.py",
                                  "deepfepe/config/params.schema.yaml", "deepfepe/errors.py", "deepfepe/io.py", "deepfepe/memory.py",
                                  "deepfepe/mlflow_spool.py", "deepfepe/tracking.py"]
    # The other commands' modules are not part of a stage: an edit of `deepfepe estimate` reruns nothing.
    assert not any(f.startswith("deepfepe/commands/") and f != "deepfepe/commands/__init__.py" and not f.endswith(("/evaluate.py", "/common.py"))
                   for f in src["evaluate"]), src["evaluate"]
    assert "deepfepe/fe_data/shapes.py" not in src["render"] and "deepfepe/fe_data/shapes.py" not in src["evaluate"]
    # A lazy import inside a command's run counts: evaluate imports the evaluator only in its body.
    cmd = ast.parse((REPO / "deepfepe/commands/evaluate.py").read_text())
    (fn,) = [n for n in cmd.body if isinstance(n, ast.FunctionDef) and n.name == "run"]
    assert any(isinstance(n, ast.ImportFrom) and n.module == "deepfepe.evaluate.pose_eval" for n in ast.walk(fn))
    assert "deepfepe/evaluate/pose_eval.py" in src["evaluate"]


def test_dvc_yaml_and_snakemake_take_the_same_code():
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    src = code_deps.rule_sources(REPO)
    for name, stage in dvc.items():
        rule = re.search(r"--allowed-rules (\w+)", stage["cmd"]).group(1)
        code = {d for d in stage["deps"] if d.startswith("deepfepe/")}
        assert code == set(src[rule]), name
        assert "deepfepe" not in stage["deps"], "no stage depends on the whole package"


def test_a_workflow_folder_without_the_package_takes_the_installed_files(tmp_path):
    """The workflow copied elsewhere (as the Slurm test and a user with an installed deepfepe do):
    the rules' code inputs are the installed package's files, by absolute path."""
    import shutil

    shutil.copytree(REPO / "workflow", tmp_path / "workflow")
    got = code_deps.workflow_sources(tmp_path)
    want = code_deps.rule_sources(REPO)
    assert set(got) == set(want)
    for rule, files in got.items():
        assert files == [str(code_deps.ROOT / f) for f in want[rule]], rule
        assert all(Path(f).is_file() for f in files)
    assert code_deps.workflow_sources(REPO) == want
