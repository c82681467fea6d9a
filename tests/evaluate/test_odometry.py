"""Tests for deepfepe.evaluate.odometry: Umeyama alignment and the KITTI metric."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from deepfepe.sequences.kitti_poses import relative_poses, write_kitti_poses
from deepfepe.evaluate.odometry import KITTI_LENGTHS, kitti_metric, kitti_metric_files, kitti_segment_errors, trajectory_distances, vo_trajectory
from deepfepe.geometry.alignment import align_trajectory, umeyama_alignment

# --------------------------------------------------------------------- helpers


def pose(R: np.ndarray, p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


def rot_y(a: float) -> np.ndarray:
    """Rotation about the camera y axis (yaw for KITTI's x-right, y-down, z-forward)."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def driving_trajectory(n: int, seed: int, step_len: float | None = None) -> np.ndarray:
    """(n, 4, 4) camera-to-world poses of a car-like path starting at identity.

    Each frame moves forward (camera +z) by about 1 m (exactly ``step_len`` if
    given) while turning slowly, with small pitch/roll so the path is 3-D.
    """
    rng = np.random.default_rng(seed)
    yaw_rate = np.cumsum(rng.normal(scale=5e-4, size=n))  # smooth turning, radius ~ 100 m
    T = np.empty((n, 4, 4))
    T[0] = np.eye(4)
    for k in range(1, n):
        d = step_len if step_len is not None else rng.uniform(0.6, 1.4)
        dR = Rotation.from_rotvec([rng.normal(scale=2e-3), yaw_rate[k], rng.normal(scale=2e-3)])
        T[k] = T[k - 1] @ pose(dR.as_matrix(), [0.0, 0.0, d])
    return T


def straight_road(n: int, step_len: float = 1.0) -> np.ndarray:
    """Camera driving straight along +z, identity orientation."""
    T = np.repeat(np.eye(4)[None], n, axis=0)
    T[:, 2, 3] = step_len * np.arange(n)
    return T


def noisy_estimate(gt: np.ndarray, seed: int, rot_sigma: float, trans_sigma: float) -> np.ndarray:
    """Chain gt's relative motions with noise added, giving drift like real VO."""
    rng = np.random.default_rng(seed)
    est = np.empty_like(gt)
    est[0] = gt[0]
    for k in range(1, len(gt)):
        rel = np.linalg.inv(gt[k - 1]) @ gt[k]
        noise = pose(Rotation.from_rotvec(rng.normal(scale=rot_sigma, size=3)).as_matrix(),
                     rng.normal(scale=trans_sigma, size=3))
        est[k] = est[k - 1] @ rel @ noise
    return est


def random_sim3(seed: int) -> tuple[float, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (float(rng.uniform(0.2, 5.0)), Rotation.random(random_state=rng).as_matrix(),
            rng.normal(scale=10.0, size=3))


def sim3_cost(s: float, R: np.ndarray, t: np.ndarray, src: np.ndarray, dst: np.ndarray) -> float:
    return float(((dst - (s * src @ R.T + t)) ** 2).sum())


def scipy_sim3_fit(src: np.ndarray, dst: np.ndarray, x0: np.ndarray, with_scale: bool = True):
    """Direct nonlinear least squares over (rotvec, log s, t), R constrained to SO(3)."""

    def unpack(x):
        s = np.exp(x[3]) if with_scale else 1.0
        return s, Rotation.from_rotvec(x[:3]).as_matrix(), x[4:7]

    def resid(x):
        s, R, t = unpack(x)
        return (dst - (s * src @ R.T + t)).ravel()

    sol = least_squares(resid, x0, xtol=1e-15, ftol=1e-15, gtol=1e-15, method="lm")
    return unpack(sol.x)


# -------------------------------------------------------------------- Umeyama


def test_umeyama_recovers_exact_similarity() -> None:
    s0, R0, t0 = random_sim3(seed=10)
    src = np.random.default_rng(11).normal(size=(25, 3)) * 5.0
    dst = s0 * src @ R0.T + t0
    s, R, t = umeyama_alignment(src, dst)
    assert s == pytest.approx(s0, rel=1e-12)
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-10)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)


def test_umeyama_rigid_without_scale() -> None:
    _, R0, t0 = random_sim3(seed=12)
    src = np.random.default_rng(13).normal(size=(10, 3))
    s, R, t = umeyama_alignment(src, src @ R0.T + t0, with_scale=False)
    assert s == 1.0
    np.testing.assert_allclose(R, R0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-12)


@pytest.mark.parametrize("with_scale", [True, False])
def test_umeyama_matches_nonlinear_least_squares_on_noisy_data(with_scale: bool) -> None:
    s0, R0, t0 = random_sim3(seed=14)
    rng = np.random.default_rng(15)
    src = rng.normal(size=(40, 3)) * 3.0
    dst = s0 * src @ R0.T + t0 + rng.normal(scale=0.5, size=src.shape)
    s, R, t = umeyama_alignment(src, dst, with_scale=with_scale)
    # Start the optimiser away from the answer (perturbed truth).
    x0 = np.concatenate([(Rotation.from_matrix(R0) * Rotation.from_rotvec([0.2, -0.1, 0.1])).as_rotvec(),
                         [np.log(s0) + 0.3], t0 + 1.0])
    s_ref, R_ref, t_ref = scipy_sim3_fit(src, dst, x0, with_scale)
    assert s == pytest.approx(s_ref, rel=1e-7)
    np.testing.assert_allclose(R, R_ref, atol=1e-7)
    np.testing.assert_allclose(t, t_ref, atol=1e-6)
    assert sim3_cost(s, R, t, src, dst) <= sim3_cost(s_ref, R_ref, t_ref, src, dst) * (1 + 1e-12)


def test_umeyama_reflection_exact_known_answer() -> None:
    # Planar points (z = 0) mirrored in x.  The best orthogonal matrix is the
    # reflection diag(-1, 1, 1); the best *rotation* is Ry(pi) = diag(-1, 1, -1),
    # which maps the plane onto its mirror image exactly.
    rng = np.random.default_rng(16)
    src = np.column_stack([rng.normal(size=(12, 2)), np.zeros(12)])
    dst = src * np.array([-1.0, 1.0, 1.0])
    s, R, t = umeyama_alignment(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(R, np.diag([-1.0, 1.0, -1.0]), atol=1e-12)
    assert s == pytest.approx(1.0, rel=1e-12)
    np.testing.assert_allclose(s * src @ R.T + t, dst, atol=1e-12)


def test_umeyama_reflection_is_global_optimum_over_rotations() -> None:
    # Generic 3-D points mirrored: no rotation fits exactly; Umeyama's sign
    # correction must still give the SO(3) optimum (checked by multi-start LSQ).
    rng = np.random.default_rng(17)
    src = rng.normal(size=(30, 3)) * np.array([3.0, 2.0, 1.0])
    dst = 2.0 * src * np.array([1.0, 1.0, -1.0]) + np.array([1.0, 2.0, 3.0])
    U, _, Vt = np.linalg.svd((dst - dst.mean(0)).T @ (src - src.mean(0)))
    assert np.linalg.det(U @ Vt) < 0  # the naive solution is a reflection here
    s, R, t = umeyama_alignment(src, dst)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    cost = sim3_cost(s, R, t, src, dst)
    best = np.inf
    for k in range(8):
        x0 = np.concatenate([Rotation.random(random_state=100 + k).as_rotvec(), [0.0], np.zeros(3)])
        best = min(best, sim3_cost(*scipy_sim3_fit(src, dst, x0), src, dst))
    assert cost == pytest.approx(best, rel=1e-9)


def test_umeyama_rejects_bad_input() -> None:
    pts = np.random.default_rng(18).normal(size=(5, 3))
    with pytest.raises(ValueError, match="at least 3"):
        umeyama_alignment(pts[:2], pts[:2])
    with pytest.raises(ValueError, match="degenerate"):
        umeyama_alignment(np.tile([1.0, 2.0, 3.0], (5, 1)), pts)
    with pytest.raises(ValueError, match="degenerate"):
        umeyama_alignment(pts, np.tile([1.0, 2.0, 3.0], (5, 1)))
    with pytest.raises(ValueError, match="same shape"):
        umeyama_alignment(pts, pts[:4])


def test_align_trajectory_applies_sim3_to_whole_poses() -> None:
    gt = driving_trajectory(60, seed=19)
    s0, R0, t0 = random_sim3(seed=20)
    # est = gt seen through an unknown similarity: x_gt = s0 R0 x_est + t0.
    est = np.empty_like(gt)
    est[:, :3, :3] = R0.T @ gt[:, :3, :3]
    est[:, :3, 3] = (gt[:, :3, 3] - t0) @ R0 / s0
    est[:, 3] = [0, 0, 0, 1]
    np.testing.assert_allclose(align_trajectory(est, gt), gt, atol=1e-9)


def test_trajectory_distances() -> None:
    T = straight_road(5, step_len=2.0)
    T[3, 0, 3] = 1.0  # a 3-4-5 style detour
    d = trajectory_distances(T)
    np.testing.assert_allclose(d, [0, 2, 4, 4 + np.sqrt(5), 4 + 2 * np.sqrt(5)], atol=1e-15)


# ---------------------------------------------------------------- KITTI metric


@pytest.mark.parametrize("align", [False, True])
def test_identical_trajectories_give_zero_error(align: bool) -> None:
    gt = driving_trajectory(900, seed=21)
    m = kitti_metric(gt, gt.copy(), KITTI_LENGTHS, step=10, align=align)
    assert m["num_segments"] > 0
    assert m["t_err_percent"] < 1e-9
    # arccos loses precision near angle 0: ~1e-8 rad is rounding, not error.
    assert m["r_err_deg_per_100m"] < 1e-5


def test_similarity_transformed_estimate_zero_after_alignment() -> None:
    gt = driving_trajectory(900, seed=22)
    _, R0, t0 = random_sim3(seed=23)
    M = pose(R0, t0)
    est = gt.copy()
    est[:, :3, 3] *= 3.0  # positions scaled by 3 ...
    est = M @ est  # ... then moved rigidly (rotation applied to orientations too)
    aligned = kitti_metric(gt, est, KITTI_LENGTHS, step=10, align=True)
    assert aligned["align_scale"] == pytest.approx(1.0 / 3.0, rel=1e-10)
    assert aligned["t_err_percent"] < 1e-8
    assert aligned["r_err_deg_per_100m"] < 1e-5

    raw = kitti_metric(gt, est, KITTI_LENGTHS, step=10, align=False)
    assert raw["align_scale"] is None
    assert raw["t_err_percent"] > 50.0
    # Unaligned, relative motions are 3x too long: |t_E| = 2 |chord of the gt segment|.
    # A rigid motion applied on the left cancels in relative poses: no rotation error.
    dist = trajectory_distances(gt)
    for e in kitti_segment_errors(gt, est, KITTI_LENGTHS, step=10):
        j = int(np.argmax(dist > dist[e.first_frame] + e.length))
        chord = np.linalg.norm(gt[j, :3, 3] - gt[e.first_frame, :3, 3])
        assert e.t_err == pytest.approx(2.0 * chord / e.length, rel=1e-9)
        assert e.r_err < 1e-9


def test_constant_yaw_drift_closed_form() -> None:
    # GT: straight road, 1 m per frame.  Est: same positions, heading turning by
    # delta every frame.  With the devkit's strict rule dist[j] > dist[i] + L the
    # segment of length L ends at j = i + L + 1, so the error angle is (L+1) delta.
    delta = 1e-3
    n = 1000
    gt = straight_road(n)
    est = gt.copy()
    est[:, :3, :3] = np.stack([rot_y(k * delta) for k in range(n)])
    errs = kitti_segment_errors(gt, est, KITTI_LENGTHS, step=10)
    for L in KITTI_LENGTHS:
        recs = [e for e in errs if e.length == L]
        # first frames 0, 10, ... with i + L + 1 <= n - 1
        assert [e.first_frame for e in recs] == list(range(0, int(n - 1 - L), 10))
        for e in recs:
            assert e.r_err == pytest.approx((L + 1) * delta / L, rel=1e-9)

    for align in (False, True):  # the rotation error is invariant to Sim(3) alignment
        m = kitti_metric(gt, est, KITTI_LENGTHS, step=10, align=align)
        for L in KITTI_LENGTHS:
            expected = (L + 1) / L * delta * 180.0 / np.pi * 100.0  # ~= delta*100 deg/100m, delta in deg
            assert m["per_length"][L]["r_err_deg_per_100m"] == pytest.approx(expected, rel=1e-9)
        expected_all = np.mean([(e.length + 1) / e.length for e in errs]) * delta * 180.0 / np.pi * 100.0
        assert m["r_err_deg_per_100m"] == pytest.approx(expected_all, rel=1e-9)
        assert m["num_segments"] == len(errs)


def test_known_translation_error_ten_percent() -> None:
    # Est drives 1.1 m per frame where GT drives 1 m: the error over a segment
    # ending at j = i + L + 1 is 0.1 (L + 1) m, i.e. 10 % * (L+1)/L.
    n = 900
    gt = straight_road(n, 1.0)
    est = straight_road(n, 1.1)
    m = kitti_metric(gt, est, KITTI_LENGTHS, step=10, align=False)
    for L in KITTI_LENGTHS:
        pl = m["per_length"][L]
        if L <= n - 2:
            assert pl["t_err_percent"] == pytest.approx(10.0 * (L + 1) / L, rel=1e-9)
            assert pl["r_err_deg_per_100m"] == 0.0
        else:
            assert pl["num_segments"] == 0
    assert 10.0 < m["t_err_percent"] < 10.0 * 101 / 100 + 1e-9
    # Aligned, the scale is recovered exactly and the error disappears.
    assert kitti_metric(gt, est, KITTI_LENGTHS, align=True)["t_err_percent"] < 1e-9


def reference_segment_errors(gt, est, lengths, step):
    """Straightforward transcription of the devkit loops (independent of the module)."""
    n = len(gt)
    dist = [0.0]
    for k in range(1, n):
        dist.append(dist[-1] + float(np.sqrt(((gt[k, :3, 3] - gt[k - 1, :3, 3]) ** 2).sum())))
    out = []
    for first in range(0, n, step):
        for L in lengths:
            last = -1
            for k in range(first, n):
                if dist[k] > dist[first] + L:
                    last = k
                    break
            if last == -1:
                continue
            d_gt = np.linalg.solve(gt[first], gt[last])
            d_est = np.linalg.solve(est[first], est[last])
            E = np.linalg.solve(d_gt, d_est)  # inv(d_gt) d_est: the brief's order
            c = (np.trace(E[:3, :3]) - 1.0) / 2.0
            r = np.arccos(max(-1.0, min(1.0, c)))
            out.append((first, L, r / L, np.linalg.norm(E[:3, 3]) / L))
    return out


def test_segment_errors_match_reference_loop() -> None:
    gt = driving_trajectory(400, seed=24)
    est = noisy_estimate(gt, seed=25, rot_sigma=2e-3, trans_sigma=0.03)
    lengths = (20.0, 50.0, 100.0, 150.0)
    got = kitti_segment_errors(gt, est, lengths, step=7)
    ref = reference_segment_errors(gt, est, lengths, step=7)
    assert len(got) == len(ref) > 100
    for g, r in zip(got, ref):
        assert (g.first_frame, g.length) == (r[0], r[1])
        assert g.r_err == pytest.approx(r[2], rel=1e-9, abs=1e-13)
        assert g.t_err == pytest.approx(r[3], rel=1e-9, abs=1e-13)
    # Summary statistics are plain means over these records.
    m = kitti_metric(gt, est, lengths, step=7, align=False)
    assert m["num_segments"] == len(ref)
    assert m["t_err_percent"] == pytest.approx(np.mean([r[3] for r in ref]) * 100, rel=1e-9)
    assert m["r_err_deg_per_100m"] == pytest.approx(
        np.mean([r[2] for r in ref]) * 180 / np.pi * 100, rel=1e-9)
    for L in lengths:
        sel = [r for r in ref if r[1] == L]
        assert m["per_length"][L]["num_segments"] == len(sel)
        assert m["per_length"][L]["t_err_percent"] == pytest.approx(
            np.mean([r[3] for r in sel]) * 100, rel=1e-9)


def test_too_short_sequence_raises() -> None:
    gt = straight_road(50)  # 49 m of path
    with pytest.raises(ValueError, match=r"49 m.*100 m"):
        kitti_metric(gt, gt, (100.0, 200.0), align=False)
    # Exactly L of path is not enough either (strict '>').
    gt = straight_road(101)
    with pytest.raises(ValueError, match="does not exceed"):
        kitti_metric(gt, gt, (100.0,), align=False)
    assert kitti_metric(straight_road(102), straight_road(102), (100.0,), align=False)["num_segments"] == 1


def test_metric_rejects_mismatched_shapes() -> None:
    with pytest.raises(ValueError, match="same shape"):
        kitti_metric(straight_road(300), straight_road(299), (100.0,))


# ------------------------------------------------------------- VO trajectory


def test_vo_trajectory_reproduces_unit_step_ground_truth() -> None:
    gt = driving_trajectory(300, seed=26, step_len=1.0)
    R_rel, t_rel = relative_poses(gt)
    # Scale-free estimates: each translation known only up to a positive factor.
    t_scaled = t_rel * np.random.default_rng(27).uniform(0.01, 50.0, size=(len(t_rel), 1))
    vo = vo_trajectory(R_rel, t_scaled)
    assert vo.shape == gt.shape
    np.testing.assert_allclose(vo, gt, atol=1e-9)
    m = kitti_metric(gt, vo, (50.0, 100.0, 200.0), step=10, align=False)
    assert m["t_err_percent"] < 1e-7


def test_vo_trajectory_zero_translation_raises() -> None:
    R = np.repeat(np.eye(3)[None], 2, axis=0)
    with pytest.raises(ValueError, match="zero-norm"):
        vo_trajectory(R, np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]]))


# ---------------------------------------------------------------------- files


def test_metric_files_round_trip_and_count_mismatch(tmp_path: Path) -> None:
    gt = driving_trajectory(400, seed=28)
    est = noisy_estimate(gt, seed=29, rot_sigma=1e-3, trans_sigma=0.02)
    gt_f, est_f = tmp_path / "gt" / "00.txt", tmp_path / "est" / "00.txt"
    write_kitti_poses(gt_f, gt)
    write_kitti_poses(est_f, est)
    from_files = kitti_metric_files(gt_f, est_f, (50.0, 100.0), 10, True)
    in_memory = kitti_metric(gt, est, (50.0, 100.0), 10, True)
    assert from_files["t_err_percent"] == in_memory["t_err_percent"]
    assert from_files["r_err_deg_per_100m"] == in_memory["r_err_deg_per_100m"]

    write_kitti_poses(est_f, est[:-3])
    with pytest.raises(ValueError) as info:
        kitti_metric_files(gt_f, est_f, (50.0,), 10, True)
    msg = str(info.value)
    assert str(gt_f) in msg and str(est_f) in msg and "400" in msg and "397" in msg
