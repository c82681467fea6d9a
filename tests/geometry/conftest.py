"""Shared synthetic two-view scenes for the geometry tests.

Scenes are KITTI-like: intrinsics fx = fy = 718.856, cx = 607.1928,
cy = 185.2157, image 1241 x 376; small random rotations (<= 5 degrees),
mostly forward translation, 3D points 4-60 m in front of both cameras and
visible in both images. Convention X2 = R X1 + t (camera 1 -> camera 2).
All ground truth is computed with plain numpy, independent of the package.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

FX = FY = 718.856
CX, CY = 607.1928, 185.2157
WIDTH, HEIGHT = 1241, 376
K_KITTI = np.array([[FX, 0.0, CX], [0.0, FY, CY], [0.0, 0.0, 1.0]])


def np_skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def np_axis_angle(rvec: np.ndarray) -> np.ndarray:
    """Rodrigues formula in numpy (independent of cv2 / scipy)."""
    theta = np.linalg.norm(rvec)
    if theta < 1e-15:
        return np.eye(3)
    k = rvec / theta
    Kx = np_skew(k)
    return np.eye(3) + np.sin(theta) * Kx + (1 - np.cos(theta)) * Kx @ Kx


@dataclass
class Scenes:
    R: np.ndarray  # (B,3,3)
    t: np.ndarray  # (B,3)
    K: np.ndarray  # (3,3)
    X1: np.ndarray  # (B,N,3) points in camera-1 coordinates
    x1: np.ndarray  # (B,N,2) pixels in image 1
    x2: np.ndarray  # (B,N,2) pixels in image 2
    F: np.ndarray  # (B,3,3) ground-truth F = K^-T [t]x R K^-1, unit Frobenius norm
    E: np.ndarray  # (B,3,3) ground-truth E = [t]x R (not rescaled)

    def torch(self, name: str, dtype=torch.float64) -> torch.Tensor:
        return torch.as_tensor(getattr(self, name), dtype=dtype)

    @property
    def B(self) -> int:
        return self.R.shape[0]

    @property
    def N(self) -> int:
        return self.x1.shape[1]


def make_scenes(batch: int = 4, n_points: int = 100, seed: int = 0, max_angle_deg: float = 5.0) -> Scenes:
    rng = np.random.default_rng(seed)
    K = K_KITTI
    K_inv = np.linalg.inv(K)
    Rs, ts, X1s, x1s, x2s, Fs, Es = [], [], [], [], [], [], []
    for _ in range(batch):
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        angle = np.deg2rad(rng.uniform(0.5, max_angle_deg))
        R = np_axis_angle(axis * angle)
        C2 = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-0.2, 0.2), rng.uniform(0.5, 1.5)])
        t = -R @ C2
        pts1, pts2, X = [], [], []
        while len(X) < n_points:
            m = 4 * n_points
            uv = np.stack([rng.uniform(0, WIDTH, m), rng.uniform(0, HEIGHT, m)], -1)
            depth = rng.uniform(4.0, 60.0, m)
            Xc1 = (np.concatenate([uv, np.ones((m, 1))], -1) @ K_inv.T) * depth[:, None]
            Xc2 = Xc1 @ R.T + t
            proj = Xc2 @ K.T
            uv2 = proj[:, :2] / proj[:, 2:]
            ok = (Xc2[:, 2] > 1.0) & (uv2[:, 0] >= 0) & (uv2[:, 0] < WIDTH) & (uv2[:, 1] >= 0) & (uv2[:, 1] < HEIGHT)
            for i in np.nonzero(ok)[0]:
                if len(X) < n_points:
                    X.append(Xc1[i])
                    pts1.append(uv[i])
                    pts2.append(uv2[i])
        E = np_skew(t) @ R
        F = K_inv.T @ E @ K_inv
        F /= np.linalg.norm(F)
        Rs.append(R), ts.append(t), X1s.append(np.array(X))
        x1s.append(np.array(pts1)), x2s.append(np.array(pts2)), Fs.append(F), Es.append(E)
    return Scenes(
        R=np.stack(Rs), t=np.stack(ts), K=K.copy(), X1=np.stack(X1s), x1=np.stack(x1s),
        x2=np.stack(x2s), F=np.stack(Fs), E=np.stack(Es),
    )


@pytest.fixture(scope="session")
def scenes() -> Scenes:
    """Batch of 4 noise-free scenes with 100 correspondences each (seed 0)."""
    return make_scenes(batch=4, n_points=100, seed=0)


@pytest.fixture(scope="session")
def scene_factory():
    """The :func:`make_scenes` generator, for tests that need other sizes/seeds."""
    return make_scenes


def f_close_up_to_sign(Fa: np.ndarray, Fb: np.ndarray) -> float:
    """Max abs difference of two F's after unit-Frobenius normalisation, minimised over sign."""
    Fa = Fa / np.linalg.norm(Fa)
    Fb = Fb / np.linalg.norm(Fb)
    return float(min(np.abs(Fa - Fb).max(), np.abs(Fa + Fb).max()))
