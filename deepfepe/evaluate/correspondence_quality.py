"""Correspondence quality (paper Table VII): epipolar distance of matches to the true geometry.

Per pair: the fraction of valid matches whose symmetric epipolar distance to the ground-truth
F (sum of both point-to-line distances, pixels) is below each threshold; then the mean over
pairs (a pair without matches counts 0), and the mean / median number of valid matches.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from deepfepe.features.cache import CorrespondenceCache
from deepfepe.geometry import fundamental_from_pose, symmetric_epipolar_distance


def correspondence_quality(cache_path: str | Path, thresholds_px: Sequence[float]) -> dict[str, Any]:
    """Metrics of one cache file; keys ``inlier_ratio`` {thr: value}, ``matches_mean``, ``matches_median``, ``n_pairs``."""
    fractions = []
    counts = []
    fields = ("pts1", "pts2", "valid", "K1", "K2", "R", "t")
    with CorrespondenceCache(cache_path) as cache:
        for b in cache.batches(256, fields):
            t = lambda k: torch.as_tensor(b[k], dtype=torch.float64)
            F = fundamental_from_pose(t("R"), t("t"), t("K1"), t("K2"))
            d = symmetric_epipolar_distance(F, t("pts1"), t("pts2")).numpy()
            valid = b["valid"]
            n = valid.sum(1)
            counts.append(n)
            below = np.stack([((d < th) & valid).sum(1) for th in thresholds_px], 1)
            fractions.append(np.where(n[:, None] > 0, below / np.maximum(n[:, None], 1), 0.0))
    if not counts:
        raise ValueError(f"{cache_path}: no pairs")
    frac = np.concatenate(fractions)
    n_all = np.concatenate(counts)
    return {
        "n_pairs": int(len(n_all)),
        "inlier_ratio": {f"{th:g}": float(frac[:, k].mean()) for k, th in enumerate(thresholds_px)},
        "matches_mean": float(n_all.mean()),
        "matches_median": float(np.median(n_all)),
    }
