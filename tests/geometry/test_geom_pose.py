"""Tests for deepfepe.geometry.pose against OpenCV, scipy, kornia and numpy references."""

from __future__ import annotations

import cv2
import kornia.geometry.epipolar as KE
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation as SciRot

from deepfepe.geometry import (
    GeometryError,
    rotation_angle,
    rotation_error_deg,
    rotation_to_quaternion,
    translation_error_deg,
    weighted_eight_point,
)

from .conftest import np_axis_angle


def np_dir_err_deg(a: np.ndarray, b: np.ndarray) -> float:
    c = a @ b / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.rad2deg(np.arccos(np.clip(c, -1, 1))))


# ----------------------------------------------------------------------------- eight-point -> pose


def test_pipeline_eight_point_to_pose(scenes):
    """F from the solver -> E = K^T F K -> candidates (kornia): one matches the ground truth pose."""
    F = weighted_eight_point(scenes.torch("x1"), scenes.torch("x2"))
    K = scenes.torch("K").expand(scenes.B, 3, 3)
    R, t = KE.motion_from_essential(KE.essential_from_fundamental(F, K, K))
    t = t.squeeze(-1)
    assert R.shape == (scenes.B, 4, 3, 3) and t.shape == (scenes.B, 4, 3)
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
    # round trips through scipy's quaternion -> matrix
    R_back = SciRot.from_quat(q.numpy()[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(R_back, Rn, atol=1e-14)
    np.testing.assert_allclose(rotation_to_quaternion(torch.as_tensor(R_back)).numpy()[generic], q.numpy()[generic], atol=1e-13)


def test_quaternion_batch_shapes_float32():
    R = torch.as_tensor(SciRot.random(12, random_state=2).as_matrix(), dtype=torch.float32).reshape(3, 4, 3, 3)
    q = rotation_to_quaternion(R)
    assert q.shape == (3, 4, 4) and q.dtype == torch.float32
    R_sp = SciRot.from_quat(q.reshape(-1, 4).double().numpy()[:, [1, 2, 3, 0]]).as_matrix().reshape(3, 4, 3, 3)
    np.testing.assert_allclose(R_sp, R.numpy(), atol=1e-6)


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
