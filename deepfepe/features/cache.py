"""The correspondence cache: one HDF5 file per (features, domain, split).

Schema (format version 1), P = number of consecutive-frame pairs, N = fixed matches per pair:

    attrs: format_version (int), features (str), feature_params (JSON str), domain (str),
           split (str), n_max (int = N)
    pts1, pts2   (P, N, 2) float32  matched pixel coordinates in frame 1 / frame 2
    score        (P, N)    float32  match score, higher is better (SIFT: 1 - Lowe ratio)
    valid        (P, N)    bool     False on padding
    n_matches    (P,)      int32    matches before cropping to N
    K1, K2       (P, 3, 3) float64  intrinsics of the two frames
    R, t         (P, 3, 3), (P, 3) float64  ground-truth relative pose, X2 = R X1 + t (metres)
    seq          (P,)      bytes    sequence id
    frame1, frame2 (P,)    int32    frame indices
    image_size   (P, 2)    int32    (height, width)

A stereo pair (the left and right camera of one frame, ``domains.<d>.stereo``) has ``frame1 ==
frame2``; a consecutive-frame pair has ``frame2 = frame1 + 1``.

Per-pair arrays are chunked by 64 pairs and gzip-compressed. The file is written under a
temporary name and renamed into place when complete, so a partial file never looks finished.
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping

import h5py
import numpy as np

from deepfepe.errors import CacheError  # noqa: F401  (raised here; defined apart for the CLI)

FORMAT_VERSION = 1
FIELDS = ("pts1", "pts2", "score", "valid", "n_matches", "K1", "K2", "R", "t", "seq", "frame1", "frame2", "image_size")




@dataclass
class PairRecord:
    """One pair's correspondences and ground truth (shapes as in the module docstring, no P axis)."""

    pts1: np.ndarray
    pts2: np.ndarray
    score: np.ndarray
    valid: np.ndarray
    n_matches: int
    K1: np.ndarray
    K2: np.ndarray
    R: np.ndarray
    t: np.ndarray
    seq: str
    frame1: int
    frame2: int
    image_size: tuple[int, int]


class CacheWriter:
    """Writes P pairs to ``path`` atomically; use as a context manager.

    Args:
        path: final file name.
        n_pairs: P, known up front (datasets are preallocated).
        n_max: N.
        attrs: features, feature_params, domain, split.
    """

    def __init__(self, path: str | Path, n_pairs: int, n_max: int, attrs: Mapping[str, Any]):
        self.path = Path(path)
        self.tmp = self.path.with_name(f".{self.path.name}.tmp-{os.getpid()}")
        self.n_pairs, self.n_max = int(n_pairs), int(n_max)
        self.attrs = dict(attrs)
        self.i = 0

    def __enter__(self) -> "CacheWriter":
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.f = h5py.File(self.tmp, "w")
        P, N = self.n_pairs, self.n_max
        c = max(1, min(64, P))
        self.chunk, self.buffer = c, []
        opts = dict(compression="gzip", compression_opts=4, shuffle=True)
        spec = {
            "pts1": ((P, N, 2), "f4"), "pts2": ((P, N, 2), "f4"), "score": ((P, N), "f4"),
            "valid": ((P, N), "?"), "n_matches": ((P,), "i4"), "K1": ((P, 3, 3), "f8"),
            "K2": ((P, 3, 3), "f8"), "R": ((P, 3, 3), "f8"), "t": ((P, 3), "f8"),
            "seq": ((P,), "S16"), "frame1": ((P,), "i4"), "frame2": ((P,), "i4"), "image_size": ((P, 2), "i4"),
        }
        for name, (shape, dt) in spec.items():
            chunks = (c,) + shape[1:] if P else None
            self.f.create_dataset(name, shape=shape, dtype=dt, chunks=chunks, **(opts if P else {}))
        self.f.attrs["format_version"] = FORMAT_VERSION
        self.f.attrs["n_max"] = N
        for k, v in self.attrs.items():
            self.f.attrs[k] = json.dumps(v, sort_keys=True) if isinstance(v, (dict, list)) else v
        return self

    def add(self, r: PairRecord) -> None:
        if self.i + len(self.buffer) >= self.n_pairs:
            raise IndexError(f"{self.path}: more than the {self.n_pairs} pairs announced")
        if len(r.seq.encode()) > 16:
            raise ValueError(f"{self.path}: sequence id {r.seq!r} is longer than the 16 bytes the cache stores")
        self.buffer.append(r)
        if len(self.buffer) == self.chunk:
            self._flush()

    def _flush(self) -> None:
        """Write the buffered pairs as one slice per dataset: a pair at a time would recompress
        each gzip chunk once per pair."""
        if not self.buffer:
            return
        rows, i, f = self.buffer, self.i, self.f
        j = i + len(rows)
        for name in ("pts1", "pts2", "score", "valid", "n_matches", "K1", "K2", "R", "t", "frame1", "frame2", "image_size"):
            f[name][i:j] = np.stack([np.asarray(getattr(r, name)) for r in rows])
        f["seq"][i:j] = np.array([r.seq.encode() for r in rows], dtype="S16")
        self.i, self.buffer = j, []

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                self._flush()
        finally:
            self.f.close()
        if exc_type is None and self.i != self.n_pairs:
            self.tmp.unlink(missing_ok=True)
            raise CacheError(f"{self.path}: wrote {self.i} of {self.n_pairs} pairs")
        if exc_type is None:
            os.replace(self.tmp, self.path)
        else:
            self.tmp.unlink(missing_ok=True)


class CorrespondenceCache:
    """Read access to a cache file; arrays are read in batches (slices), never pair by pair.

    Raises:
        CacheError: with the file name and what to do, for a missing, truncated or foreign file.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        if not self.path.is_file():
            raise CacheError(f"correspondence cache {self.path} not found; build it with `deepfepe cache` (or snakemake)")
        try:
            self.f = h5py.File(self.path, "r")
            version = int(self.f.attrs["format_version"])
            missing = [k for k in FIELDS if k not in self.f]
        except (OSError, KeyError) as exc:
            if hasattr(self, "f"):
                self.f.close()
            raise CacheError(f"{self.path}: not a readable correspondence cache ({exc}); delete it and rerun the pipeline to rebuild it") from None
        if version != FORMAT_VERSION or missing:
            self.f.close()
            what = f"format version {version}, expected {FORMAT_VERSION}" if version != FORMAT_VERSION else f"datasets {missing} missing"
            raise CacheError(f"{self.path}: {what}; delete it and rerun the pipeline to rebuild it")
        self.attrs = {k: self.f.attrs[k] for k in self.f.attrs}

    def __len__(self) -> int:
        return int(self.f["seq"].shape[0])

    def __enter__(self) -> "CorrespondenceCache":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.f.close()

    def read(self, start: int = 0, stop: int | None = None, fields: tuple[str, ...] = FIELDS) -> dict[str, np.ndarray]:
        """Pairs [start, stop) of the given fields as arrays with a leading P axis (``seq`` as str)."""
        stop = len(self) if stop is None else stop
        out: dict[str, np.ndarray] = {}
        try:
            for k in fields:
                a = self.f[k][start:stop]
                out[k] = a.astype(str) if k == "seq" else a
        except OSError as exc:
            raise CacheError(f"{self.path}: read failed ({exc}); the file is corrupt, delete it and rerun the pipeline") from None
        return out

    def batches(self, batch_size: int = 256, fields: tuple[str, ...] = FIELDS) -> Iterator[dict[str, np.ndarray]]:
        """Iterate over the whole file in slices of ``batch_size`` pairs."""
        for s in range(0, len(self), batch_size):
            yield self.read(s, min(len(self), s + batch_size), fields)
