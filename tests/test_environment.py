"""The locked environment: constraints.txt pins every declared dependency, the install commands use
it, and what is installed is what it pins."""
from __future__ import annotations

import re
import tomllib
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _canon(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _lock() -> dict[str, str]:
    pins = {}
    for line in (REPO / "constraints.txt").read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line:
            name, sep, ver = line.partition("==")
            assert sep, f"constraints.txt: {line!r} is not an exact pin (name==version)"
            pins[_canon(name)] = ver
    return pins


def _declared() -> list[str]:
    meta = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    reqs = meta["dependencies"] + [r for extra in meta["optional-dependencies"].values() for r in extra]
    return sorted({_canon(re.match(r"[A-Za-z0-9_.\-]+", r).group(0)) for r in reqs})


def test_every_declared_dependency_is_pinned_and_installed_at_its_pin():
    pins = _lock()
    assert "deepfepe" not in pins, "the project itself is not a constraint"
    for name in _declared():
        assert name in pins, f"{name} is declared in pyproject.toml but not pinned in constraints.txt"
        try:
            got = version(name)
        except PackageNotFoundError:
            continue  # an extra not installed here
        assert got == pins[name], f"{name} {got} installed, constraints.txt pins {pins[name]}"


def test_the_install_commands_use_the_lock():
    readme = (REPO / "README.md").read_text()
    ci = (REPO / ".ci" / "run").read_text()
    for cmd in re.findall(r"^python3 -m venv .*$", readme, flags=re.M):
        assert "pip install -c constraints.txt" in cmd, cmd
    assert "pip install -c constraints.txt -e '.[test]'" in ci
    test_cmd = next(c for c in re.findall(r"^python3 -m venv .*$", readme, flags=re.M) if "pytest" in c)
    assert test_cmd in ci, "CI runs exactly the README's test command"
