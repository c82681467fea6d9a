"""Virtual camera motions of DeepF training pairs: the new pose must be the one OpenCV recovers
from the moved points, and what is left alone must stay bit for bit."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from deepfepe.train.motion_augment import augment_motion, rotate_points, rotation_from_angles
from tests.pose.synthetic_two_view import HEIGHT, WIDTH, make_scene

ON = {"probability": 1.0, "yaw_deg": 40.0, "pitch_deg": 10.0, "roll_deg": 30.0, "swap_probability": 0.5, "min_valid": 32}


def batch(seeds: list[int], n: int = 300) -> dict[str, torch.Tensor]:
    """Exact forward-driving pairs (no noise, no outliers), camera 2 with its own principal point."""
    K2 = np.array([[250.0, 0.0, 200.0], [0.0, 250.0, 60.0], [0.0, 0.0, 1.0]])
    scenes = [make_scene(s, n=n, noise_px=0.0, outlier_frac=0.0, K2=K2) for s in seeds]
    st = lambda f: torch.from_numpy(np.stack([f(s) for s in scenes]))
    B = len(seeds)
    return {"pts1": st(lambda s: s.x1).float(), "pts2": st(lambda s: s.x2).float(), "score": torch.rand(B, n),
            "valid": torch.ones(B, n, dtype=torch.bool), "K1": st(lambda s: s.K1), "K2": st(lambda s: s.K2),
            "R": st(lambda s: s.R), "t": st(lambda s: s.t), "image_size": torch.tensor([[HEIGHT, WIDTH]] * B, dtype=torch.float32)}


def opencv_pose(x1: np.ndarray, x2: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, unit t recovered by OpenCV from exact matches (normalised by each camera's own K)."""
    n1 = cv2.undistortPoints(x1.reshape(-1, 1, 2).astype(np.float64), K1, None).reshape(-1, 2)
    n2 = cv2.undistortPoints(x2.reshape(-1, 1, 2).astype(np.float64), K2, None).reshape(-1, 2)
    E, _ = cv2.findEssentialMat(n1, n2, np.eye(3), method=cv2.RANSAC, prob=0.999999, threshold=1e-4)
    _, R, t, _ = cv2.recoverPose(E[:3], n1, n2, np.eye(3))
    return R, t.reshape(3)


def test_rotation_from_angles_is_intrinsic_yaw_pitch_roll():
    rng = np.random.default_rng(0)
    a = rng.uniform(-1.0, 1.0, (5, 3))
    ref = Rotation.from_euler("YXZ", a).as_matrix()
    np.testing.assert_allclose(rotation_from_angles(a[:, 0], a[:, 1], a[:, 2]), ref, atol=1e-12)
    # A pure yaw turns the optical axis towards +x (camera x right, z forward).
    Q = rotation_from_angles(np.array([np.pi / 2]), np.zeros(1), np.zeros(1))[0]
    np.testing.assert_allclose(Q @ np.array([0.0, 0.0, 1.0]), [1.0, 0.0, 0.0], atol=1e-12)


def test_rotate_points_matches_projecting_the_turned_rays():
    b = batch([3])
    Q = torch.from_numpy(Rotation.from_euler("YXZ", [0.3, -0.1, 0.4]).as_matrix())[None]
    uv, inside = rotate_points(b["pts1"].double(), b["K1"], Q, b["image_size"])
    K = b["K1"][0].numpy()
    rays = np.hstack([b["pts1"][0].double().numpy(), np.ones((300, 1))]) @ np.linalg.inv(K).T
    proj, _ = cv2.projectPoints(rays @ Q[0].numpy().T, np.zeros(3), np.zeros(3), K, None)
    proj = proj.reshape(-1, 2)
    np.testing.assert_allclose(uv[0].numpy(), proj, atol=1e-6)
    want = (proj[:, 0] >= 0) & (proj[:, 0] <= WIDTH - 1) & (proj[:, 1] >= 0) & (proj[:, 1] <= HEIGHT - 1)
    assert inside[0].numpy().tolist() == want.tolist() and 0 < want.sum() < 300


def test_augmented_pose_is_what_opencv_recovers_from_the_moved_points():
    b = batch(list(range(6)))
    out = augment_motion(b, ON, np.random.default_rng(1))
    moved = 0
    for i in range(6):
        v = out["valid"][i].numpy()
        x1, x2 = out["pts1"][i].double().numpy()[v], out["pts2"][i].double().numpy()[v]
        K1, K2 = out["K1"][i].numpy(), out["K2"][i].numpy()
        # Every kept match lies inside both images.
        for x in (x1, x2):
            assert (x[:, 0] >= 0).all() and (x[:, 0] <= WIDTH - 1).all() and (x[:, 1] >= 0).all() and (x[:, 1] <= HEIGHT - 1).all()
        R, t = opencv_pose(x1, x2, K1, K2)
        t_aug = out["t"][i].numpy()
        assert np.linalg.norm(t_aug) == pytest.approx(np.linalg.norm(b["t"][i].numpy()))
        np.testing.assert_allclose(R, out["R"][i].numpy(), atol=2e-3)
        np.testing.assert_allclose(t, t_aug / np.linalg.norm(t_aug), atol=2e-3)
        moved += int(not torch.equal(out["R"][i], b["R"][i]))
    assert moved == 6  # probability 1: every pair turned (the draws keep >= 32 matches here)
    # The epipole left the image centre: the translations now point well off the optical axis.
    off_axis = np.degrees(np.arccos(np.abs(out["t"][:, 2].numpy()) / out["t"].norm(dim=1).numpy()))
    assert off_axis.max() > 15.0


def test_swap_only_exchanges_the_views_and_inverts_the_pose():
    b = batch([0, 1, 2, 4])
    cfg = {**ON, "probability": 0.0, "swap_probability": 1.0}
    out = augment_motion(b, cfg, np.random.default_rng(0))
    assert torch.equal(out["pts1"], b["pts2"]) and torch.equal(out["pts2"], b["pts1"])
    assert torch.equal(out["K1"], b["K2"]) and torch.equal(out["K2"], b["K1"])
    for i in range(4):
        R, t = opencv_pose(out["pts1"][i].double().numpy(), out["pts2"][i].double().numpy(), out["K1"][i].numpy(), out["K2"][i].numpy())
        np.testing.assert_allclose(R, b["R"][i].numpy().T, atol=2e-3)
        ref = -b["R"][i].numpy().T @ b["t"][i].numpy()
        np.testing.assert_allclose(t, ref / np.linalg.norm(ref), atol=2e-3)


def test_off_leaves_the_batch_alone_and_a_seed_gives_one_batch():
    b = batch([5, 6])
    off = augment_motion(b, {**ON, "probability": 0.0, "swap_probability": 0.0}, np.random.default_rng(0))
    assert all(torch.equal(off[k], b[k]) for k in b)
    a1 = augment_motion(b, ON, np.random.default_rng(7))
    a2 = augment_motion(b, ON, np.random.default_rng(7))
    assert all(torch.equal(a1[k], a2[k]) for k in b)


def test_a_pair_left_with_too_few_matches_keeps_its_own_motion():
    b = batch([0, 1])
    # A 60 deg yaw leaves only a sliver of each forward-driving image inside the turned one.
    cfg = {**ON, "yaw_deg": 60.0, "pitch_deg": 0.0, "roll_deg": 0.0, "swap_probability": 0.0, "min_valid": 300}
    out = augment_motion(b, cfg, np.random.default_rng(0))
    assert all(torch.equal(out[k], b[k]) for k in b)
