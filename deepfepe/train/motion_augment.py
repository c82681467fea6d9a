"""Virtual camera motions for DeepF training batches.

The training pairs are forward driving only, so the epipole sits near the image centre and the
matches flow outwards from it. A network that learns that pattern as its notion of "inlier" fails
on other motions (a sideways stereo pair). Two exact transforms of a pair give other motions
without new images, with the true pose still known:

* a **common virtual rotation** ``Q`` of both cameras about their centres (yaw, pitch, roll):
  each image point moves by the homography ``K Q K^-1``, and the pose becomes
  ``R' = Q R Q^T``, ``t' = Q t`` (``X2 = R X1 + t`` with ``X' = Q X`` in both frames). A yaw
  moves the epipole sideways, towards and past the image border; a roll turns the flow field.
  Points that leave the image (or go behind the camera) in either view become padding.
* **swapped views**: ``(x2, x1)`` with ``R' = R^T``, ``t' = -R^T t`` (backward motion: the
  matches flow towards the epipole).

The pixel noise of the matches is carried through the homography, so their statistics stay close
to the features' own at small angles.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
from torch import Tensor


def rotation_from_angles(yaw: np.ndarray, pitch: np.ndarray, roll: np.ndarray) -> np.ndarray:
    """(B, 3, 3) rotations ``Ry(yaw) @ Rx(pitch) @ Rz(roll)`` from (B,) angles in radians (camera
    axes: x right, y down, z forward; so yaw turns about the vertical axis)."""
    cy, sy = np.cos(yaw), np.sin(yaw)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cr, sr = np.cos(roll), np.sin(roll)
    one, zero = np.ones_like(yaw), np.zeros_like(yaw)
    Ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1), np.stack([-sy, zero, cy], -1)], -2)
    Rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cp, -sp], -1), np.stack([zero, sp, cp], -1)], -2)
    Rz = np.stack([np.stack([cr, -sr, zero], -1), np.stack([sr, cr, zero], -1), np.stack([zero, zero, one], -1)], -2)
    return Ry @ Rx @ Rz


def rotate_points(pts: Tensor, K: Tensor, Q: Tensor, image_size: Tensor) -> tuple[Tensor, Tensor]:
    """Map pixel points through ``K Q K^-1`` (the image of a camera turned by ``Q`` about its centre).

    Args:
        pts: (B, N, 2) pixels; K: (B, 3, 3); Q: (B, 3, 3); image_size: (B, 2) (h, w).
    Returns:
        (B, N, 2) mapped points (in the dtype of ``pts``) and a (B, N) bool mask: in front of the
        turned camera and inside ``[0, w - 1] x [0, h - 1]``.
    """
    K64, Q64 = K.to(torch.float64), Q.to(torch.float64)
    H = K64 @ Q64 @ torch.linalg.inv(K64)  # (B, 3, 3)
    x = torch.cat([pts.to(torch.float64), torch.ones_like(pts[..., :1], dtype=torch.float64)], -1)  # (B, N, 3)
    y = x @ H.transpose(1, 2)
    z = y[..., 2]
    front = z > 1e-9
    uv = y[..., :2] / torch.where(front, z, torch.ones_like(z))[..., None]
    h = image_size[:, 0].to(torch.float64)[:, None]
    w = image_size[:, 1].to(torch.float64)[:, None]
    inside = front & (uv[..., 0] >= 0) & (uv[..., 0] <= w - 1) & (uv[..., 1] >= 0) & (uv[..., 1] <= h - 1)
    return uv.to(pts.dtype), inside


def motion_augment_on(cfg: Mapping[str, Any] | None) -> bool:
    """Whether ``pe.train.motion_augment`` changes any pair (a turn or a swap has a chance)."""
    return bool(cfg) and (float(cfg["probability"]) > 0 or float(cfg["swap_probability"]) > 0)


def augment_motion(b: Mapping[str, Tensor], cfg: Mapping[str, Any], rng: np.random.Generator) -> dict[str, Tensor]:
    """A training batch with virtual camera motions applied to some of its pairs.

    Args:
        b: the batch of :meth:`deepfepe.train.deepf.PairSet.take`: pts1, pts2 (B, N, 2) pixels,
            score, valid (B, N), K1, K2, R (B, 3, 3), t (B, 3), image_size (B, 2).
        cfg: ``pe.train.motion_augment``: ``probability`` (share of pairs turned), ``yaw_deg``,
            ``pitch_deg``, ``roll_deg`` (each angle uniform in +-that), ``swap_probability``
            (share of pairs whose views are swapped, drawn independently), ``min_valid`` (a pair
            left with fewer valid matches after turning keeps its original motion).
        rng: the step's generator (the draws are in a fixed order, so a seed gives one batch).
    Returns:
        a new dict with the same keys; untouched pairs are bit for bit the input's.
    """
    B = int(b["pts1"].shape[0])
    turn = rng.random(B) < float(cfg["probability"])
    angles = [np.deg2rad(rng.uniform(-1.0, 1.0, B) * float(cfg[k])) for k in ("yaw_deg", "pitch_deg", "roll_deg")]
    swap = rng.random(B) < float(cfg["swap_probability"])
    out = dict(b)
    if swap.any():
        s = torch.from_numpy(swap).to(b["pts1"].device)
        sv = s[:, None, None]
        Rt = b["R"].transpose(1, 2)
        out["pts1"] = torch.where(sv, b["pts2"], b["pts1"])
        out["pts2"] = torch.where(sv, b["pts1"], b["pts2"])
        out["K1"] = torch.where(sv, b["K2"], b["K1"])
        out["K2"] = torch.where(sv, b["K1"], b["K2"])
        out["R"] = torch.where(sv, Rt, b["R"])
        out["t"] = torch.where(s[:, None], -(Rt @ b["t"][..., None])[..., 0], b["t"])
    if turn.any():
        dev = b["pts1"].device
        Q = torch.from_numpy(rotation_from_angles(*angles)).to(dev)
        p1, in1 = rotate_points(out["pts1"], out["K1"], Q, b["image_size"])
        p2, in2 = rotate_points(out["pts2"], out["K2"], Q, b["image_size"])
        valid = out["valid"] & in1 & in2
        ok = torch.from_numpy(turn).to(dev) & (valid.sum(-1) >= int(cfg["min_valid"]))
        okv = ok[:, None]
        centre = torch.stack([b["image_size"][:, 1] / 2, b["image_size"][:, 0] / 2], -1)[:, None, :].to(p1.dtype)
        keep = (okv & valid)[..., None]
        out["pts1"] = torch.where(okv[..., None], torch.where(keep, p1, centre), out["pts1"])
        out["pts2"] = torch.where(okv[..., None], torch.where(keep, p2, centre), out["pts2"])
        out["valid"] = torch.where(okv, valid, out["valid"])
        Q = Q.to(out["R"].dtype)
        out["R"] = torch.where(ok[:, None, None], Q @ out["R"] @ Q.transpose(1, 2), out["R"])
        out["t"] = torch.where(ok[:, None], (Q @ out["t"][..., None])[..., 0], out["t"])
    return out
