"""Which parameters a stage job actually reads, against what it declares in :mod:`deepfepe.stages`.

Snakemake and DVC rerun a job only when one of its declared parameters changes, so a stage that
reads an undeclared one silently ignores edits of it. Stage commands therefore get their
parameters as a :class:`RecordingDict`: a plain ``dict`` (json, copies and ``isinstance`` checks
see the same data) that remembers the dotted path of every key looked up with ``[]`` or
``get``. When the command is done, :func:`undeclared` compares those paths with the job's
declared keys:

- a read at or below a declared key is covered (``pe.train.lr`` under ``pe``);
- a read above one is navigation (``variants`` on the way to ``variants.Si-Ran``);
- iterating a mapping's keys (``list(p["variants"])``) reads no value and is not recorded;
- copying a mapping wholesale (``{**p["pe"]["train"]}``, ``json.dumps``) counts as the read of
  that mapping's own path, made by the lookup that produced it.

``profile`` only names the output folder and the MLflow tags, so reading it needs no declaration.
"""
from __future__ import annotations

from typing import Any, Iterable, Mapping

# Read by every job for paths and run names; it changes no output's content.
ALWAYS_ALLOWED = frozenset({"profile"})


class RecordingDict(dict):
    """A parameter mapping that records the dotted path of every value looked up in it.

    Nested mappings are RecordingDicts too, sharing one record (``reads``) with the root.
    """

    def __init__(self, data: Mapping[str, Any], path: str = "", reads: set[str] | None = None):
        self.path = path
        self.reads: set[str] = set() if reads is None else reads
        super().__init__({k: RecordingDict(v, self._child(k), self.reads) if isinstance(v, Mapping) else v
                          for k, v in data.items()})

    def _child(self, key: Any) -> str:
        return f"{self.path}.{key}" if self.path else str(key)

    def __getitem__(self, key: Any) -> Any:
        value = super().__getitem__(key)
        self.reads.add(self._child(key))
        return value

    def get(self, key: Any, default: Any = None) -> Any:
        if key in self:
            return self[key]
        self.reads.add(self._child(key))  # an absent key read with a default is still a read
        return default

    def __reduce__(self):  # copy.deepcopy and serialisation: a plain dict of plain values
        return (dict, (plain(self),))


def plain(value: Any) -> Any:
    """``value`` with every RecordingDict turned back into a plain dict (nothing recorded)."""
    if isinstance(value, dict):
        return {k: plain(dict.__getitem__(value, k)) for k in dict.keys(value)}
    return value


def covered(read: str, declared: Iterable[str]) -> bool:
    """Whether the read of dotted path ``read`` is at, below or on the way to a declared key."""
    for key in declared:
        if read == key or read.startswith(key + ".") or key.startswith(read + "."):
            return True
    return read.split(".")[0] in ALWAYS_ALLOWED


def undeclared(reads: Iterable[str], declared: Iterable[str]) -> list[str]:
    """The recorded reads no declared key covers, sorted (the shortest path of each subtree)."""
    declared = list(declared)
    bad = sorted(r for r in set(reads) if not covered(r, declared))
    return [r for r in bad if not any(r.startswith(o + ".") for o in bad)]
