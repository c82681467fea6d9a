"""Tests for the weighted eight-point solver and Hartley normalisation."""

from __future__ import annotations

import cv2
import kornia.geometry.epipolar as KE
import numpy as np
import pytest
import torch

from deepfepe.geometry import (
    GeometryError,
    hartley_normalization,
    smallest_right_singular_vector,
    weighted_eight_point,
)
from deepfepe.geometry.eight_point import _enforce_rank2

from .conftest import HEIGHT, WIDTH, f_close_up_to_sign

# ----------------------------------------------------------------------------- numpy reference


def np_hartley(x: np.ndarray, w: np.ndarray) -> np.ndarray:
    c = (w[:, None] * x).sum(0) / w.sum()
    md = (w * np.linalg.norm(x - c, axis=1)).sum() / w.sum()
    s = np.sqrt(2.0) / md
    return np.array([[s, 0, -s * c[0]], [0, s, -s * c[1]], [0, 0, 1.0]])


def np_weighted_eight_point(x1: np.ndarray, x2: np.ndarray, w: np.ndarray, weighted_norm: bool = True) -> np.ndarray:
    """Textbook weighted normalised 8-point with numpy SVDs, one problem (N,2)."""
    wn = w if weighted_norm else np.ones_like(w)
    T1, T2 = np_hartley(x1, wn), np_hartley(x2, wn)
    h1 = np.c_[x1, np.ones(len(x1))] @ T1.T
    h2 = np.c_[x2, np.ones(len(x2))] @ T2.T
    A = np.stack([np.kron(h2[i], h1[i]) for i in range(len(x1))])  # [x2x1, x2y1, x2, y2x1, ...]
    _, _, Vt = np.linalg.svd(w[:, None] * A)
    Fn = Vt[-1].reshape(3, 3)
    U, S, Vt = np.linalg.svd(Fn)
    Fn = U @ np.diag([S[0], S[1], 0.0]) @ Vt
    F = T2.T @ Fn @ T1
    F /= np.linalg.norm(F)
    return F * np.sign(F.flat[np.argmax(np.abs(F))])


def _t(a, dtype=torch.float64):
    return torch.as_tensor(np.asarray(a), dtype=dtype)


def kornia_sampson(F: torch.Tensor, x1: torch.Tensor, x2: torch.Tensor) -> torch.Tensor:
    """Reference unsquared Sampson distance (kornia; note its (pts1, pts2, Fm) order and squared=True default)."""
    return KE.sampson_epipolar_distance(x1, x2, F, squared=False)


# ----------------------------------------------------------------------------- normalisation


def test_hartley_unweighted(scenes):
    x = scenes.torch("x1")
    xn, T = hartley_normalization(x)
    assert xn.shape == x.shape and T.shape == (scenes.B, 3, 3)
    np.testing.assert_allclose(xn.mean(1).numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(xn.norm(dim=-1).mean(1).numpy(), np.sqrt(2.0), rtol=1e-12)
    xh = torch.cat([x, torch.ones_like(x[..., :1])], -1) @ T.transpose(-1, -2)
    np.testing.assert_allclose(xh[..., :2].numpy(), xn.numpy(), atol=1e-12)
    np.testing.assert_allclose(xh[..., 2].numpy(), 1.0, atol=0)
    for b in range(scenes.B):
        np.testing.assert_allclose(T[b].numpy(), np_hartley(scenes.x1[b], np.ones(scenes.N)), rtol=1e-12)


def test_hartley_weighted(scenes):
    rng = np.random.default_rng(1)
    w = rng.uniform(0, 1, (scenes.B, scenes.N))
    w[:, :30] = 0.0  # ignored points
    x = scenes.torch("x1")
    x = x.clone()
    x[:, :30] += 1e4  # far-away zero-weight points must not affect the normalisation
    xn, T = hartley_normalization(x, _t(w))
    wt = _t(w)
    c = (wt[..., None] * xn).sum(1) / wt.sum(1, keepdim=True)
    md = (wt * xn.norm(dim=-1)).sum(1) / wt.sum(1)
    np.testing.assert_allclose(c.numpy(), 0.0, atol=1e-12)
    np.testing.assert_allclose(md.numpy(), np.sqrt(2.0), rtol=1e-12)
    for b in range(scenes.B):
        np.testing.assert_allclose(T[b].numpy(), np_hartley(x[b].numpy(), w[b]), rtol=1e-12)


# ----------------------------------------------------------------------------- solver vs references


def test_noise_free_recovers_true_F_and_matches_opencv(scenes):
    F = weighted_eight_point(scenes.torch("x1"), scenes.torch("x2"), torch.ones(scenes.B, scenes.N, dtype=torch.float64))
    assert F.shape == (scenes.B, 3, 3) and F.dtype == torch.float64
    for b in range(scenes.B):
        assert f_close_up_to_sign(F[b].numpy(), scenes.F[b]) < 1e-9
        F_cv, _ = cv2.findFundamentalMat(scenes.x1[b], scenes.x2[b], cv2.FM_8POINT)
        assert f_close_up_to_sign(F[b].numpy(), F_cv) < 1e-6


@pytest.mark.parametrize("sigma", [0.3, 1.0])
def test_noisy_matches_opencv_8point(scene_factory, sigma):
    sc = scene_factory(batch=4, n_points=200, seed=11)
    rng = np.random.default_rng(2)
    x1 = sc.x1 + rng.normal(0, sigma, sc.x1.shape)
    x2 = sc.x2 + rng.normal(0, sigma, sc.x2.shape)
    F = weighted_eight_point(_t(x1), _t(x2))  # weights=None -> uniform
    d_ours = kornia_sampson(F, _t(x1), _t(x2))
    for b in range(sc.B):
        F_cv, _ = cv2.findFundamentalMat(x1[b], x2[b], cv2.FM_8POINT)
        assert f_close_up_to_sign(F[b].numpy(), F_cv) < 1e-5
        d_cv = kornia_sampson(_t(F_cv), _t(x1[b]), _t(x2[b]))
        np.testing.assert_allclose(float(d_ours[b].mean()), float(d_cv.mean()), rtol=1e-4)
        # the estimate is still close to the truth (sanity of the scene/noise level)
        assert f_close_up_to_sign(F[b].numpy(), sc.F[b]) < 0.05


def test_weighted_matches_numpy_reference(scene_factory):
    sc = scene_factory(batch=3, n_points=60, seed=4)
    rng = np.random.default_rng(3)
    x1 = sc.x1 + rng.normal(0, 0.5, sc.x1.shape)
    x2 = sc.x2 + rng.normal(0, 0.5, sc.x2.shape)
    w = rng.uniform(0.05, 1.0, (sc.B, sc.N))
    w[:, ::5] = 0.0
    for weighted_norm in (True, False):
        F = weighted_eight_point(_t(x1), _t(x2), _t(w), weighted_normalization=weighted_norm).numpy()
        for b in range(sc.B):
            ref = np_weighted_eight_point(x1[b], x2[b], w[b], weighted_norm)
            np.testing.assert_allclose(F[b], ref, atol=1e-9)  # same sign convention: no sign ambiguity


def test_zero_weight_outliers(scene_factory):
    sc = scene_factory(batch=3, n_points=100, seed=5)
    rng = np.random.default_rng(4)
    x2 = sc.x2.copy()
    outliers = rng.random((sc.B, sc.N)) < 0.3
    x2[outliers] = np.stack([rng.uniform(0, WIDTH, outliers.sum()), rng.uniform(0, HEIGHT, outliers.sum())], -1)
    w = (~outliers).astype(np.float64)
    F_w = weighted_eight_point(sc.torch("x1"), _t(x2), _t(w))
    F_u = weighted_eight_point(sc.torch("x1"), _t(x2), torch.ones(sc.B, sc.N, dtype=torch.float64))
    inl_x1 = sc.torch("x1")
    d_w = kornia_sampson(F_w, inl_x1, sc.torch("x2"))  # against the clean correspondences
    d_u = kornia_sampson(F_u, inl_x1, sc.torch("x2"))
    for b in range(sc.B):
        assert f_close_up_to_sign(F_w[b].numpy(), sc.F[b]) < 1e-8
        assert f_close_up_to_sign(F_u[b].numpy(), sc.F[b]) > 1e-2
    assert float(d_w.max()) < 1e-6
    assert float(d_u.median()) > 1.0


def test_output_convention_rank2_unit_norm_sign(scene_factory):
    sc = scene_factory(batch=4, n_points=50, seed=6)
    rng = np.random.default_rng(6)
    x1 = sc.x1 + rng.normal(0, 1.0, sc.x1.shape)
    x2 = sc.x2 + rng.normal(0, 1.0, sc.x2.shape)
    F = weighted_eight_point(_t(x1), _t(x2), _t(rng.uniform(0.1, 1, (sc.B, sc.N))))
    s = torch.linalg.svdvals(F)
    assert float((s[:, 2] / s[:, 0]).max()) < 1e-12  # rank 2
    assert float((s[:, 1] / s[:, 0]).min()) > 1e-6  # but not rank 1
    np.testing.assert_allclose(torch.linalg.matrix_norm(F).numpy(), 1.0, rtol=1e-12)
    flat = F.reshape(sc.B, 9)
    assert bool((flat.gather(1, flat.abs().argmax(1, keepdim=True)) > 0).all())


def test_weight_scale_invariance_and_float32(scene_factory):
    sc = scene_factory(batch=2, n_points=40, seed=8)
    rng = np.random.default_rng(8)
    x1 = sc.x1 + rng.normal(0, 0.5, sc.x1.shape)
    x2 = sc.x2 + rng.normal(0, 0.5, sc.x2.shape)
    w = rng.uniform(0.1, 1, (sc.B, sc.N))
    F1 = weighted_eight_point(_t(x1), _t(x2), _t(w))
    F2 = weighted_eight_point(_t(x1), _t(x2), _t(w * 123.4))
    np.testing.assert_allclose(F1.numpy(), F2.numpy(), atol=1e-12)
    F32 = weighted_eight_point(_t(x1, torch.float32), _t(x2, torch.float32), _t(w, torch.float32))
    assert F32.dtype == torch.float32
    np.testing.assert_allclose(F32.numpy(), F1.numpy(), atol=1e-4)


def test_minimal_eight_points(scenes):
    F = weighted_eight_point(scenes.torch("x1")[:, :8], scenes.torch("x2")[:, :8])
    d = kornia_sampson(F, scenes.torch("x1"), scenes.torch("x2"))  # all 100 points
    assert float(d.max()) < 1e-5


# ----------------------------------------------------------------------------- gradients


def test_gradcheck_weights_and_points(scene_factory):
    sc = scene_factory(batch=2, n_points=12, seed=9)
    rng = np.random.default_rng(9)
    # Points in units of 100 px keep the central differences well scaled.
    x1 = torch.as_tensor((sc.x1 + rng.normal(0, 0.5, sc.x1.shape)) / 100.0).requires_grad_(True)
    x2 = torch.as_tensor((sc.x2 + rng.normal(0, 0.5, sc.x2.shape)) / 100.0).requires_grad_(True)
    w = torch.as_tensor(rng.uniform(0.2, 1.0, (sc.B, sc.N))).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda a, b, w: weighted_eight_point(a, b, w), (x1, x2, w), atol=1e-6, rtol=1e-4)
    # unweighted normalisation variant too
    assert torch.autograd.gradcheck(
        lambda a, b, w: weighted_eight_point(a, b, w, weighted_normalization=False), (x1, x2, w), atol=1e-6, rtol=1e-4
    )


def test_gradients_finite_float32_training_like(scenes):
    """A DeepF-like use: float32 weights from a network, loss = mean Sampson distance on clean points."""
    rng = np.random.default_rng(10)
    x1 = scenes.torch("x1", torch.float32)
    x2 = (scenes.torch("x2") + torch.as_tensor(rng.normal(0, 0.5, scenes.x2.shape))).float()
    logits = torch.zeros(scenes.B, scenes.N, requires_grad=True)
    x1.requires_grad_(True)
    F = weighted_eight_point(x1, x2, torch.sigmoid(logits))
    loss = kornia_sampson(F, scenes.torch("x1", torch.float32), scenes.torch("x2", torch.float32)).mean()
    loss.backward()
    assert torch.isfinite(loss)
    assert torch.isfinite(logits.grad).all() and logits.grad.abs().sum() > 0
    assert torch.isfinite(x1.grad).all()


def test_noise_free_gradients_finite(scenes):
    """Exact data: smallest eigenvalue 0 and an exactly rank-2 F_n; gradients must stay finite."""
    w = torch.ones(scenes.B, scenes.N, dtype=torch.float64, requires_grad=True)
    F = weighted_eight_point(scenes.torch("x1"), scenes.torch("x2"), w)
    (F * torch.randn(F.shape, generator=torch.Generator().manual_seed(0), dtype=F.dtype)).sum().backward()
    assert torch.isfinite(w.grad).all()


def test_rank2_projection_stable_with_equal_singular_values():
    """An essential-like F (s1 = s2): an SVD backward would divide by s1^2 - s2^2 ~ 0."""
    g = torch.Generator().manual_seed(3)
    Q1, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    Q2, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=torch.float64))
    E = (Q1 @ torch.diag(torch.tensor([1.0, 1.0, 0.1], dtype=torch.float64)) @ Q2.T).unsqueeze(0).requires_grad_(True)
    E2 = _enforce_rank2(E)
    np.testing.assert_allclose(torch.linalg.svdvals(E2).detach().numpy()[0], [1.0, 1.0, 0.0], atol=1e-12)
    E2.sum().backward()
    assert torch.isfinite(E.grad).all()
    assert torch.autograd.gradcheck(_enforce_rank2, (E.detach().clone().requires_grad_(True),))


# ----------------------------------------------------------------------------- degenerate input


def _base(scenes):
    return scenes.torch("x1").clone(), scenes.torch("x2").clone(), torch.ones(scenes.B, scenes.N, dtype=torch.float64)


def test_fewer_than_eight_positive_weights(scenes):
    x1, x2, w = _base(scenes)
    w[2, 7:] = 0.0  # 7 supporting points in batch element 2
    with pytest.raises(ValueError, match=r"batch element\(s\) \[2\].*fewer than 8 correspondences with positive weight") as ei:
        weighted_eight_point(x1, x2, w)
    assert isinstance(ei.value, GeometryError) and ei.value.batch_indices == (2,)


def test_all_zero_weights(scenes):
    x1, x2, w = _base(scenes)
    w[1] = 0.0
    with pytest.raises(ValueError, match=r"batch element\(s\) \[1\]: all weights are zero") as ei:
        weighted_eight_point(x1, x2, w)
    assert ei.value.batch_indices == (1,)


def test_negative_and_nonfinite_weights(scenes):
    x1, x2, w = _base(scenes)
    w[3, 5] = -0.1
    with pytest.raises(ValueError, match=r"\[3\]: weights must be non-negative"):
        weighted_eight_point(x1, x2, w)
    w[3, 5] = float("inf")
    with pytest.raises(ValueError, match=r"\[3\]: weights contains non-finite"):
        weighted_eight_point(x1, x2, w)


def test_collinear_points(scenes):
    x1, x2, w = _base(scenes)
    u = torch.linspace(10, 1200, scenes.N, dtype=torch.float64)
    x1[0] = torch.stack([u, 0.2 * u + 30.0], -1)  # all of image 1 on one line
    with pytest.raises(ValueError, match=r"batch element\(s\) \[0\].*rank-deficient.*collinear") as ei:
        weighted_eight_point(x1, x2, w)
    assert ei.value.batch_indices == (0,)
    # also in float32
    with pytest.raises(ValueError, match="rank-deficient"):
        weighted_eight_point(x1.float(), x2.float(), w.float())
    # and when only the positively weighted points are collinear
    x1, x2, w = _base(scenes)
    x1[1, :20] = torch.stack([u[:20], -0.5 * u[:20] + 300.0], -1)
    w[1, 20:] = 0.0
    with pytest.raises(ValueError, match=r"\[1\].*rank-deficient"):
        weighted_eight_point(x1, x2, w)


def test_nan_input(scenes):
    x1, x2, w = _base(scenes)
    x1[3, 10, 0] = float("nan")
    with pytest.raises(ValueError, match=r"batch element\(s\) \[3\]: x1 contains non-finite values") as ei:
        weighted_eight_point(x1, x2, w)
    assert ei.value.batch_indices == (3,)
    x1, x2, w = _base(scenes)
    x2[0, 0, 1] = float("inf")
    with pytest.raises(ValueError, match=r"\[0\]: x2 contains non-finite"):
        weighted_eight_point(x1, x2, w)


def test_coincident_points(scenes):
    x1, x2, w = _base(scenes)
    x2[2] = 100.0
    with pytest.raises(ValueError, match=r"\[2\].*coincide"):
        weighted_eight_point(x1, x2, w)


def test_shape_errors(scenes):
    x1, x2, w = _base(scenes)
    with pytest.raises(ValueError, match="at least 8 correspondences are required, got N = 5"):
        weighted_eight_point(x1[:, :5], x2[:, :5])
    with pytest.raises(ValueError, match=r"weights must have shape \(B, N\)"):
        weighted_eight_point(x1, x2, w[:, :-1])
    with pytest.raises(ValueError, match=r"x1 must have shape \(B, N, 2\)"):
        weighted_eight_point(x1[0], x2[0])
    with pytest.raises(ValueError, match="all weights are zero"):
        hartley_normalization(x1, torch.zeros_like(w))


# ----------------------------------------------------------------------------- guarded eigenvector


def test_smallest_right_singular_vector_vs_numpy_and_gradcheck():
    g = torch.Generator().manual_seed(0)
    for m in (10, 4):  # tall, and wide (m < n: a null-space vector)
        A = torch.randn(3, m, 6, generator=g, dtype=torch.float64)
        v, lam = smallest_right_singular_vector(A, return_eigenvalues=True)
        for b in range(3):
            ev, V = np.linalg.eigh(A[b].numpy().T @ A[b].numpy())
            np.testing.assert_allclose(lam[b].numpy(), np.clip(ev, 0, None), atol=1e-12)
            if m >= 6:
                np.testing.assert_allclose(np.abs(v[b].numpy() @ V[:, 0]), 1.0, atol=1e-12)
            else:
                np.testing.assert_allclose(A[b].numpy() @ v[b].numpy(), 0.0, atol=1e-12)
    A = torch.randn(3, 10, 6, generator=g, dtype=torch.float64)

    def f(A):
        v = smallest_right_singular_vector(A)
        return v * torch.sign(v[..., :1])  # fix the sign for finite differences

    assert torch.autograd.gradcheck(f, (A.clone().requires_grad_(True),))


def test_smallest_right_singular_vector_repeated_larger_singular_values():
    """Coincident non-smallest singular values: torch.linalg.svd's backward is NaN/inf here, ours is exact."""
    g = torch.Generator().manual_seed(1)
    Q, _ = torch.linalg.qr(torch.randn(7, 5, generator=g, dtype=torch.float64))
    P, _ = torch.linalg.qr(torch.randn(5, 5, generator=g, dtype=torch.float64))
    A0 = Q @ torch.diag(torch.tensor([2.0, 1.0, 1.0, 1.0, 0.1], dtype=torch.float64)) @ P.T

    def f(A):
        v = smallest_right_singular_vector(A)
        return v * torch.sign(v[..., :1])

    A = A0.clone().requires_grad_(True)
    f(A).sum().backward()
    assert torch.isfinite(A.grad).all()
    assert torch.autograd.gradcheck(f, (A0.clone().requires_grad_(True),))
