"""Synthetic two-view scenes shared by the pose and evaluation tests (plain numpy + cv2.Rodrigues).

KITTI-like camera (the rendered domain's 416 x 128 image, K = [[241, 0, 207.5], [0, 241, 63.5],
[0, 0, 1]]), a small rotation (0.5-3 degrees about a random axis) and a mostly-forward camera
motion of about one metre; 3D points 3-30 m in front of camera 1 that project into both images.
Convention: X2 = R X1 + t (camera 1 -> camera 2); x2^T F x1 = 0 with F = K2^-T [t]x R K1^-1.

Not a test module (no ``test_`` prefix); the evaluation tests load it by file path.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

K_KITTI = np.array([[241.0, 0.0, 207.5], [0.0, 241.0, 63.5], [0.0, 0.0, 1.0]])
WIDTH, HEIGHT = 416, 128


def skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def fundamental(R: np.ndarray, t: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """F = K2^-T [t]x R K1^-1 (pixels), unit Frobenius norm."""
    F = np.linalg.inv(K2).T @ skew(t) @ R @ np.linalg.inv(K1)
    return F / np.linalg.norm(F)


@dataclass
class TwoView:
    R: np.ndarray        # (3, 3) camera 1 -> camera 2
    t: np.ndarray        # (3,) metres
    K1: np.ndarray
    K2: np.ndarray
    X1: np.ndarray       # (N, 3) points in camera-1 coordinates
    x1_clean: np.ndarray  # (N, 2) exact pixels
    x2_clean: np.ndarray
    x1: np.ndarray       # (N, 2) observed pixels (noise and outliers applied)
    x2: np.ndarray
    outliers: np.ndarray  # indices of the gross outliers (in x2)

    @property
    def t_unit(self) -> np.ndarray:
        return self.t / np.linalg.norm(self.t)


def make_scene(seed: int, n: int = 500, noise_px: float = 0.2, outlier_frac: float = 0.2,
               K1: np.ndarray = K_KITTI, K2: np.ndarray | None = None,
               depth: tuple[float, float] = (3.0, 30.0)) -> TwoView:
    rng = np.random.default_rng(seed)
    K2 = K1 if K2 is None else K2
    axis = rng.normal(size=3)
    angle = np.deg2rad(rng.uniform(0.5, 3.0))
    R, _ = cv2.Rodrigues(axis / np.linalg.norm(axis) * angle)
    # Camera 2's centre in camera-1 coordinates: about 1 m ahead, a little sideways / up.
    centre = np.array([rng.normal(0.0, 0.1), rng.normal(0.0, 0.05), 1.0]) * rng.uniform(0.6, 1.2)
    t = -R @ centre
    X, u1 = [], []
    while sum(len(a) for a in X) < n:
        m = 4 * n
        uv = np.stack([rng.uniform(0, WIDTH, m), rng.uniform(0, HEIGHT, m)], 1)
        z = rng.uniform(depth[0], depth[1], m)
        X1 = (np.hstack([uv, np.ones((m, 1))]) @ np.linalg.inv(K1).T) * z[:, None]
        X2 = X1 @ R.T + t
        h = X2 @ K2.T
        uv2 = h[:, :2] / h[:, 2:]
        ok = (X2[:, 2] > 1.0) & (uv2[:, 0] >= 0) & (uv2[:, 0] < WIDTH) & (uv2[:, 1] >= 0) & (uv2[:, 1] < HEIGHT)
        X.append(X1[ok])
        u1.append(uv[ok])
    X1 = np.concatenate(X)[:n]
    x1c = np.concatenate(u1)[:n]
    h = (X1 @ R.T + t) @ K2.T
    x2c = h[:, :2] / h[:, 2:]
    x1 = x1c + rng.normal(0.0, noise_px, x1c.shape) if noise_px else x1c.copy()
    x2 = x2c + rng.normal(0.0, noise_px, x2c.shape) if noise_px else x2c.copy()
    k = int(round(outlier_frac * n))
    out = np.sort(rng.choice(n, k, replace=False)) if k else np.zeros(0, int)
    x2[out] = np.stack([rng.uniform(0, WIDTH, k), rng.uniform(0, HEIGHT, k)], 1)
    return TwoView(R, t, K1, K2, X1, x1c, x2c, x1, x2, out)


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> float:
    """Angle of R_est R_gt^T via scipy's quaternion conversion (independent of deepfepe.geometry).

    (cv2.Rodrigues would also do, but it returns exactly 0 below about 6e-4 degrees.)
    """
    dR = np.asarray(R_est, np.float64) @ np.asarray(R_gt, np.float64).T
    return float(np.rad2deg(Rotation.from_matrix(dR).magnitude()))


def translation_error_deg(t_est: np.ndarray, t_gt: np.ndarray) -> float:
    """Angle between directions (sign-sensitive), arccos of the normalised dot product."""
    a = np.asarray(t_est, np.float64) / np.linalg.norm(t_est)
    b = np.asarray(t_gt, np.float64) / np.linalg.norm(t_gt)
    return float(np.rad2deg(np.arccos(np.clip(a @ b, -1.0, 1.0))))
