"""Tests for deepfepe.geometry.epipolar against numpy, OpenCV and kornia references."""

from __future__ import annotations

import cv2
import kornia.geometry.epipolar as KE
import numpy as np
import pytest
import torch

from deepfepe.geometry import (
    GeometryError,
    algebraic_residual,
    essential_from_pose,
    fundamental_from_essential,
    fundamental_from_pose,
    skew,
    symmetric_epipolar_distance,
)

from .conftest import f_close_up_to_sign, np_skew

# ----------------------------------------------------------------------------- numpy references


def np_hom(x: np.ndarray) -> np.ndarray:
    return np.concatenate([x, np.ones(x.shape[:-1] + (1,))], -1)


def kornia_sampson(F: torch.Tensor, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """Reference unsquared Sampson distance (kornia; note its (pts1, pts2, Fm) order and squared=True default)."""
    return KE.sampson_epipolar_distance(x1, x2, F, squared=False)


def np_point_line_distance(p: np.ndarray, line: np.ndarray) -> float:
    """Euclidean distance from p to the line via explicit orthogonal projection (geometric, not algebraic)."""
    a, b, c = line
    n = np.array([a, b])
    p0 = -c * n / (n @ n)  # a point on the line
    d = np.array([-b, a]) / np.linalg.norm(n)  # unit direction of the line
    foot = p0 + ((p - p0) @ d) * d
    return float(np.linalg.norm(p - foot))


def np_symmetric(F: np.ndarray, x1: np.ndarray, x2: np.ndarray) -> np.ndarray:
    out = np.empty(x1.shape[0])
    for i in range(x1.shape[0]):
        a = np.array([x1[i, 0], x1[i, 1], 1.0])
        b = np.array([x2[i, 0], x2[i, 1], 1.0])
        out[i] = np_point_line_distance(x2[i], F @ a) + np_point_line_distance(x1[i], F.T @ b)
    return out


@pytest.fixture(scope="module")
def noisy(scenes):
    """Scenes with 1 px Gaussian noise on x2 (non-zero residuals) as float64 tensors."""
    rng = np.random.default_rng(123)
    x2n = scenes.x2 + rng.normal(0.0, 1.0, scenes.x2.shape)
    return scenes.x1, x2n


# ----------------------------------------------------------------------------- constructors


def test_skew_matches_cross_product():
    rng = np.random.default_rng(0)
    v = rng.normal(size=(5, 7, 3))
    w = rng.normal(size=(5, 7, 3))
    S = skew(torch.as_tensor(v))
    assert S.shape == (5, 7, 3, 3)
    Sw = (S @ torch.as_tensor(w).unsqueeze(-1)).squeeze(-1).numpy()
    np.testing.assert_allclose(Sw, np.cross(v, w), atol=1e-14)
    np.testing.assert_allclose(S.numpy(), -np.swapaxes(S.numpy(), -1, -2), atol=0)
    np.testing.assert_allclose(S[0, 0].numpy(), np_skew(v[0, 0]), atol=0)


def test_essential_from_pose_vs_numpy_and_kornia(scenes):
    E = essential_from_pose(scenes.torch("R"), scenes.torch("t"))
    assert E.shape == (scenes.B, 3, 3)
    np.testing.assert_allclose(E.numpy(), scenes.E, atol=1e-14)
    # kornia: world-to-camera extrinsics of two cameras; camera 1 at the origin.
    B = scenes.B
    I = torch.eye(3, dtype=torch.float64).expand(B, 3, 3)
    zero = torch.zeros(B, 3, 1, dtype=torch.float64)
    E_k = KE.essential_from_Rt(I, zero, scenes.torch("R"), scenes.torch("t").unsqueeze(-1))
    np.testing.assert_allclose(E.numpy(), E_k.numpy(), atol=1e-12)


def test_fundamental_from_pose_epipolar_constraint(scenes):
    K = scenes.torch("K").expand(scenes.B, 3, 3)
    F = fundamental_from_pose(scenes.torch("R"), scenes.torch("t"), K, K)
    assert F.shape == (scenes.B, 3, 3)
    Fn = F / torch.linalg.matrix_norm(F)[:, None, None]
    r = algebraic_residual(Fn, scenes.torch("x1"), scenes.torch("x2"))
    assert r.shape == (scenes.B, scenes.N)
    assert float(r.max()) < 1e-10
    assert float(kornia_sampson(F, scenes.torch("x1"), scenes.torch("x2")).max()) < 1e-8
    for b in range(scenes.B):
        assert f_close_up_to_sign(F[b].numpy(), scenes.F[b]) < 1e-12


def test_fundamental_from_pose_vs_opencv_and_kornia(scenes):
    K = scenes.torch("K").expand(scenes.B, 3, 3)
    F = fundamental_from_pose(scenes.torch("R"), scenes.torch("t"), K, K).numpy()
    for b in range(scenes.B):
        # OpenCV-derived F: 8-point fit on exact projections; and F from cv2's essential matrix.
        F_cv, _ = cv2.findFundamentalMat(scenes.x1[b], scenes.x2[b], cv2.FM_8POINT)
        assert f_close_up_to_sign(F[b], F_cv) < 1e-6
        cv2.setRNGSeed(0)
        E_cv, _ = cv2.findEssentialMat(scenes.x1[b], scenes.x2[b], scenes.K, method=cv2.LMEDS)
        K_inv = np.linalg.inv(scenes.K)
        F_cv2 = K_inv.T @ E_cv[:3] @ K_inv
        assert f_close_up_to_sign(F[b], F_cv2) < 1e-6
    P1 = torch.cat([scenes.torch("K"), torch.zeros(3, 1, dtype=torch.float64)], -1).expand(scenes.B, 3, 4)
    P2 = scenes.torch("K") @ torch.cat([scenes.torch("R"), scenes.torch("t").unsqueeze(-1)], -1)
    F_k = KE.fundamental_from_projections(P1, P2).numpy()
    for b in range(scenes.B):
        assert f_close_up_to_sign(F[b], F_k[b]) < 1e-10


def test_fundamental_essential_round_trip_different_intrinsics(scenes):
    rng = np.random.default_rng(5)
    B = scenes.B
    K1 = np.stack([np.array([[700 + 50 * rng.random(), 0.3, 600 + 10 * rng.random()], [0, 710.0, 180], [0, 0, 1]]) for _ in range(B)])
    K2 = np.stack([np.array([[500 + 50 * rng.random(), 0.0, 320], [0, 520.0, 240 + rng.random()], [0, 0, 1]]) for _ in range(B)])
    E = torch.as_tensor(scenes.E)
    F = fundamental_from_essential(E, torch.as_tensor(K1), torch.as_tensor(K2))
    for b in range(B):
        ref = np.linalg.inv(K2[b]).T @ scenes.E[b] @ np.linalg.inv(K1[b])
        np.testing.assert_allclose(F[b].numpy(), ref, rtol=1e-12, atol=1e-16)
    # kornia agrees on both directions (same convention).
    E_back = KE.essential_from_fundamental(F, torch.as_tensor(K1), torch.as_tensor(K2))
    np.testing.assert_allclose(E_back.numpy(), scenes.E, atol=1e-12)
    np.testing.assert_allclose(KE.fundamental_from_essential(E, torch.as_tensor(K1), torch.as_tensor(K2)).numpy(), F.numpy(), rtol=1e-10, atol=1e-18)
    # projected points with camera-specific intrinsics satisfy the constraint
    X1 = scenes.X1
    X2 = X1 @ np.swapaxes(scenes.R, -1, -2) + scenes.t[:, None]
    p1 = X1 @ np.swapaxes(K1, -1, -2)
    p2 = X2 @ np.swapaxes(K2, -1, -2)
    x1 = torch.as_tensor(p1[..., :2] / p1[..., 2:])
    x2 = torch.as_tensor(p2[..., :2] / p2[..., 2:])
    assert float(kornia_sampson(F, x1, x2).max()) < 1e-8


# ----------------------------------------------------------------------------- distances


def test_algebraic_residual_vs_numpy(scenes, noisy):
    x1, x2 = noisy
    F = scenes.F
    r = algebraic_residual(torch.as_tensor(F), torch.as_tensor(x1), torch.as_tensor(x2)).numpy()
    ref = np.abs(np.einsum("bni,bij,bnj->bn", np_hom(x2), F, np_hom(x1)))
    np.testing.assert_allclose(r, ref, rtol=1e-10, atol=1e-16)


def test_symmetric_is_sum_of_unsquared_distances(scenes, noisy):
    x1, x2 = noisy
    F = scenes.F * 2.5
    d = symmetric_epipolar_distance(torch.as_tensor(F), torch.as_tensor(x1), torch.as_tensor(x2))
    assert d.shape == (scenes.B, scenes.N)
    for b in range(scenes.B):
        np.testing.assert_allclose(d[b].numpy(), np_symmetric(F[b], x1[b], x2[b]), rtol=1e-8)
    t1, t2, tF = torch.as_tensor(x1), torch.as_tensor(x2), torch.as_tensor(F)
    d_k = KE.left_to_right_epipolar_distance(t1, t2, tF) + KE.right_to_left_epipolar_distance(t1, t2, tF)
    np.testing.assert_allclose(d.numpy(), d_k.numpy(), rtol=1e-6)
    # not the sum of squares (kornia's symmetrical_epipolar_distance)
    sq = KE.symmetrical_epipolar_distance(t1, t2, tF, squared=True)
    assert not np.allclose(d.numpy(), sq.numpy(), rtol=1e-3)
    # symmetric >= sampson-like bound: each one-sided distance >= sampson, so the sum >= 2 * sampson
    s = kornia_sampson(tF, t1, t2)
    assert bool((d >= 2 * s * (1 - 1e-12)).all())


def test_symmetric_zero_on_exact_correspondences(scenes):
    F = torch.as_tensor(scenes.F)
    x1, x2 = scenes.torch("x1"), scenes.torch("x2")
    assert float(symmetric_epipolar_distance(F, x1, x2).max()) < 1e-8


def test_distances_broadcast_single_F(scenes, noisy):
    x1, x2 = noisy
    F = torch.as_tensor(scenes.F[0])
    d = symmetric_epipolar_distance(F, torch.as_tensor(x1[0]), torch.as_tensor(x2[0]))
    assert d.shape == (scenes.N,)
    np.testing.assert_allclose(d.numpy(), np_symmetric(scenes.F[0], x1[0], x2[0]), rtol=1e-9)


def _grad_inputs(n=6):
    """Well-scaled float64 inputs for gradcheck (pixel-scale F entries of ~1e-7 would make
    central differences with step 1e-6 meaningless): F ~ O(1), points ~ O(1), noisy."""
    g = torch.Generator().manual_seed(7)
    F = torch.randn(2, 3, 3, generator=g, dtype=torch.float64).requires_grad_(True)
    a = (2 * torch.rand(2, n, 2, generator=g, dtype=torch.float64) - 1).requires_grad_(True)
    b = (2 * torch.rand(2, n, 2, generator=g, dtype=torch.float64) - 1).requires_grad_(True)
    return F, a, b


def test_gradcheck_symmetric():
    F, a, b = _grad_inputs()
    assert torch.autograd.gradcheck(symmetric_epipolar_distance, (F, a, b))


def test_symmetric_gradient_finite_at_zero_residual(scenes):
    F = torch.as_tensor(scenes.F[:1]).clone().requires_grad_(True)
    x1 = scenes.torch("x1")[:1, :5].clone().requires_grad_(True)
    x2 = scenes.torch("x2")[:1, :5].clone().requires_grad_(True)
    symmetric_epipolar_distance(F, x1, x2).sum().backward()
    for g in (F.grad, x1.grad, x2.grad):
        assert torch.isfinite(g).all()


def test_shape_errors():
    F = torch.eye(3).expand(2, 3, 3)
    with pytest.raises(ValueError, match="x1 and x2"):
        symmetric_epipolar_distance(F, torch.zeros(2, 5, 2), torch.zeros(2, 4, 2))
    with pytest.raises(ValueError, match=r"F must have shape \(\.\.\., 3, 3\)"):
        symmetric_epipolar_distance(torch.zeros(2, 3, 4), torch.zeros(2, 5, 2), torch.zeros(2, 5, 2))
    with pytest.raises(GeometryError, match=r"x1 must have shape \(\.\.\., 2\)"):
        algebraic_residual(F, torch.zeros(2, 5, 3), torch.zeros(2, 5, 3))
    with pytest.raises(ValueError, match="t must have shape"):
        essential_from_pose(torch.eye(3), torch.zeros(4))
