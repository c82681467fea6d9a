"""The synthetic-shapes dataset: the MagicPoint/SuperPoint pre-training set, drawn from
:mod:`deepfepe.fe_data.primitives`.

Datasets (``generate_split``) are deterministic per image: image i of primitive p in a split is
drawn from ``np.random.SeedSequence([seed, split_id, p, i])``, so any subset can be generated in
any order or in parallel. ``write_shapes_h5`` / ``read_shapes_h5`` store a split in one HDF5 file:

    attrs: format_version (int = 1), primitives (JSON list), size (H, W), seed, split, + caller's
    images     (N, H, W) uint8    gzip, chunked by 32 images
    keypoints  (M, 2)    float32  all images' keypoints, concatenated
    offsets    (N + 1,)  int64    image n owns keypoints[offsets[n]:offsets[n + 1]]
    labels     (N,)      int8     index into primitives
"""
from __future__ import annotations

import json
import os
import tempfile
import zlib
from pathlib import Path
from typing import Any, Mapping, Sequence

import h5py
import numpy as np

from deepfepe.errors import ShapesFileError  # noqa: F401  (raised here; defined apart for the CLI)
from deepfepe.fe_data.primitives import PRIMITIVES, draw_shape

FORMAT_VERSION = 1
Array = np.ndarray


def split_id(split: str) -> int:
    """Stable integer for a split name (CRC-32; Python's hash() is salted per process)."""
    return zlib.crc32(split.encode("utf-8"))


def image_rng(seed: int, split: str, primitive: int, index: int) -> np.random.Generator:
    """The generator of image ``index`` of primitive number ``primitive`` in a split."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), split_id(split), int(primitive), int(index)]))


def generate_split(n_per_primitive: int, size: tuple[int, int], seed: int,
                   split: str) -> tuple[Array, list[Array], Array]:
    """``n_per_primitive`` images of every primitive, primitive-major order.

    Returns:
        images (N, H, W) uint8 with N = 9 n_per_primitive, keypoints: N arrays (K_n, 2) float32,
        labels (N,) int64 index into PRIMITIVES. Image i of primitive p depends only on
        (seed, split, p, i) (see ``image_rng``).
    """
    if seed < 0 or n_per_primitive < 0:
        raise ValueError(f"seed and n_per_primitive must be >= 0, got {seed}, {n_per_primitive}")
    H, W = (int(v) for v in size)
    n = int(n_per_primitive)
    images = np.empty((n * len(PRIMITIVES), H, W), np.uint8)
    kps: list[Array] = []
    for p, name in enumerate(PRIMITIVES):
        for i in range(n):
            images[p * n + i], k = draw_shape(name, image_rng(seed, split, p, i), (H, W))
            kps.append(k)
    labels = np.repeat(np.arange(len(PRIMITIVES), dtype=np.int64), n)
    return images, kps, labels


_FIXED_ATTRS = ("format_version", "primitives", "size", "seed", "split")


def write_shapes_h5(path: str | Path, images: Array, keypoints: Sequence[Array], labels: Array,
                    attrs: Mapping[str, Any]) -> None:
    """Write a split to one HDF5 file (schema in the module docstring), atomically.

    Args:
        images: (N, H, W) uint8.
        keypoints: N arrays (K_n, 2).
        labels: (N,) primitive indices.
        attrs: must hold ``seed`` and ``split``; other entries are stored too (dicts, lists and
            tuples as JSON, decoded again by ``read_shapes_h5``).
    """
    path = Path(path)
    images = np.asarray(images)
    labels = np.asarray(labels)
    if images.ndim != 3 or images.dtype != np.uint8:
        raise ValueError(f"images must be (N, H, W) uint8, got {images.shape} {images.dtype}")
    N, H, W = images.shape
    if len(keypoints) != N or labels.shape != (N,):
        raise ValueError(f"{N} images but {len(keypoints)} keypoint arrays and labels of shape {labels.shape}")
    if labels.size and (labels.min() < 0 or labels.max() >= len(PRIMITIVES)):
        raise ValueError(f"labels must index PRIMITIVES (0..{len(PRIMITIVES) - 1})")
    missing = [k for k in ("seed", "split") if k not in attrs]
    if missing:
        raise ValueError(f"attrs lacks {missing}")
    kp = [np.asarray(k, np.float32).reshape(-1, 2) for k in keypoints]
    flat = np.concatenate(kp) if kp else np.zeros((0, 2), np.float32)
    offsets = np.zeros(N + 1, np.int64)
    offsets[1:] = np.cumsum([len(k) for k in kp])

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        with h5py.File(tmp, "w") as f:
            f.create_dataset("images", data=images, chunks=(max(1, min(N, 32)), H, W), maxshape=(None, H, W),
                             compression="gzip", compression_opts=4, shuffle=True)
            f.create_dataset("keypoints", data=flat)
            f.create_dataset("offsets", data=offsets)
            f.create_dataset("labels", data=labels.astype(np.int8))
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["primitives"] = json.dumps(list(PRIMITIVES))
            f.attrs["size"] = np.array([H, W], np.int64)
            json_keys = []
            for k, v in attrs.items():
                if k in ("format_version", "primitives", "size", "_json_keys"):
                    raise ValueError(f"attr {k!r} is reserved")
                if isinstance(v, (dict, list, tuple)):
                    f.attrs[k] = json.dumps(v, sort_keys=True)
                    json_keys.append(k)
                else:
                    f.attrs[k] = v
            f.attrs["_json_keys"] = json.dumps(json_keys)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _plain(v: Any) -> Any:
    """h5py attribute value as a plain Python value."""
    if isinstance(v, bytes):
        return v.decode("utf-8")
    if isinstance(v, np.generic):
        return v.item()
    return v


def read_shapes_h5(path: str | Path) -> tuple[Array, list[Array], Array, dict[str, Any]]:
    """Read a file written by ``write_shapes_h5``.

    Returns:
        images (N, H, W) uint8, keypoints: N arrays (K_n, 2) float32, labels (N,) int64, attrs
        (primitives as a list, size as (H, W), JSON-encoded caller attrs decoded).
    Raises:
        ShapesFileError: naming the file and saying to regenerate it, when it is missing,
            truncated, of another format version or internally inconsistent.
    """
    path = Path(path)
    hint = "delete it and regenerate the synthetic-shapes split"
    if not path.is_file():
        raise ShapesFileError(f"synthetic-shapes file {path} not found; regenerate the synthetic-shapes split")
    try:
        with h5py.File(path, "r") as f:
            raw = {k: _plain(f.attrs[k]) for k in f.attrs}
            version = raw.get("format_version")
            if version != FORMAT_VERSION:
                raise ShapesFileError(f"{path}: format version {version}, expected {FORMAT_VERSION}; {hint}")
            images = f["images"][...]
            flat = f["keypoints"][...]
            offsets = f["offsets"][...]
            labels = f["labels"][...].astype(np.int64)
    except ShapesFileError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as exc:
        raise ShapesFileError(f"{path}: not a readable synthetic-shapes file ({exc}); {hint}") from None
    N = len(images)
    consistent = (
        images.ndim == 3 and images.dtype == np.uint8 and flat.ndim == 2 and flat.shape[1] == 2
        and offsets.shape == (N + 1,) and labels.shape == (N,) and offsets[0] == 0
        and offsets[-1] == len(flat) and bool(np.all(np.diff(offsets) >= 0))
    )
    if not consistent:
        raise ShapesFileError(f"{path}: inconsistent datasets (images {images.shape}, keypoints {flat.shape}, "
                              f"offsets {offsets.shape}, labels {labels.shape}); {hint}")
    attrs = dict(raw)
    try:
        attrs["primitives"] = json.loads(raw["primitives"])
        attrs["size"] = tuple(int(v) for v in raw["size"])
        for k in json.loads(raw.get("_json_keys", "[]")):
            attrs[k] = json.loads(raw[k])
    except (KeyError, ValueError, TypeError) as exc:
        raise ShapesFileError(f"{path}: bad attributes ({exc}); {hint}") from None
    attrs.pop("_json_keys", None)
    keypoints = [flat[offsets[n]:offsets[n + 1]] for n in range(N)]
    return images, keypoints, labels, attrs
