"""Copying an evaluation instead of repeating it, when its inputs are byte-identical.

An end-to-end variant that published its start (its fine-tuning never validated better) has its
init variant's DeepF weights and a byte-for-byte copy of the frozen SuperPoint cache. Its
evaluation and diagnosis would then repeat the init's exactly (both are deterministic functions
of the cache, the weights and the parameters, which are the same stage's). The evaluate and
diagnose stages call :func:`identical_inputs` and copy the init's results when it holds.
"""
from __future__ import annotations

from pathlib import Path

from deepfepe.io import file_digest


def same_file(a: str | Path, b: str | Path) -> bool:
    """Whether two files hold the same bytes (the same path counts as the same file)."""
    a, b = Path(a), Path(b)
    if a.resolve() == b.resolve():
        return True
    return a.stat().st_size == b.stat().st_size and file_digest(a) == file_digest(b)


def same_weights(a: str | Path, b: str | Path) -> bool:
    """Whether two checkpoints (deepfepe.checkpoint_files format) hold bit-identical model tensors."""
    import torch

    sa = torch.load(a, map_location="cpu", weights_only=True)["model"]
    sb = torch.load(b, map_location="cpu", weights_only=True)["model"]
    return sa.keys() == sb.keys() and all(sa[k].dtype == sb[k].dtype and sa[k].shape == sb[k].shape and torch.equal(sa[k], sb[k])
                                          for k in sa)


def identical_inputs(cache: str | Path, model: str | Path, other_cache: str | Path, other_model: str | Path) -> bool:
    """Whether a DeepF evaluation on (``cache``, ``model``) would repeat one on (``other_cache``,
    ``other_model``): the same cache bytes and the same weights."""
    return same_weights(model, other_model) and same_file(cache, other_cache)
