"""DeepF losses (deepfepe.pose.losses): virtual correspondences, F-loss, pose candidates and
selection, pose-loss, the guarded SVD and the clamp schedule.

Independent references: cv2.correctMatches / decomposeEssentialMat / recoverPose, scipy
rotations and quaternions, numpy epipolar distances, torch's own SVD autograd (away from
degeneracies) and torch.autograd.gradcheck in float64.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from deepfepe.geometry import fundamental_from_pose
from deepfepe.pose.losses import (
    REFERENCE_CLAMP_SCHEDULE,
    _candidates_from_svd,
    _GuardedSVD3,
    cheirality_counts,
    clamp_schedule,
    depth_virtual_correspondences,
    f_loss,
    make_virtual_correspondences,
    pose_candidates,
    pose_loss,
    select_pose,
    virtual_correspondences,
)
from tests.pose.np_reference import np_normalize, np_sym_epipolar

K_NP = np.array([[241.0, 0.0, 207.5], [0.0, 241.0, 63.5], [0.0, 0.0, 1.0]])
W, H = 416, 128
HW = torch.tensor([[H, W]], dtype=torch.float64)


def rot(axis, deg) -> np.ndarray:
    a = np.asarray(axis, float)
    return Rotation.from_rotvec(a / np.linalg.norm(a) * np.deg2rad(deg)).as_matrix()


def kitti_pose(seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    R = rot(rng.normal(size=3), rng.uniform(0.5, 3.0))
    centre = np.array([rng.normal(0, 0.1), rng.normal(0, 0.05), 1.0]) * rng.uniform(0.7, 1.2)
    return R, -R @ centre  # X2 = R X1 + t


# (R, t): three KITTI-like forward motions, one sideways motion with a larger rotation.
POSES = [kitti_pose(0), kitti_pose(1), kitti_pose(2), (rot([1.0, 0.3, 0.2], 10.0), np.array([1.0, 0.2, 0.1]))]


def batch_of(poses, dtype=torch.float64) -> dict[str, torch.Tensor]:
    B = len(poses)
    return {
        "R": torch.tensor(np.stack([p[0] for p in poses]), dtype=dtype),
        "t": torch.tensor(np.stack([p[1] for p in poses]), dtype=dtype),
        "K": torch.tensor(K_NP, dtype=dtype).expand(B, 3, 3),
        "image_size": HW.to(dtype).expand(B, 2),
    }


def np_F(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F = np.linalg.inv(K_NP).T @ tx @ R @ np.linalg.inv(K_NP)
    return F / np.linalg.norm(F)


def np_lattice(grid: int) -> np.ndarray:
    c = (np.arange(grid) + 0.5) / grid
    gx, gy = np.meshgrid(c * W, c * H)  # x fastest
    return np.stack([gx.ravel(), gy.ravel()], 1)


def np_norm_coords(x: np.ndarray) -> np.ndarray:
    return np_normalize(x, W, H)


def points_in_front(R: np.ndarray, t: np.ndarray, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free matches of points 3-30 m in front of both cameras, visible in both images."""
    rng = np.random.default_rng(seed)
    out1, out2 = [], []
    while sum(len(a) for a in out1) < n:
        uv = np.stack([rng.uniform(0, W, 4 * n), rng.uniform(0, H, 4 * n)], 1)
        X1 = (np.c_[uv, np.ones(4 * n)] @ np.linalg.inv(K_NP).T) * rng.uniform(3, 30, 4 * n)[:, None]
        X2 = X1 @ R.T + t
        h = X2 @ K_NP.T
        uv2 = h[:, :2] / h[:, 2:]
        ok = (X2[:, 2] > 1) & (uv2[:, 0] >= 0) & (uv2[:, 0] < W) & (uv2[:, 1] >= 0) & (uv2[:, 1] < H)
        out1.append(uv[ok])
        out2.append(uv2[ok])
    return np.concatenate(out1)[:n], np.concatenate(out2)[:n]


def np_quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return q if w >= 0 else -q


# ----------------------------------------------------------------------------- virtual matches


@pytest.fixture(scope="module")
def virtual():
    b = batch_of(POSES)
    return b, virtual_correspondences(b["K"], b["K"], b["R"], b["t"], b["image_size"])


def test_virtual_correspondences_lie_on_the_gt_epipolar_geometry(virtual):
    b, (p1, p2, valid) = virtual
    assert p1.shape == p2.shape == (4, 100, 2) and valid.shape == (4, 100) and valid.dtype == torch.bool
    assert p1.dtype == torch.float64
    assert (valid[:3].sum(-1) >= 90).all(), valid.sum(-1)  # forward motion: nearly all snap inside
    for i, (R, t) in enumerate(POSES):
        F = np_F(R, t)
        x1, x2 = p1[i][valid[i]].numpy(), p2[i][valid[i]].numpy()
        h1, h2 = np.c_[x1, np.ones(len(x1))], np.c_[x2, np.ones(len(x2))]
        rel = np.abs((h2 @ F * h1).sum(1)) / (np.linalg.norm(h1, axis=1) * np.linalg.norm(h2, axis=1))
        assert rel.max() < 1e-12, rel.max()
        assert np_sym_epipolar(F, x1, x2).max() < 1e-8
        # The snapped points moved off the lattice (the lattice itself is not on the geometry).
        assert np.abs(x1 - np_lattice(10)[valid[i].numpy()]).max() > 0.1


def test_virtual_correspondences_match_cv2_correct_matches(virtual):
    b, (p1, p2, valid) = virtual
    g = np_lattice(10)
    for i, (R, t) in enumerate(POSES):
        n1, n2 = cv2.correctMatches(np_F(R, t), g[None], g[None])
        n1, n2 = n1[0], n2[0]
        inside = lambda p: (p[:, 0] >= 0) & (p[:, 0] <= W) & (p[:, 1] >= 0) & (p[:, 1] <= H)  # noqa: E731
        cv_valid = np.isfinite(n1).all(1) & np.isfinite(n2).all(1) & inside(n1) & inside(n2)
        np.testing.assert_array_equal(valid[i].numpy(), cv_valid)
        v = valid[i].numpy()
        # cv2 solves Hartley-Sturm's sextic; both are optimal to ~1e-11 px^2 in cost (checked);
        # coordinates agree to cv2's root-finding accuracy.
        np.testing.assert_allclose(p1[i].numpy()[v], n1[v], atol=1e-4)
        np.testing.assert_allclose(p2[i].numpy()[v], n2[v], atol=1e-4)


def test_virtual_correspondences_drop_points_outside_and_degenerate_poses(virtual):
    b, (p1, p2, valid) = virtual
    # The sideways motion pushes some snapped pairs out of the image: they are dropped, not zeroed.
    assert 0 < int((~valid[3]).sum()) < 100
    inv = ~valid[3]
    np.testing.assert_allclose(p1[3][inv].numpy(), np_lattice(10)[inv.numpy()])  # finite filler
    assert torch.isfinite(p1).all() and torch.isfinite(p2).all()
    # Pure rotation (t = 0): F = 0, nothing can be snapped.
    q1, q2, v0 = virtual_correspondences(b["K"][:1], b["K"][:1], b["R"][:1], torch.zeros(1, 3, dtype=torch.float64), HW)
    assert not v0.any() and torch.isfinite(q1).all()
    F = torch.tensor(np_F(*POSES[0]))[None, None].requires_grad_(True)
    loss = f_loss(F, q1, q2, v0, HW)
    assert loss.item() == 0.0
    loss.backward()
    assert (F.grad == 0).all()


def test_virtual_lattice_layout_closed_form():
    """R = I, t along x: epipolar lines are the image rows, so the same lattice point in both images
    is already consistent and must come back unchanged, cell-centred, x fastest."""
    b = batch_of([(np.eye(3), np.array([1.0, 0.0, 0.0]))])
    p1, p2, valid = virtual_correspondences(b["K"], b["K"], b["R"], b["t"], b["image_size"], grid=4)
    assert valid.all() and p1.shape == (1, 16, 2)
    np.testing.assert_allclose(p1[0].numpy(), np_lattice(4), atol=1e-12)
    np.testing.assert_allclose(p2[0].numpy(), np_lattice(4), atol=1e-12)
    np.testing.assert_allclose(p1[0, :2].numpy(), [[W / 8, H / 8], [3 * W / 8, H / 8]])


def test_depth_virtual_correspondences_are_cv2_projections_of_the_lattice_at_each_depth():
    """Independent reference: cv2.projectPoints of the lattice back-projected at the inverse-depth
    strata; valid exactly where the point is in front of camera 2 and projects inside image 2."""
    b = batch_of(POSES)
    near, far, levels = 3.0, 60.0, 3
    p1, p2, valid = depth_virtual_correspondences(b["K"], b["K"], b["R"], b["t"], b["image_size"], grid=10,
                                                  depth_range=(near, far), levels=levels)
    assert p1.shape == p2.shape == (4, 300, 2) and valid.shape == (4, 300) and p1.dtype == torch.float64
    depths = 1.0 / (1.0 / far + (np.arange(levels) + 0.5) / levels * (1.0 / near - 1.0 / far))
    g = np_lattice(10)
    rays = np.c_[g, np.ones(len(g))] @ np.linalg.inv(K_NP).T
    for i, (R, t) in enumerate(POSES):
        X1 = np.concatenate([d * rays for d in depths])
        uv, _ = cv2.projectPoints(X1, cv2.Rodrigues(R)[0], t.astype(np.float64), K_NP, None)
        uv = uv[:, 0]
        z2 = (X1 @ R.T + t)[:, 2]
        inside = (uv[:, 0] >= 0) & (uv[:, 0] <= W) & (uv[:, 1] >= 0) & (uv[:, 1] <= H)
        np.testing.assert_array_equal(valid[i].numpy(), (z2 > 0) & inside)
        v = valid[i].numpy()
        np.testing.assert_allclose(p1[i].numpy(), np.tile(g, (levels, 1)), atol=1e-12)
        np.testing.assert_allclose(p2[i].numpy()[v], uv[v], atol=1e-8)
        assert np_sym_epipolar(np_F(R, t), p1[i].numpy()[v], p2[i].numpy()[v]).max() < 1e-8
    # Forward motion: the near points at the borders leave image 2, the far ones stay.
    assert (valid[:3].sum(-1) > 150).all() and (valid[:3].sum(-1) < 300).all(), valid.sum(-1)
    per_level = valid[:3].reshape(3, levels, 100).sum(-1)  # farthest stratum first
    assert (per_level[:, 0] > per_level[:, -1]).all(), per_level
    # A point behind camera 2 is invalid, not projected through the centre.
    behind = batch_of([(np.eye(3), np.array([0.0, 0.0, -100.0]))])
    _, q2, v_b = depth_virtual_correspondences(behind["K"], behind["K"], behind["R"], behind["t"], behind["image_size"], grid=4,
                                               depth_range=(near, far), levels=levels)
    assert not v_b.any() and torch.isfinite(q2).all()
    with pytest.raises(ValueError, match="depth_range"):
        depth_virtual_correspondences(b["K"], b["K"], b["R"], b["t"], b["image_size"], depth_range=(10.0, 5.0))


def test_f_loss_on_depth_points_weighs_translation_against_rotation_more_than_the_lattice():
    """On forward-driving poses the lattice's F-loss charges a 2 deg turn of the translation about
    as much as a 0.1 deg rotation error; the depth points charge translation several times more,
    and the true F costs 0 for both."""
    rng = np.random.default_rng(0)
    poses = []
    for _ in range(32):
        R = rot([rng.normal(0, 0.2), 1.0, rng.normal(0, 0.1)], rng.normal(0, 1.0))
        poses.append((R, -R @ np.array([rng.normal(0, 0.02), rng.normal(0, 0.01), rng.uniform(0.6, 1.2)])))
    b = batch_of(poses)
    F = lambda ps: torch.tensor(np.stack([np_F(R, t) for R, t in ps]))  # noqa: E731
    F_true = F(poses)
    F_t = F([(R, rot([0, 1, 0], 2.0) @ t) for R, t in poses])
    F_r = F([(rot([0, 1, 0], 0.1) @ R, t) for R, t in poses])
    ratio = {}
    for kind in ("lattice", "depths"):
        v = make_virtual_correspondences(b["K"], b["K"], b["R"], b["t"], b["image_size"],
                                         {"points": kind, "grid": 10, "depth_range": [3.0, 60.0], "depth_levels": 3})
        cost = lambda F_: f_loss(F_, *v, b["image_size"], clamp=0.02).item()  # noqa: E731
        assert cost(F_true) < 1e-10
        assert cost(F_t) > 1e-3 and cost(F_r) > 1e-3
        ratio[kind] = cost(F_t) / cost(F_r)
    assert ratio["lattice"] < 1.5 and ratio["depths"] > 2.0 * ratio["lattice"], ratio
    with pytest.raises(ValueError, match="pe.f_loss.points"):
        make_virtual_correspondences(b["K"], b["K"], b["R"], b["t"], b["image_size"], {"points": "random", "grid": 10})


# ----------------------------------------------------------------------------- F-loss


def perturbed_F(R: np.ndarray, t: np.ndarray, deg: float, axis=(0.3, 1.0, 0.2)) -> np.ndarray:
    return np_F(rot(axis, deg) @ R if deg else R, t)


def test_f_loss_is_zero_at_the_ground_truth_for_every_estimate(virtual):
    b, (p1, p2, valid) = virtual
    F = torch.stack([torch.tensor(np.stack([np_F(R, t) * s for R, t in POSES])) for s in (1.0, -3.0, 1e-4)], 1)
    assert F.shape == (4, 3, 3, 3)
    for coords in ("normalized", "pixel"):
        assert f_loss(F, p1, p2, valid, b["image_size"], coords=coords).item() < 1e-10
    F32 = F.float()
    assert f_loss(F32, p1.float(), p2.float(), valid, b["image_size"].float()).item() < 1e-5


def test_f_loss_equals_numpy_reference(virtual):
    b, (p1, p2, valid) = virtual
    Fs = np.stack([np.stack([perturbed_F(R, t, 0.3), perturbed_F(R, t, 1.0, (1, 0, 0))]) for R, t in POSES])
    T = np.array([[2 / W, 0, -1], [0, 2 / H, -1], [0, 0, 1]])
    for coords, clamp in (("normalized", 0.02), ("pixel", 2.0), ("normalized", 1e3)):
        per = []
        for i in range(4):
            v = valid[i].numpy()
            x1, x2 = p1[i].numpy()[v], p2[i].numpy()[v]
            for d in range(2):
                F = Fs[i, d]
                if coords == "normalized":
                    d_np = np_sym_epipolar(np.linalg.inv(T).T @ F @ np.linalg.inv(T), np_norm_coords(x1), np_norm_coords(x2))
                else:
                    d_np = np_sym_epipolar(F, x1, x2)
                per.append(np.minimum(d_np, clamp).mean())
        got = f_loss(torch.tensor(Fs), p1, p2, valid, b["image_size"], clamp=clamp, coords=coords).item()
        np.testing.assert_allclose(got, np.mean(per), rtol=1e-10)
    with pytest.raises(ValueError):
        f_loss(torch.tensor(Fs), p1, p2, valid, b["image_size"], coords="metres")


def test_f_loss_grows_monotonically_with_the_pose_error_and_saturates(virtual):
    b, (p1, p2, valid) = virtual
    angles = [0.0, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0]
    losses = []
    for a in angles:
        F = torch.tensor(np.stack([perturbed_F(R, t, a) for R, t in POSES[:3]]))[:, None]
        losses.append(f_loss(F, p1[:3], p2[:3], valid[:3], b["image_size"][:3]).item())
    assert losses[0] < 1e-10
    assert all(x < y for x, y in zip(losses[:-1], losses[1:])), losses
    assert all(x <= 0.02 + 1e-15 for x in losses)
    assert losses[-1] > 0.95 * 0.02, losses  # 30 degrees off: (nearly) every point clamped
    # A clamp below every distance: the loss equals the clamp and has no gradient.
    F = torch.tensor(np.stack([perturbed_F(R, t, 5.0) for R, t in POSES[:3]]))[:, None].requires_grad_(True)
    loss = f_loss(F, p1[:3], p2[:3], valid[:3], b["image_size"][:3], clamp=1e-7)
    assert loss.item() == pytest.approx(1e-7, rel=1e-12)
    loss.backward()
    assert (F.grad == 0).all()


def test_f_loss_gradcheck(virtual):
    b, (p1, p2, valid) = virtual
    # Differentiate w.r.t. F in [-1, 1] coordinates (well scaled: a 1e-6 step on a pixel-F entry
    # that multiplies x1 * x2 ~ 1e5 would not be a small perturbation), mapped to pixels inside.
    T = torch.tensor([[2 / W, 0, -1], [0, 2 / H, -1], [0, 0, 1]], dtype=torch.float64)
    F_px = np.stack([np.stack([perturbed_F(R, t, 0.1), perturbed_F(R, t, 0.3, (1, 0, 0))]) for R, t in POSES[:2]])
    Fn = T.inverse().T @ torch.tensor(F_px) @ T.inverse()
    Fn = (Fn / Fn.norm(dim=(-1, -2), keepdim=True)).requires_grad_(True)
    sub = slice(0, 100, 11)  # 10 points per pair keeps gradcheck fast
    args = (p1[:2, sub], p2[:2, sub], valid[:2, sub], b["image_size"][:2])
    # A clamp in the widest gap between the middle distances: some points clamped, none at the kink.
    d = np.sort(np.concatenate([np_sym_epipolar(Fn[i, j].detach().numpy(), np_norm_coords(args[0][i].numpy()),
                                       np_norm_coords(args[1][i].numpy())) for i in range(2) for j in range(2)]))
    mid = d[len(d) // 4: 3 * len(d) // 4]
    k = int(np.argmax(np.diff(mid)))
    clamp_n = float(mid[k] + mid[k + 1]) / 2
    assert mid[k + 1] - mid[k] > 1e-2 * clamp_n

    def loss(Fn_, clamp, coords):
        return f_loss(T.T @ Fn_ @ T, *args, clamp=clamp, coords=coords)

    assert 0 < loss(Fn.detach(), clamp_n, "normalized").item() < clamp_n
    for coords, clamp in (("normalized", clamp_n), ("pixel", 1e3)):
        assert torch.autograd.gradcheck(lambda F_: loss(F_, clamp, coords), (Fn,))


# ----------------------------------------------------------------------------- candidates / SVD


def test_pose_candidates_match_opencv_and_kornia():
    import kornia.geometry.epipolar as KE

    rng = np.random.default_rng(0)
    for R, t in POSES:
        F = np_F(R, t) * rng.choice([-1, 1]) * rng.uniform(0.1, 10)
        Rc, tc = pose_candidates(torch.tensor(F), torch.tensor(K_NP), torch.tensor(K_NP))
        assert Rc.shape == (4, 3, 3) and tc.shape == (4, 3)
        E = K_NP.T @ F @ K_NP
        R1, R2, t_cv = cv2.decomposeEssentialMat(E)
        t_cv = t_cv.ravel()
        ours = {(tuple(np.round(Rc[k].numpy(), 8).ravel()), tuple(np.round(tc[k].numpy(), 8))) for k in range(4)}
        ref = {(tuple(np.round(Rx, 8).ravel()), tuple(np.round(s * t_cv, 8))) for Rx in (R1, R2) for s in (1, -1)}
        assert ours == ref
        R1k, R2k, tk = KE.decompose_essential_matrix(torch.tensor(E))
        tk = tk.numpy().ravel()
        ref2 = {(tuple(np.round(Rx.numpy(), 8).ravel()), tuple(np.round(s * tk, 8))) for Rx in (R1k, R2k) for s in (1, -1)}
        assert ours == ref2
        # Canonical order: Ra (index 0, 1) is the rotation of the smaller angle, here the true one.
        np.testing.assert_allclose(Rc[0].numpy(), R, atol=1e-9)
        np.testing.assert_allclose(Rc[1].numpy(), R, atol=1e-9)
        assert abs(tc[0].numpy()).argmax() == np.argmax(tc[0].numpy())
        np.testing.assert_allclose(tc[1].numpy(), -tc[0].numpy())
        assert np.isclose(abs(tc[0].numpy() @ t / np.linalg.norm(t)), 1.0)
        for Rk in Rc.numpy():
            np.testing.assert_allclose(Rk @ Rk.T, np.eye(3), atol=1e-12)
            assert np.isclose(np.linalg.det(Rk), 1.0)


def _sign_invariant_objective(Rc: torch.Tensor, tc: torch.Tensor, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(Rc.shape, generator=g, dtype=Rc.dtype)
    c = torch.randn(tc.shape, generator=g, dtype=tc.dtype)
    return (a * Rc).sum() + (c * tc).sum()


def test_guarded_svd_backward_equals_torch_autograd_for_distinct_singular_values():
    g = torch.Generator().manual_seed(1)
    A = torch.randn(5, 3, 3, generator=g, dtype=torch.float64)
    A1 = A.clone().requires_grad_(True)
    U, _, V = _GuardedSVD3.apply(A1)
    _sign_invariant_objective(*_candidates_from_svd(U, V)).backward()
    A2 = A.clone().requires_grad_(True)
    U2, _, Vh2 = torch.linalg.svd(A2)
    _sign_invariant_objective(*_candidates_from_svd(U2, Vh2.transpose(-1, -2))).backward()
    torch.testing.assert_close(A1.grad, A2.grad, rtol=1e-9, atol=1e-10)
    # Singular values too (through a loss on S).
    A3 = A.clone().requires_grad_(True)
    (_GuardedSVD3.apply(A3)[1] * torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)).sum().backward()
    A4 = A.clone().requires_grad_(True)
    (torch.linalg.svdvals(A4) * torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64)).sum().backward()
    torch.testing.assert_close(A3.grad, A4.grad, rtol=1e-9, atol=1e-10)


def test_pose_candidates_gradcheck_on_a_generic_input():
    g = torch.Generator().manual_seed(0)
    R, t = POSES[0]
    F = torch.tensor(np_F(R, t)) + 1e-3 * torch.randn(3, 3, generator=g, dtype=torch.float64)  # s1 != s2
    K = torch.tensor(K_NP)
    F = F.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda F_: pose_candidates(F_, K, K), (F,))


def test_gradients_are_finite_at_an_exact_essential_matrix():
    # E = [e_z]x has s1 = s2 = 1 exactly: torch's own SVD backward is NaN there (the control) ...
    E = torch.tensor([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 0.0]], dtype=torch.float64)
    assert torch.equal(torch.linalg.svdvals(E)[:2], torch.ones(2, dtype=torch.float64))
    E_t = E.clone().requires_grad_(True)
    U, _, Vh = torch.linalg.svd(E_t)
    _sign_invariant_objective(*_candidates_from_svd(U, Vh.transpose(-1, -2))).backward()
    assert not torch.isfinite(E_t.grad).all()
    # ... the guarded one is finite, and equals the limit of the exact gradient from nearby E.
    I = torch.eye(3, dtype=torch.float64)
    E_g = E.clone().requires_grad_(True)
    _sign_invariant_objective(*pose_candidates(E_g, I, I)).backward()
    assert torch.isfinite(E_g.grad).all()
    near = (E + torch.diag(torch.tensor([1e-6, 0.0, 0.0], dtype=torch.float64))).requires_grad_(True)
    _sign_invariant_objective(*pose_candidates(near, I, I)).backward()
    torch.testing.assert_close(E_g.grad, near.grad, atol=1e-4, rtol=1e-4)
    # The pose-loss at exact ground-truth fundamentals (all estimates, both rules).
    b = batch_of(POSES[:3])
    F = fundamental_from_pose(b["R"], b["t"], b["K"], b["K"])[:, None].repeat(1, 2, 1, 1).requires_grad_(True)
    x = [points_in_front(R, t, 30, i) for i, (R, t) in enumerate(POSES[:3])]
    p1 = torch.tensor(np.stack([a for a, _ in x]))
    p2 = torch.tensor(np.stack([c for _, c in x]))
    for rule in ("closest_to_gt", "cheirality"):
        F.grad = None
        loss, _ = pose_loss(F, b["K"], b["K"], b["R"], b["t"], c_r=1.0, c_t=1.0, rule=rule,
                            pts1=p1, pts2=p2, valid=torch.ones(3, 30, dtype=torch.bool))
        loss.backward()
        assert torch.isfinite(F.grad).all(), rule


# ----------------------------------------------------------------------------- selection / pose-loss


@pytest.fixture(scope="module")
def clean():
    """Ground-truth F of each pose, noise-free matches in front of both cameras."""
    b = batch_of(POSES)
    x = [points_in_front(R, t, 50, 10 + i) for i, (R, t) in enumerate(POSES)]
    b["pts1"] = torch.tensor(np.stack([a for a, _ in x]))
    b["pts2"] = torch.tensor(np.stack([c for _, c in x]))
    b["valid"] = torch.ones(4, 50, dtype=torch.bool)
    b["F"] = fundamental_from_pose(b["R"], b["t"], b["K"], b["K"])
    return b


def test_both_selection_rules_pick_the_true_pose_on_clean_data(clean):
    b = clean
    Rc, tc = pose_candidates(b["F"], b["K"], b["K"])
    t_unit = b["t"] / b["t"].norm(dim=-1, keepdim=True)
    counts = cheirality_counts(Rc, tc, b["pts1"], b["pts2"], b["valid"], b["K"], b["K"])
    for rule in ("closest_to_gt", "cheirality"):
        R, t = select_pose(Rc, tc, b["R"], b["t"], rule, b["pts1"], b["pts2"], b["valid"], b["K"], b["K"])
        torch.testing.assert_close(R, b["R"], atol=1e-9, rtol=0)
        torch.testing.assert_close(t, t_unit, atol=1e-9, rtol=0)
    for i in range(4):  # exactly one candidate has every point in front
        assert sorted(counts[i].tolist())[-1] == 50 and sorted(counts[i].tolist())[-2] < 50
        # Independent check: cv2.recoverPose on the same matches picks the same pose.
        n1 = cv2.undistortPoints(b["pts1"][i].numpy()[:, None], K_NP, None)[:, 0]
        n2 = cv2.undistortPoints(b["pts2"][i].numpy()[:, None], K_NP, None)[:, 0]
        E = K_NP.T @ b["F"][i].numpy() @ K_NP
        _, R_cv, t_cv, _ = cv2.recoverPose(E, n1, n2, np.eye(3))
        k = int(counts[i].argmax())
        np.testing.assert_allclose(Rc[i, k].numpy(), R_cv, atol=1e-8)
        np.testing.assert_allclose(tc[i, k].numpy(), t_cv.ravel(), atol=1e-8)


def test_rules_differ_when_the_reference_is_misleading(clean):
    """closest_to_gt follows the given reference (here a sign-flipped t), cheirality the data."""
    b = clean
    Rc, tc = pose_candidates(b["F"], b["K"], b["K"])
    _, t_gt_rule = select_pose(Rc, tc, b["R"], -b["t"], "closest_to_gt")
    _, t_ch = select_pose(Rc, tc, None, None, "cheirality", b["pts1"], b["pts2"], b["valid"], b["K"], b["K"])
    t_unit = b["t"] / b["t"].norm(dim=-1, keepdim=True)
    torch.testing.assert_close(t_gt_rule, -t_unit, atol=1e-9, rtol=0)
    torch.testing.assert_close(t_ch, t_unit, atol=1e-9, rtol=0)
    with pytest.raises(ValueError):
        select_pose(Rc, tc, None, None, "cheirality")
    with pytest.raises(ValueError):
        select_pose(Rc, tc, b["R"], b["t"], "nearest")


def test_pose_loss_is_zero_at_the_ground_truth(clean):
    b = clean
    F = torch.stack([b["F"] * s for s in (1.0, -2.5, 1e-3)], 1)  # any scale and sign, D = 3
    for rule in ("closest_to_gt", "cheirality"):
        loss, stats = pose_loss(F, b["K"], b["K"], b["R"], b["t"] * 7.0, rule=rule,
                                pts1=b["pts1"], pts2=b["pts2"], valid=b["valid"])
        assert loss.item() < 1e-12, rule
        assert stats["rot_err_deg"] < 1e-6 and stats["trans_err_deg"] < 1e-6
        assert set(stats) >= {"loss_rot", "loss_trans", "rot_err_deg", "trans_err_deg"}
    # float32 input works and stays accurate.
    loss32, _ = pose_loss(F.float(), b["K"].float(), b["K"].float(), b["R"].float(), b["t"].float())
    assert loss32.dtype == torch.float32 and loss32.item() < 1e-5


def test_pose_loss_value_against_scipy_quaternions_and_clamps(clean):
    b = clean
    extra = [rot([0.2, 1.0, 0.1], 2.0), rot([1.0, 0.0, 0.3], 0.5)]
    Fs, terms = [], []
    for d, dR in enumerate(extra):
        row = []
        for i, (R, t) in enumerate(POSES):
            t_est = t + np.array([0.1, -0.05, 0.0]) * (d + 1)
            R_est = dR @ R
            row.append(np_F(R_est, t_est))
            q_err = np.linalg.norm(np_quat_wxyz(R_est) - np_quat_wxyz(R))
            t_err = np.linalg.norm(t_est / np.linalg.norm(t_est) - t / np.linalg.norm(t))
            terms.append((q_err, t_err))
        Fs.append(np.stack(row))
    F = torch.tensor(np.stack(Fs, 1), requires_grad=True)  # (4, 2, 3, 3)
    q_err, t_err = np.array(terms).T
    for c_r, c_t in ((10.0, 10.0), (0.01, 0.05), (1e-6, 1e-6)):
        F.grad = None
        loss, stats = pose_loss(F, b["K"], b["K"], b["R"], b["t"], c_r=c_r, c_t=c_t, lambda_rt=0.3)
        expect = np.mean(np.minimum(q_err, c_r) + 0.3 * np.minimum(t_err, c_t))
        np.testing.assert_allclose(loss.item(), expect, rtol=1e-8)
        np.testing.assert_allclose(stats["loss_rot"], np.mean(np.minimum(q_err, c_r)), rtol=1e-8)
        loss.backward()
        if c_r == 1e-6:  # everything clamped: constant loss, no gradient
            assert loss.item() == pytest.approx(1e-6 + 0.3 * 1e-6, rel=1e-9)
            assert (F.grad == 0).all()
        else:
            assert F.grad.abs().sum() > 0
    # Sanity on the stats: the rotation errors are those of the perturbations.
    _, stats = pose_loss(F, b["K"], b["K"], b["R"], b["t"])
    np.testing.assert_allclose(stats["rot_err_deg"], np.mean([2.0, 0.5]), rtol=1e-6)
    np.testing.assert_allclose(stats["rot_err_deg_last"], 0.5, rtol=1e-6)


def test_pose_loss_gradcheck(clean):
    b = clean
    g = torch.Generator().manual_seed(0)
    F0 = b["F"][:2] / b["F"][:2].norm(dim=(-1, -2), keepdim=True)
    F = (F0[:, None].repeat(1, 2, 1, 1) + 1e-3 * torch.randn(2, 2, 3, 3, generator=g, dtype=torch.float64))
    F = F.requires_grad_(True)
    args = (b["K"][:2], b["K"][:2], b["R"][:2], b["t"][:2])
    for rule in ("closest_to_gt", "cheirality"):
        kw = dict(c_r=10.0, c_t=10.0, lambda_rt=0.5, rule=rule, pts1=b["pts1"][:2], pts2=b["pts2"][:2], valid=b["valid"][:2])
        assert pose_loss(F.detach(), *args, **kw)[0].item() > 1e-4
        assert torch.autograd.gradcheck(lambda F_: pose_loss(F_, *args, **kw)[0], (F,))


# ----------------------------------------------------------------------------- schedule


def test_clamp_schedule():
    sched = list(REFERENCE_CLAMP_SCHEDULE)
    assert clamp_schedule(0, sched) == (0.1, 0.5)
    assert clamp_schedule(2999, sched) == (0.1, 0.5)
    assert clamp_schedule(3000, sched) == (0.01, 0.3)
    assert clamp_schedule(5999, sched) == (0.01, 0.3)
    assert clamp_schedule(6000, sched) == (0.001, 0.1)
    assert clamp_schedule(10**7, sched) == (0.001, 0.1)
    assert clamp_schedule(3500, sched[::-1]) == (0.01, 0.3)  # order does not matter
    with pytest.raises(ValueError):
        clamp_schedule(0, [])
    with pytest.raises(ValueError):
        clamp_schedule(5, [{"from_step": 10, "c_r": 0.1, "c_t": 0.5}])
    with pytest.raises(ValueError):
        clamp_schedule(5, [{"from_step": 0, "c_r": 0.1}])
    with pytest.raises(ValueError):
        clamp_schedule(5, [{"from_step": 0, "c_r": 0.1, "c_t": 0.5}, {"from_step": 0, "c_r": 0.2, "c_t": 0.5}])
