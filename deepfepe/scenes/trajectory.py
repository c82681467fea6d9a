"""Procedural driving trajectories with KITTI-like per-frame motion statistics.

Frames follow KITTI's camera convention: x right, y down, z forward. The world frame is the
camera frame of frame 0, so the road is the plane ``y = camera_height`` and poses are
camera-to-world matrices ``T_w_c`` (what KITTI's ``poses/XX.txt`` stores).

The car drives straight with small heading noise and, at random, makes smooth turns whose
yaw rate ramps up and down (KITTI seq 00: per-frame rotation median 0.34 deg, p95 3.3 deg,
max 4.8 deg). The body pitches and rolls as a stationary AR(1) process around zero.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np


@dataclass(frozen=True)
class MotionParams:
    """Per-frame motion statistics (see ``params.yaml: domains.*.render.motion``)."""

    speed_mean: float
    speed_std: float
    turn_probability: float
    turn_angle_deg: tuple[float, float]
    turn_rate_deg: tuple[float, float]
    yaw_jitter_deg: float
    pitch_std_deg: float
    roll_std_deg: float
    height_jitter: float

    @classmethod
    def from_params(cls, p: Mapping[str, Any]) -> "MotionParams":
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in p.items()})


def rot_x(a: np.ndarray | float) -> np.ndarray:
    """Rotation about the x axis by angle ``a`` (radians). (...) -> (..., 3, 3)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def rot_y(a: np.ndarray | float) -> np.ndarray:
    """Rotation about the (downward) y axis: positive angles turn the forward axis to the right."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def rot_z(a: np.ndarray | float) -> np.ndarray:
    """Rotation about the forward z axis (roll)."""
    a = np.asarray(a, dtype=np.float64)
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


def _yaw_rates(n: int, m: MotionParams, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame heading change (radians) and a 0..1 'turning' indicator, both (n,)."""
    rates = np.zeros(n)
    turning = np.zeros(n)
    i = 0
    # No turn in the first frames so every sequence starts on a straight.
    rates[: min(n, 10)] = 0.0
    i = 10
    while i < n:
        if rng.random() < m.turn_probability:
            total = np.deg2rad(rng.uniform(*m.turn_angle_deg)) * rng.choice([-1.0, 1.0])
            peak = np.deg2rad(rng.uniform(*m.turn_rate_deg))
            # A raised-cosine rate profile of length L integrates to peak * L / 2.
            length = max(4, int(round(2.0 * abs(total) / peak)))
            prof = 0.5 * (1.0 - np.cos(2.0 * np.pi * (np.arange(length) + 0.5) / length))
            prof *= total / prof.sum()
            j = min(n, i + length)
            rates[i:j] = prof[: j - i]
            turning[i:j] = 1.0
            i = j + 15  # a straight stretch after every turn
        else:
            i += 1
    rates += np.deg2rad(m.yaw_jitter_deg) * rng.standard_normal(n)
    return rates, turning


def _ar1(n: int, std: float, rho: float, rng: np.random.Generator) -> np.ndarray:
    """Stationary AR(1) series with marginal std ``std`` and lag-one correlation ``rho``."""
    x = np.zeros(n)
    if n == 0 or std == 0:
        return x
    x[0] = std * rng.standard_normal()
    innov = std * np.sqrt(1.0 - rho**2)
    for k in range(1, n):
        x[k] = rho * x[k - 1] + innov * rng.standard_normal()
    return x


def generate_trajectory(n_frames: int, motion: MotionParams, rng: np.random.Generator) -> np.ndarray:
    """Camera-to-world poses of a procedural drive.

    Args:
        n_frames: number of frames N (>= 1).
        motion: per-frame statistics.
        rng: the sequence's random generator.
    Returns:
        (N, 4, 4) float64 poses T_w_c; frame 0 is the identity.
    """
    if n_frames < 1:
        raise ValueError(f"n_frames must be >= 1, got {n_frames}")
    rates, turning = _yaw_rates(n_frames, motion, rng)
    heading = np.concatenate([[0.0], np.cumsum(rates[:-1])])
    # Cars slow down in turns; speed varies smoothly (AR(1)) otherwise.
    speed = motion.speed_mean + _ar1(n_frames, motion.speed_std, 0.97, rng)
    speed *= 1.0 - 0.35 * turning
    speed = np.clip(speed, 0.25 * motion.speed_mean, None)
    steps = speed[:, None] * np.stack([np.sin(heading), np.zeros(n_frames), np.cos(heading)], -1)
    pos = np.concatenate([np.zeros((1, 3)), np.cumsum(steps[:-1], axis=0)])
    pitch = _ar1(n_frames, np.deg2rad(motion.pitch_std_deg), 0.6, rng)
    roll = _ar1(n_frames, np.deg2rad(motion.roll_std_deg), 0.6, rng)
    pos[:, 1] = _ar1(n_frames, motion.height_jitter, 0.5, rng)
    pitch -= pitch[0]
    roll -= roll[0]
    pos[:, 1] -= pos[0, 1]
    rot = rot_y(heading) @ rot_x(pitch) @ rot_z(roll)
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    poses[:, :3, :3] = rot
    poses[:, :3, 3] = pos
    return poses


def path_samples(poses: np.ndarray, spacing: float, extend_back: float, extend_ahead: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample the ground track of a trajectory at equal arc length.

    The track is extended straight behind the first and beyond the last frame so the scene
    has geometry everywhere the camera can see.

    Args:
        poses: (N, 4, 4) camera-to-world poses.
        spacing: metres between samples.
        extend_back, extend_ahead: metres of straight road added before / after.
    Returns:
        points (M, 2) ground positions (x, z) and headings (M,) in radians (yaw about y).
    """
    xz = poses[:, [0, 2], 3]
    fwd = poses[:, :3, 2]
    if len(xz) >= 2:
        d0 = xz[1] - xz[0]
        d1 = xz[-1] - xz[-2]
    else:
        d0 = d1 = np.array([fwd[0, 0], fwd[0, 2]])
    d0 = d0 / max(np.linalg.norm(d0), 1e-9)
    d1 = d1 / max(np.linalg.norm(d1), 1e-9)
    back = xz[0] - d0 * extend_back
    ahead = xz[-1] + d1 * extend_ahead
    track = np.concatenate([back[None], xz, ahead[None]])
    seg = np.linalg.norm(np.diff(track, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-6])
    track = track[keep]
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(track, axis=0), axis=1))])
    s = np.arange(0.0, arc[-1], spacing)
    pts = np.stack([np.interp(s, arc, track[:, 0]), np.interp(s, arc, track[:, 1])], -1)
    d = np.gradient(pts, axis=0)
    headings = np.arctan2(d[:, 0], d[:, 1])
    return pts, headings
