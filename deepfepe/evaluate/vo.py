"""The `vo` stage: chain a variant's per-pair poses into trajectories and score them (Table VI).

Each test sequence's consecutive-pair estimates (from the evaluate stage's per-pair file) are
chained with unit-norm translation per step, Sim(3)-aligned to ground truth (Umeyama) and scored
with the KITTI metric. A pair the estimator failed on contributes the identity rotation and a
unit step straight ahead (the constant-velocity guess), and is counted.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd

from deepfepe.sequences.kitti import load_sequence
from deepfepe.sequences.kitti_poses import write_kitti_poses
from deepfepe.evaluate.odometry import kitti_metric, vo_trajectory
from deepfepe.pose.classical import POSE_COLUMNS
from deepfepe.paths import domain_root


def chain_pairs(R: np.ndarray, t: np.ndarray, failed: np.ndarray) -> np.ndarray:
    """(M + 1, 4, 4) camera-to-world trajectory of M consecutive relative poses R (M, 3, 3), unit t
    (M, 3), X2 = R X1 + t. A failed pair (M,) bool counts as the identity rotation and one unit
    step straight ahead (the constant-velocity guess)."""
    R, t = np.array(R, np.float64), np.array(t, np.float64)
    failed = np.asarray(failed, bool)
    R[failed] = np.eye(3)
    t[failed] = [0.0, 0.0, -1.0]  # X2 = X1 - (0, 0, 1): camera 2 one unit ahead along +z
    return vo_trajectory(R, t)


def sequence_trajectory(pairs: pd.DataFrame, seq: str, n_frames: int) -> tuple[np.ndarray, int]:
    """Chained (n_frames, 4, 4) camera-to-world trajectory of one sequence and its failure count."""
    df = pairs[pairs["seq"].astype(str) == seq].sort_values("frame1")
    expected = np.arange(n_frames - 1)
    if len(df) != n_frames - 1 or not np.array_equal(df["frame1"].to_numpy(), expected) or not np.array_equal(df["frame2"].to_numpy(), expected + 1):
        raise ValueError(f"sequence {seq}: per-pair file has {len(df)} consecutive pairs, expected {n_frames - 1} (frames 0..{n_frames - 1})")
    failed = df["failed"].to_numpy() == 1
    R = df[POSE_COLUMNS[:9]].to_numpy().reshape(-1, 3, 3)
    return chain_pairs(R, df[POSE_COLUMNS[9:]].to_numpy(), failed), int(failed.sum())


def evaluate_vo(params: Mapping[str, Any], pairs_csv: str | Path, out_dir: str | Path) -> dict[str, Any]:
    """KITTI metric per test sequence of the VO domain; writes ``<out_dir>/<seq>.txt`` trajectories.

    Returns:
        {seq: {t_err_percent, r_err_deg_per_100m, num_segments, n_failed, path_length_m,
        per_length: {L: {t_err_percent, r_err_deg_per_100m, num_segments}}}}.
    """
    vo = params["evaluation"]["vo"]
    dom = params["domains"][vo["domain"]]
    pairs = pd.read_csv(pairs_csv, dtype={"seq": str})
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    result: dict[str, Any] = {}
    for seq in dom["splits"]["test"]:
        s = load_sequence(domain_root(params, vo["domain"]), seq, check_images=False)
        est, n_failed = sequence_trajectory(pairs, seq, len(s))
        m = kitti_metric(s.poses, est, lengths=vo["lengths_m"], step=int(vo["step_frames"]), align=bool(vo["align"]))
        write_kitti_poses(out_dir / f"{seq}.txt", est)
        steps = np.linalg.norm(np.diff(s.poses[:, :3, 3], axis=0), axis=1)
        result[seq] = {
            "t_err_percent": float(m["t_err_percent"]),
            "r_err_deg_per_100m": float(m["r_err_deg_per_100m"]),
            "num_segments": int(m["num_segments"]),
            "n_failed": n_failed,
            "path_length_m": float(steps.sum()),
            "per_length": {f"{L:g}": {k: (float(v) if k != "num_segments" else int(v)) for k, v in pl.items()}
                           for L, pl in m["per_length"].items()},
        }
    return result
