"""Independent numpy references shared by the DeepF and loss tests (not a test module)."""
from __future__ import annotations

import numpy as np


def np_sym_epipolar(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    """Sum of the point-to-line distances in both images, (N,) for one F (x2^T F x1 = 0)."""
    h1, h2 = np.c_[x1, np.ones(len(x1))], np.c_[x2, np.ones(len(x2))]
    l2, l1 = h1 @ F.T, h2 @ F
    r = np.abs((h2 * l2).sum(1))
    return r / np.linalg.norm(l2[:, :2], axis=1) + r / np.linalg.norm(l1[:, :2], axis=1)


def np_normalize(x: np.ndarray, width: float, height: float) -> np.ndarray:
    """Pixels (N, 2) -> [-1, 1] coordinates: x_n = 2 x / w - 1, y_n = 2 y / h - 1."""
    return np.stack([2 * x[:, 0] / width - 1, 2 * x[:, 1] / height - 1], 1)
