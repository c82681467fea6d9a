"""Tests for deepfepe.geometry.pose against OpenCV, scipy and numpy references."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation as SciRot

from deepfepe.geometry import (
    GeometryError,
    decompose_essential,
    essential_from_pose,
    fundamental_from_pose,
    quaternion_to_rotation,
    relative_pose,
    rotation_angle,
    rotation_error_deg,
    rotation_to_quaternion,
    sampson_distance,
    translation_error_deg,
    weighted_eight_point,
    essential_from_fundamental,
)

from .conftest import np_axis_angle


def np_rot_err_deg(Ra: np.ndarray, Rb: np.ndarray) -> float:
    rvec, _ = cv2.Rodrigues(Ra @ Rb.T)
    return float(np.rad2deg(np.linalg.norm(rvec)))


def np_dir_err_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.rad2deg(np.arccos(np.clip(c, -1, 1))))


def np_cheirality_count(R: np.ndarray, t: np.ndarray, X1_dir: np.ndarray, x2_dir: np.ndarray) -> int:
    """Number of points triangulated (midpoint-free linear DLT in normalised coords) in front of both cameras."""
    P1 = np.c_[np.eye(3), np.zeros(3)]
    P2 = np.c_[R, t]
    count = 0
    for a, b in zip(X1_dir, x2_dir):
        A = np.stack([a[0] * P1[2] - P1[0], a[1] * P1[2] - P1[1], b[0] * P2[2] - P2[0], b[1] * P2[2] - P2[1]])
        X = np.linalg.svd(A)[2][-1]
        X = X[:3] / X[3]
        count += int(X[2] > 0 and (R @ X + t)[2] > 0)
    return count


# ----------------------------------------------------------------------------- decompose_essential


def test_decompose_contains_ground_truth(scenes):
    R, t = decompose_essential(scenes.torch("E") * -4.2)  # any scale / sign
    assert R.shape == (scenes.B, 4, 3, 3) and t.shape == (scenes.B, 4, 3)
    I = torch.eye(3, dtype=torch.float64)
    np.testing.assert_allclose((R @ R.transpose(-1, -2)).numpy(), I.expand_as(R).numpy(), atol=1e-12)
    np.testing.assert_allclose(torch.linalg.det(R).numpy(), 1.0, atol=1e-12)
    np.testing.assert_allclose(t.norm(dim=-1).numpy(), 1.0, atol=1e-12)
    # order: (R1,t), (R1,-t), (R2,t), (R2,-t)
    np.testing.assert_allclose(R[:, 0].numpy(), R[:, 1].numpy(), atol=0)
    np.testing.assert_allclose(R[:, 2].numpy(), R[:, 3].numpy(), atol=0)
    np.testing.assert_allclose(t[:, 0].numpy(), -t[:, 1].numpy(), atol=0)
    np.testing.assert_allclose(t[:, 0].numpy(), t[:, 2].numpy(), atol=0)
    for b in range(scenes.B):
        matches = [
            k for k in range(4)
            if np_rot_err_deg(R[b, k].numpy(), scenes.R[b]) < 1e-6 and np_dir_err_deg(t[b, k].numpy(), scenes.t[b]) < 1e-6
        ]
        assert len(matches) == 1
        # each candidate reproduces E up to scale
        for k in range(4):
            Ek = essential_from_pose(R[b, k][None], t[b, k][None])[0].numpy()
            En = scenes.E[b] / np.linalg.norm(scenes.E[b])
            Ek = Ek / np.linalg.norm(Ek)
            assert min(np.abs(Ek - En).max(), np.abs(Ek + En).max()) < 1e-10


def test_decompose_vs_opencv_decomposeEssentialMat(scenes):
    R, t = decompose_essential(scenes.torch("E"))
    for b in range(scenes.B):
        R1, R2, t_cv = cv2.decomposeEssentialMat(scenes.E[b])
        ours = [R[b, 0].numpy(), R[b, 2].numpy()]
        for R_cv in (R1, R2):
            assert min(np_rot_err_deg(R_cv, Ro) for Ro in ours) < 1e-6
        assert min(np_dir_err_deg(t_cv.ravel(), t[b, 0].numpy()), np_dir_err_deg(-t_cv.ravel(), t[b, 0].numpy())) < 1e-6


def test_decompose_vs_opencv_recoverPose(scenes):
    R, t = decompose_essential(scenes.torch("E"))
    K_inv = np.linalg.inv(scenes.K)
    for b in range(scenes.B):
        E = scenes.E[b] / np.linalg.norm(scenes.E[b])
        n_good, R_cv, t_cv, _ = cv2.recoverPose(E, scenes.x1[b], scenes.x2[b], scenes.K)
        assert n_good > scenes.N // 2  # cv2 drops points beyond 50 baselines
        # OpenCV's cheirality choice is one of our candidates ...
        errs = [np_rot_err_deg(R[b, k].numpy(), R_cv) + np_dir_err_deg(t[b, k].numpy(), t_cv.ravel()) for k in range(4)]
        k_cv = int(np.argmin(errs))
        assert errs[k_cv] < 1e-6
        # ... the ground truth ...
        assert np_rot_err_deg(R_cv, scenes.R[b]) < 1e-6 and np_dir_err_deg(t_cv.ravel(), scenes.t[b]) < 1e-6
        # ... and the one that our own numpy cheirality test selects.
        d1 = np.c_[scenes.x1[b], np.ones(scenes.N)] @ K_inv.T
        d2 = np.c_[scenes.x2[b], np.ones(scenes.N)] @ K_inv.T
        counts = [np_cheirality_count(R[b, k].numpy(), t[b, k].numpy(), d1[:20], d2[:20]) for k in range(4)]
        assert int(np.argmax(counts)) == k_cv and counts[k_cv] == 20


def test_decompose_errors():
    with pytest.raises(ValueError, match=r"batch element\(s\) \[1\]: E contains non-finite"):
        decompose_essential(torch.stack([torch.eye(3), torch.full((3, 3), float("nan"))]))
    with pytest.raises(ValueError, match=r"\[0\]: E is all zeros"):
        decompose_essential(torch.zeros(1, 3, 3))


def test_pipeline_eight_point_to_pose(scenes):
    """F from the solver -> E = K^T F K -> candidates: one matches the ground truth pose."""
    F = weighted_eight_point(scenes.torch("x1"), scenes.torch("x2"))
    K = scenes.torch("K").expand(scenes.B, 3, 3)
    R, t = decompose_essential(essential_from_fundamental(F, K, K))
    err = rotation_error_deg(R, scenes.torch("R")[:, None]) + translation_error_deg(t, scenes.torch("t")[:, None])
    assert float(err.min(dim=1).values.max()) < 1e-6


# ----------------------------------------------------------------------------- quaternions


def _test_rotations() -> np.ndarray:
    rng = np.random.default_rng(0)
    Rs = list(SciRot.random(200, random_state=1).as_matrix())
    Rs.append(np.eye(3))
    for axis in np.eye(3).tolist() + [rng.normal(size=3) for _ in range(5)]:
        axis = np.asarray(axis) / np.linalg.norm(axis)
        for ang in (np.pi, np.pi - 1e-7, np.pi - 1e-3, 1e-9, 1e-4, 2.0):
            Rs.append(np_axis_angle(axis * ang))
    return np.stack(Rs)


def test_quaternion_vs_scipy_and_round_trip():
    Rn = _test_rotations()
    R = torch.as_tensor(Rn)
    q = rotation_to_quaternion(R)
    assert q.shape == (len(Rn), 4)
    np.testing.assert_allclose(q.norm(dim=-1).numpy(), 1.0, atol=1e-14)
    assert bool((q[:, 0] >= 0).all())
    q_sp = SciRot.from_matrix(Rn).as_quat()  # (x, y, z, w)
    q_sp = np.concatenate([q_sp[:, 3:], q_sp[:, :3]], -1)  # -> (w, x, y, z)
    # equal up to the sign (only ambiguous when w == 0: exact 180-degree rotations)
    diff = np.minimum(np.abs(q.numpy() - q_sp).max(-1), np.abs(q.numpy() + q_sp).max(-1))
    assert diff.max() < 1e-12
    generic = np.abs(q_sp[:, 0]) > 1e-6
    np.testing.assert_allclose(q.numpy()[generic], (q_sp * np.sign(q_sp[:, :1]))[generic], atol=1e-12)
    # round trips
    np.testing.assert_allclose(quaternion_to_rotation(q).numpy(), Rn, atol=1e-14)
    np.testing.assert_allclose(rotation_to_quaternion(quaternion_to_rotation(q)).numpy()[generic], q.numpy()[generic], atol=1e-13)


def test_quaternion_to_rotation_vs_scipy():
    rng = np.random.default_rng(3)
    q = rng.normal(size=(50, 4)) * rng.uniform(0.1, 10, (50, 1))  # not normalised, any sign
    R = quaternion_to_rotation(torch.as_tensor(q)).numpy()
    R_sp = SciRot.from_quat(np.concatenate([q[:, 1:], q[:, :1]], -1)).as_matrix()
    np.testing.assert_allclose(R, R_sp, atol=1e-14)
    np.testing.assert_allclose(quaternion_to_rotation(torch.as_tensor(-q)).numpy(), R, atol=1e-14)
    with pytest.raises(ValueError, match="zero norm"):
        quaternion_to_rotation(torch.zeros(2, 4))


def test_quaternion_batch_shapes_float32():
    R = torch.as_tensor(SciRot.random(12, random_state=2).as_matrix(), dtype=torch.float32).reshape(3, 4, 3, 3)
    q = rotation_to_quaternion(R)
    assert q.shape == (3, 4, 4) and q.dtype == torch.float32
    np.testing.assert_allclose(quaternion_to_rotation(q).numpy(), R.numpy(), atol=1e-6)


@pytest.mark.parametrize(
    "rvec",
    [
        [0.3, -0.2, 0.5],  # trace branch
        [3.0, 0.2, -0.1],  # x branch (near 180 about ~x)
        [0.1, -3.0, 0.2],  # y branch
        [0.2, 0.1, 3.05],  # z branch
    ],
)
def test_gradcheck_rotation_to_quaternion(rvec):
    R = torch.as_tensor(np_axis_angle(np.array(rvec))).requires_grad_(True)
    assert torch.autograd.gradcheck(rotation_to_quaternion, (R,))


def test_rotation_to_quaternion_gradient_finite_everywhere():
    R = torch.as_tensor(_test_rotations()).requires_grad_(True)
    rotation_to_quaternion(R).sum().backward()
    assert torch.isfinite(R.grad).all()


# ----------------------------------------------------------------------------- angles


def test_rotation_angle_vs_rodrigues():
    Rn = _test_rotations()
    ang = rotation_angle(torch.as_tensor(Rn)).numpy()
    ref = np.array([np.rad2deg(np.linalg.norm(cv2.Rodrigues(R)[0])) for R in Rn])
    ref_exact = np.rad2deg(np.linalg.norm(SciRot.from_matrix(Rn).as_rotvec(), axis=-1))
    np.testing.assert_allclose(ang, ref_exact, atol=1e-9)
    # cv2.Rodrigues returns exactly 0 for tiny angles and loses accuracy very close to 180 degrees
    far = (ref_exact > 1e-3) & (ref_exact < 179.9)
    np.testing.assert_allclose(ang[far], ref[far], atol=1e-9)


def test_rotation_angle_small_angles_accurate():
    """arccos((tr - 1) / 2) would give 0 or ~1e-6 deg of noise for these angles."""
    for theta in (1e-9, 1e-7, 1e-5):
        R = torch.as_tensor(np_axis_angle(np.array([0.6, -0.8, 0.0]) * theta))
        np.testing.assert_allclose(float(rotation_angle(R)), np.rad2deg(theta), rtol=1e-6)
    assert float(rotation_angle(torch.eye(3, dtype=torch.float64))) == 0.0
    R = torch.eye(3, dtype=torch.float64, requires_grad=True)
    rotation_angle(R).backward()
    assert torch.isfinite(R.grad).all()


def test_gradcheck_rotation_angle():
    R = torch.as_tensor(np_axis_angle(np.array([0.3, -0.4, 0.2]))).requires_grad_(True)
    assert torch.autograd.gradcheck(rotation_angle, (R,))


def test_rotation_error_deg():
    rng = np.random.default_rng(4)
    R_gt = SciRot.random(20, random_state=5).as_matrix()
    deltas = rng.normal(size=(20, 3))
    deltas *= (np.deg2rad(rng.uniform(0, 170, 20)) / np.linalg.norm(deltas, axis=1))[:, None]
    R_est = np.stack([np_axis_angle(d) @ R for d, R in zip(deltas, R_gt)])
    err = rotation_error_deg(torch.as_tensor(R_est), torch.as_tensor(R_gt)).numpy()
    np.testing.assert_allclose(err, np.rad2deg(np.linalg.norm(deltas, axis=1)), atol=1e-9)
    err_sym = rotation_error_deg(torch.as_tensor(R_gt), torch.as_tensor(R_est)).numpy()
    np.testing.assert_allclose(err, err_sym, atol=1e-9)
    # broadcasting (B,4,3,3) vs (B,1,3,3)
    assert rotation_error_deg(torch.as_tensor(R_est).reshape(5, 4, 3, 3), torch.as_tensor(R_gt[:5])[:, None]).shape == (5, 4)


def test_translation_error_deg():
    rng = np.random.default_rng(6)
    a, b = rng.normal(size=(30, 3)), rng.normal(size=(30, 3))
    err = translation_error_deg(torch.as_tensor(a), torch.as_tensor(b)).numpy()
    np.testing.assert_allclose(err, [np_dir_err_deg(x, y) for x, y in zip(a, b)], atol=1e-9)
    ta = torch.as_tensor(a)
    np.testing.assert_allclose(translation_error_deg(ta, -ta).numpy(), 180.0, atol=1e-9)
    np.testing.assert_allclose(translation_error_deg(ta, 5.0 * ta).numpy(), 0.0, atol=1e-9)
    e = translation_error_deg(torch.tensor([1.0, 0, 0]), torch.tensor([[0, 2.0, 0], [0, 0, -1e-20]]))
    np.testing.assert_allclose(e.numpy(), [90.0, 90.0], atol=1e-6)
    # tiny angle accuracy (arccos would fail)
    e = translation_error_deg(torch.tensor([1.0, 0, 0], dtype=torch.float64), torch.tensor([1.0, 1e-9, 0], dtype=torch.float64))
    np.testing.assert_allclose(float(e), np.rad2deg(1e-9), rtol=1e-6)


def test_translation_error_zero_norm_raises():
    with pytest.raises(ValueError, match=r"t_gt has zero norm at \(flattened\) index/indices \[1\]"):
        translation_error_deg(torch.ones(3, 3), torch.tensor([[1.0, 0, 0], [0, 0, 0], [0, 1, 0]]))
    with pytest.raises(GeometryError, match="t_est has zero norm"):
        translation_error_deg(torch.zeros(3), torch.ones(3))


# ----------------------------------------------------------------------------- relative pose


def _random_T(rng, n):
    T = np.tile(np.eye(4), (n, 1, 1))
    T[:, :3, :3] = SciRot.random(n, random_state=int(rng.integers(1000))).as_matrix()
    T[:, :3, 3] = rng.normal(0, 10, (n, 3))
    return T


def test_relative_pose_vs_numpy_inverse():
    rng = np.random.default_rng(7)
    T1, T2 = _random_T(rng, 6), _random_T(rng, 6)
    R, t = relative_pose(torch.as_tensor(T1), torch.as_tensor(T2))
    assert R.shape == (6, 3, 3) and t.shape == (6, 3)
    T21 = np.linalg.inv(T2) @ T1
    np.testing.assert_allclose(R.numpy(), T21[:, :3, :3], atol=1e-12)
    np.testing.assert_allclose(t.numpy(), T21[:, :3, 3], atol=1e-10)
    # X2 = R X1 + t for world points expressed in both cameras
    Xw = np.c_[rng.normal(0, 20, (50, 3)), np.ones(50)]
    for b in range(6):
        X1 = (np.linalg.inv(T1[b]) @ Xw.T).T[:, :3]
        X2 = (np.linalg.inv(T2[b]) @ Xw.T).T[:, :3]
        np.testing.assert_allclose(X1 @ R[b].numpy().T + t[b].numpy(), X2, atol=1e-9)


def test_relative_pose_to_fundamental(scenes):
    """KITTI-style absolute poses -> relative pose -> F; projected points satisfy the constraint."""
    rng = np.random.default_rng(8)
    T1 = _random_T(rng, scenes.B)
    # choose T2 such that the relative pose is the scene's (R, t): T2 = T1 @ inv([R|t])
    Trel = np.tile(np.eye(4), (scenes.B, 1, 1))
    Trel[:, :3, :3], Trel[:, :3, 3] = scenes.R, scenes.t
    T2 = T1 @ np.linalg.inv(Trel)
    R, t = relative_pose(torch.as_tensor(T1), torch.as_tensor(T2))
    K = scenes.torch("K").expand(scenes.B, 3, 3)
    F = fundamental_from_pose(R, t, K, K)
    assert float(sampson_distance(F, scenes.torch("x1"), scenes.torch("x2")).max()) < 1e-7
