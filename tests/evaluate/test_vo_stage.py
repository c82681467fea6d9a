"""Tests for deepfepe.evaluate.vo: chaining per-pair estimates and the `vo` stage on a tiny layout."""
from __future__ import annotations

import copy
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.spatial.transform import Rotation

from deepfepe.config import load_params, validate
from deepfepe.sequences.kitti import write_sequence
from deepfepe.sequences.kitti_poses import read_kitti_poses
from deepfepe.evaluate.odometry import kitti_metric
from deepfepe.pose.classical import POSE_COLUMNS
from deepfepe.evaluate.vo import evaluate_vo, sequence_trajectory

PARAMS_FILE = Path(__file__).resolve().parents[2] / "params.yaml"

K = np.array([[241.0, 0.0, 207.5], [0.0, 241.0, 63.5], [0.0, 0.0, 1.0]])


def relative(poses: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(R, t) with X_{i+1} = R X_i + t, from camera-to-world poses (numpy reference)."""
    rel = np.linalg.inv(poses[1:]) @ poses[:-1]
    return rel[:, :3, :3], rel[:, :3, 3]


def chain_unit(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Reference chaining: T_{i+1} = T_i inv([R_i | t_i / |t_i|])."""
    out = [np.eye(4)]
    for Ri, ti in zip(R, t):
        M = np.eye(4)
        M[:3, :3], M[:3, 3] = Ri, ti / np.linalg.norm(ti)
        out.append(out[-1] @ np.linalg.inv(M))
    return np.array(out)


def pairs_frame(seq: str, R: np.ndarray, t: np.ndarray, failed=None, start: int = 0) -> pd.DataFrame:
    n = len(R)
    df = pd.DataFrame(np.hstack([R.reshape(n, 9), t]), columns=POSE_COLUMNS)
    df.insert(0, "seq", seq)
    df.insert(1, "frame1", np.arange(start, start + n))
    df.insert(2, "frame2", np.arange(start, start + n) + 1)
    df["failed"] = np.zeros(n, int) if failed is None else np.asarray(failed, int)
    df["rot_err_deg"] = 0.0
    return df


def curvy_drive(n: int, seed: int = 0, speed: float = 1.0) -> np.ndarray:
    """Camera-to-world poses of a car driving forward (+z of the camera) while turning, gently."""
    rng = np.random.default_rng(seed)
    T = [np.eye(4)]
    for _ in range(n - 1):
        step = np.eye(4)
        step[:3, :3] = Rotation.from_euler("yxz", [rng.normal(0, 0.03), rng.normal(0, 0.005), rng.normal(0, 0.005)]).as_matrix()
        v = np.array([rng.normal(0, 0.02), rng.normal(0, 0.01), 1.0])
        step[:3, 3] = speed * v / np.linalg.norm(v)  # exactly `speed` metres per frame
        T.append(T[-1] @ step)
    return np.array(T)


# --------------------------------------------------------------------- sequence_trajectory


def test_trajectory_of_true_relative_poses():
    gt = curvy_drive(25)
    R, t = relative(gt)
    rng = np.random.default_rng(1)
    df = pairs_frame("05", R, t * rng.uniform(0.2, 3.0, (len(t), 1)))  # arbitrary positive scales
    other = pairs_frame("06", R[:3], t[:3])
    mixed = pd.concat([other, df.sample(frac=1.0, random_state=0)], ignore_index=True)  # shuffled, another seq
    traj, n_failed = sequence_trajectory(mixed, "05", 25)
    assert traj.shape == (25, 4, 4) and n_failed == 0
    np.testing.assert_allclose(traj, gt, atol=1e-9)  # unit steps == the true 1 m steps
    np.testing.assert_allclose(traj, chain_unit(R, t), atol=1e-9)


def test_trajectory_rescales_to_unit_steps():
    gt = curvy_drive(12, seed=2, speed=2.5)
    R, t = relative(gt)
    traj, _ = sequence_trajectory(pairs_frame("00", R, t), "00", 12)
    steps = np.linalg.norm(np.diff(traj[:, :3, 3], axis=0), axis=1)
    np.testing.assert_allclose(steps, 1.0, atol=1e-12)
    np.testing.assert_allclose(traj[:, :3, :3], gt[:, :3, :3], atol=1e-9)
    np.testing.assert_allclose(traj[:, :3, 3], gt[:, :3, 3] / 2.5, atol=1e-9)


@pytest.mark.parametrize("drop", ["first", "middle", "last", "all"])
def test_missing_pair_raises(drop):
    gt = curvy_drive(10)
    R, t = relative(gt)
    df = pairs_frame("00", R, t)
    df = {"first": df.iloc[1:], "middle": df.drop(index=4), "last": df.iloc[:-1], "all": df.iloc[:0]}[drop]
    with pytest.raises(ValueError, match="sequence 00"):
        sequence_trajectory(df, "00", 10)


def test_wrong_frames_raise():
    gt = curvy_drive(6)
    R, t = relative(gt)
    with pytest.raises(ValueError):
        sequence_trajectory(pairs_frame("00", R, t, start=1), "00", 6)  # frames 1..6, not 0..5
    df = pairs_frame("00", R, t)
    df.loc[2, "frame2"] = 4  # not consecutive
    with pytest.raises(ValueError):
        sequence_trajectory(df, "00", 6)
    with pytest.raises(ValueError):
        sequence_trajectory(pairs_frame("00", R, t), "00", 7)  # the sequence has more frames


def test_failed_pairs_become_identity_and_unit_forward_step():
    gt = curvy_drive(8, seed=3)
    R, t = relative(gt)
    failed = np.array([0, 0, 1, 0, 1, 0, 0])
    R_bad, t_bad = R.copy(), t.copy()
    R_bad[failed == 1] = Rotation.from_euler("y", 40, degrees=True).as_matrix()  # garbage the fill replaces
    t_bad[failed == 1] = [5.0, -3.0, 1.0]
    traj, n_failed = sequence_trajectory(pairs_frame("00", R_bad, t_bad, failed), "00", 8)
    assert n_failed == 2
    for i in range(7):
        step = np.linalg.inv(traj[i]) @ traj[i + 1]  # pose of camera i+1 in camera i
        if failed[i]:
            np.testing.assert_allclose(step[:3, :3], np.eye(3), atol=1e-12)
            # Straight ahead: one unit along camera i's optical axis (+z).
            np.testing.assert_allclose(step[:3, 3], [0.0, 0.0, 1.0], atol=1e-12)
        else:
            np.testing.assert_allclose(step, np.linalg.inv(gt[i]) @ gt[i + 1], atol=1e-9)
    # Equivalently: the fill is the relative pose (I, (0, 0, -1)) of a forward drive.
    R_fill, t_fill = R.copy(), t.copy()
    R_fill[failed == 1], t_fill[failed == 1] = np.eye(3), [0.0, 0.0, -1.0]
    np.testing.assert_allclose(traj, chain_unit(R_fill, t_fill), atol=1e-9)


def test_seq_ids_compared_as_strings():
    gt = curvy_drive(5)
    R, t = relative(gt)
    df = pairs_frame("9", R, t)
    with pytest.raises(ValueError):
        sequence_trajectory(df, "09", 5)  # "9" is another sequence than "09"


# --------------------------------------------------------------------- evaluate_vo


N_FRAMES = 40


def straight_drive(n: int) -> np.ndarray:
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, 2, 3] = np.arange(n, dtype=float)  # 1 m per frame along +z
    return T


def make_params(root, seqs) -> dict:
    p = copy.deepcopy(load_params([PARAMS_FILE]))
    p["domains"]["tiny-kitti"] = {"source": "disk", "root": str(root), "splits": {"train": [], "val": [], "test": list(seqs)}}
    p["evaluation"]["domains"] = list(p["evaluation"]["domains"]) + ["tiny-kitti"]
    p["evaluation"]["vo"] = {"domain": "tiny-kitti", "lengths_m": [10.0, 20.0], "step_frames": 10, "align": True}
    return validate(p)


@pytest.fixture(scope="module")
def layout(tmp_path_factory):
    root = tmp_path_factory.mktemp("kitti")
    rng = np.random.default_rng(0)
    gts = {"00": straight_drive(N_FRAMES), "03": curvy_drive(N_FRAMES, seed=5)}
    for seq, gt in gts.items():
        images = (rng.integers(0, 256, (16, 24, 3)).astype(np.uint8) for _ in range(N_FRAMES))
        write_sequence(root, seq, images, K, gt)
    return root, gts


def test_evaluate_vo_exact_poses(layout, tmp_path):
    root, gts = layout
    params = make_params(root, ["00", "03"])
    frames = []
    for seq, gt in gts.items():
        R, t = relative(gt)
        frames.append(pairs_frame(seq, R, t / np.linalg.norm(t, axis=1, keepdims=True)))
    csv = tmp_path / "pairs.csv"
    pd.concat(frames).to_csv(csv, index=False)
    out = tmp_path / "vo"
    res = evaluate_vo(params, csv, out)
    assert set(res) == {"00", "03"}
    for seq, gt in gts.items():
        r = res[seq]
        assert r["t_err_percent"] == pytest.approx(0.0, abs=1e-6)
        # (arccos of the trace, as in the devkit, resolves angles only down to ~1e-8 rad)
        assert r["r_err_deg_per_100m"] == pytest.approx(0.0, abs=1e-4)
        assert r["n_failed"] == 0
        assert r["path_length_m"] == pytest.approx(39.0, abs=1e-9)
        np.testing.assert_allclose(read_kitti_poses(out / f"{seq}.txt"), gt, atol=1e-9)
    # Segments start at frames 0, 10, 20, 30 and end past L = 10 / 20 m of a 39 m path:
    # 0 -> 11, 21; 10 -> 21, 31; 20 -> 31; none from 30.
    assert res["00"]["num_segments"] == 5


def test_evaluate_vo_with_errors_and_failures(layout, tmp_path):
    root, gts = layout
    params = make_params(root, ["00"])
    gt = gts["00"]
    R, t = relative(gt)
    # A steady 0.3 deg/frame yaw drift, one failed pair.
    R_est = Rotation.from_euler("y", 0.3, degrees=True).as_matrix() @ R
    failed = np.zeros(N_FRAMES - 1, int)
    failed[17] = 1
    csv = tmp_path / "pairs.csv"
    pairs_frame("00", R_est, t, failed).to_csv(csv, index=False)
    res = evaluate_vo(params, csv, tmp_path / "vo")["00"]
    assert res["n_failed"] == 1
    R_ref, t_ref = R_est.copy(), t.copy()
    R_ref[17], t_ref[17] = np.eye(3), [0.0, 0.0, -1.0]
    est = chain_unit(R_ref, t_ref)
    np.testing.assert_allclose(read_kitti_poses(tmp_path / "vo" / "00.txt"), est, atol=1e-9)
    m = kitti_metric(gt, est, lengths=[10.0, 20.0], step=10, align=True)
    assert res["t_err_percent"] == pytest.approx(m["t_err_percent"], rel=1e-9)
    assert res["r_err_deg_per_100m"] == pytest.approx(m["r_err_deg_per_100m"], rel=1e-9)
    assert res["num_segments"] == m["num_segments"] == 5
    # Closed form: a segment's rotation error is 0.3 deg per non-failed step it spans (pure yaw
    # about a straight path). Segments (first -> last frame, L): 0->11 (10 m, 11 steps),
    # 0->21 (20 m, 20 good steps), 10->21 (10 m, 10 good), 10->31 (20 m, 20 good), 20->31 (10 m, 11).
    per_m = np.array([0.3 * 11 / 10, 0.3 * 20 / 20, 0.3 * 10 / 10, 0.3 * 20 / 20, 0.3 * 11 / 10])
    assert res["r_err_deg_per_100m"] == pytest.approx(per_m.mean() * 100, rel=1e-9)
    assert res["t_err_percent"] > 1.0


def test_evaluate_vo_missing_sequence_in_pairs(layout, tmp_path):
    root, gts = layout
    params = make_params(root, ["00", "03"])
    R, t = relative(gts["00"])
    csv = tmp_path / "pairs.csv"
    pairs_frame("00", R, t).to_csv(csv, index=False)
    with pytest.raises(ValueError, match="sequence 03"):
        evaluate_vo(params, csv, tmp_path / "vo")
