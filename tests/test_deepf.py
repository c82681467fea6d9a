"""DeepF network (deepfepe.pose.deepf): shapes, masking / padding invariance, the solver plumbing,
the residual features, gradients, and two short trainings on synthetic two-view problems.

References are independent of the module: numpy epipolar distances, torch's own InstanceNorm1d,
and deepfepe.geometry.weighted_eight_point called directly.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation
from torch import nn

from deepfepe.geometry import rotation_error_deg, translation_error_deg, weighted_eight_point
from deepfepe.pose.deepf import (
    DeepF,
    MaskedInstanceNorm1d,
    PointwiseWeightNet,
    fundamental_to_normalized,
    normalization_matrix,
    normalize_points,
)
from deepfepe.pose.losses import f_loss, pose_candidates, pose_loss, select_pose, virtual_correspondences
from tests.pose.np_reference import np_normalize as _np_normalize, np_sym_epipolar

K_KITTI = np.array([[241.0, 0.0, 207.5], [0.0, 241.0, 63.5], [0.0, 0.0, 1.0]])
W, H = 416, 128


# ----------------------------------------------------------------------------- synthetic data


def make_scene(rng: np.random.Generator, n: int, inlier_frac: float = 0.6, noise_px: float = 0.5):
    """KITTI-like pair: small rotation, ~1 m forward motion, points 3-30 m ahead, visible in both
    views; a random ``inlier_frac`` of the matches keep their (noisy) true position, the others get
    a uniformly random position in image 2 (gross outliers). Returns x1, x2 (n, 2), inlier (n,), R, t."""
    axis = rng.normal(size=3)
    R = Rotation.from_rotvec(axis / np.linalg.norm(axis) * np.deg2rad(rng.uniform(0.5, 3.0))).as_matrix()
    centre = np.array([rng.normal(0, 0.1), rng.normal(0, 0.05), 1.0]) * rng.uniform(0.7, 1.2)
    t = -R @ centre  # X2 = R X1 + t
    K_inv = np.linalg.inv(K_KITTI)
    u1, u2 = [], []
    while sum(len(a) for a in u1) < n:
        m = 4 * n
        uv = np.stack([rng.uniform(0, W, m), rng.uniform(0, H, m)], 1)
        X1 = (np.c_[uv, np.ones(m)] @ K_inv.T) * rng.uniform(3.0, 30.0, m)[:, None]
        X2 = X1 @ R.T + t
        h = X2 @ K_KITTI.T
        uv2 = h[:, :2] / h[:, 2:]
        ok = (X2[:, 2] > 1) & (uv2[:, 0] >= 0) & (uv2[:, 0] < W) & (uv2[:, 1] >= 0) & (uv2[:, 1] < H)
        u1.append(uv[ok])
        u2.append(uv2[ok])
    x1 = np.concatenate(u1)[:n] + rng.normal(0, noise_px, (n, 2))
    x2 = np.concatenate(u2)[:n] + rng.normal(0, noise_px, (n, 2))
    inlier = np.zeros(n, bool)
    inlier[rng.choice(n, int(round(inlier_frac * n)), replace=False)] = True
    k = int((~inlier).sum())
    x2[~inlier] = np.stack([rng.uniform(0, W, k), rng.uniform(0, H, k)], 1)
    return x1, x2, inlier, R, t


def make_batch(seed: int, batch: int, n: int, **kw) -> dict[str, torch.Tensor]:
    rng = np.random.default_rng(seed)
    scenes = [make_scene(rng, n, **kw) for _ in range(batch)]

    def stack(i, dtype=torch.float32):
        return torch.tensor(np.stack([s[i] for s in scenes]), dtype=dtype)

    K = torch.tensor(K_KITTI, dtype=torch.float32).expand(batch, 3, 3)
    return {
        "pts1": stack(0), "pts2": stack(1), "inlier": stack(2, torch.bool), "R": stack(3), "t": stack(4),
        "valid": torch.ones(batch, n, dtype=torch.bool), "K": K,
        "image_size": torch.tensor([[H, W]], dtype=torch.float32).expand(batch, 2),
    }


def np_normalize(x: np.ndarray) -> np.ndarray:
    return _np_normalize(x, W, H)


@pytest.fixture(scope="module")
def small_batch() -> dict[str, torch.Tensor]:
    b = make_batch(seed=3, batch=2, n=40)
    b["valid"][1, 30:] = False  # the second sample is padded
    return b


# ----------------------------------------------------------------------------- helpers / modules


def test_normalization_maps_image_to_unit_square():
    hw = torch.tensor([[H, W]])  # int tensor is accepted
    corners = torch.tensor([[[0.0, 0.0], [W, H], [W / 2, H / 2], [W, 0.0]]])
    np.testing.assert_allclose(normalize_points(corners, hw)[0].numpy(), [[-1, -1], [1, 1], [0, 0], [1, -1]], atol=1e-7)
    T = normalization_matrix(hw, torch.float64)[0].numpy()
    np.testing.assert_allclose(T, [[2 / W, 0, -1], [0, 2 / H, -1], [0, 0, 1]], rtol=1e-15)
    # x2n^T Fn x1n is proportional to x2^T F x1 for every pair (same T in both images).
    rng = np.random.default_rng(0)
    F = rng.normal(size=(3, 3))
    x1, x2 = rng.uniform(0, W, (20, 2)), rng.uniform(0, H, (20, 2))
    Fn = fundamental_to_normalized(torch.tensor(F)[None], hw, unit=False)[0].numpy()
    lhs = (np.c_[np_normalize(x2), np.ones(20)] @ Fn * np.c_[np_normalize(x1), np.ones(20)]).sum(1)
    rhs = (np.c_[x2, np.ones(20)] @ F * np.c_[x1, np.ones(20)]).sum(1)
    np.testing.assert_allclose(lhs, rhs, rtol=1e-10)
    Fu = fundamental_to_normalized(torch.tensor(F)[None, None].expand(1, 3, 3, 3), hw)
    assert Fu.shape == (1, 3, 3, 3)
    np.testing.assert_allclose(np.linalg.norm(Fu[0, 0].numpy()), 1.0, rtol=1e-12)


def _norm_pair(C: int) -> tuple[MaskedInstanceNorm1d, nn.InstanceNorm1d]:
    """Our masked norm and torch's InstanceNorm1d with the same (non-trivial) affine parameters."""
    ours = MaskedInstanceNorm1d(C)
    ref = nn.InstanceNorm1d(C, affine=True)
    with torch.no_grad():
        for m in (ours, ref):
            m.weight.copy_(torch.linspace(0.5, 2.0, C))
            m.bias.copy_(torch.linspace(-1.0, 1.0, C))
    return ours, ref


def test_masked_instance_norm_equals_torch_instance_norm_on_valid_points():
    torch.manual_seed(0)
    C, N = 6, 30
    ours, ref = _norm_pair(C)
    x = torch.randn(2, C, N) * 3 + 1
    full = torch.ones(2, 1, N, dtype=torch.bool)
    torch.testing.assert_close(ours(x, full), ref(x), atol=1e-5, rtol=1e-5)
    mask = full.clone()
    mask[0, 0, 20:] = False
    y = ours(x, mask)
    torch.testing.assert_close(y[:1, :, :20], ref(x[:1, :, :20]), atol=1e-5, rtol=1e-5)
    assert (y[0, :, 20:] == 0).all()


def test_packed_norm_equals_torch_instance_norm_per_sample():
    """The packed form: each sample's rows normalised on their own, as InstanceNorm1d on that
    sample alone; a one-point sample is its own mean (output: the bias) and an empty one is skipped."""
    torch.manual_seed(3)
    C = 5
    ours, ref = _norm_pair(C)
    counts = [7, 0, 1, 12]
    x = torch.randn(sum(counts), C) * 2 + 0.5
    y = ours.packed(x, counts)
    assert y.shape == x.shape
    torch.testing.assert_close(y[:7], ref(x[:7].T[None])[0].T, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(y[7], ours.bias.detach())
    torch.testing.assert_close(y[8:], ref(x[8:].T[None])[0].T, atol=1e-5, rtol=1e-5)


def test_packed_network_equals_padded_form_with_gradients():
    """forward (packed valid points) against forward_padded (masked norms over the padded batch):
    the same valid logits and the same parameter gradients, with NaN/inf padding interleaved."""
    torch.manual_seed(4)
    net = PointwiseWeightNet(6, [8, 16, 32, 16, 8])
    B, N = 3, 50
    x = torch.randn(B, 6, N)
    valid = torch.rand(B, N) > 0.3
    valid[2, :] = False
    valid[2, 5] = True  # a one-point sample
    x[~valid[:, None, :].expand_as(x)] = float("nan")
    x[0, :, ~valid[0]] = float("inf")
    g = torch.randn(B, N)

    def run(forward):
        net.zero_grad()
        out = forward(x, valid)
        torch.where(valid, out * g, torch.zeros_like(out)).sum().backward()
        grads = {k: p.grad.clone() for k, p in net.named_parameters() if p.grad is not None}
        return out.detach(), grads

    out, grads = run(net.forward)
    ref, ref_grads = run(net.forward_padded)
    assert torch.isfinite(out).all() and (out[~valid] == 0).all()
    torch.testing.assert_close(out[valid], ref[valid], atol=1e-5, rtol=1e-5)
    # The conv biases feed a norm, which subtracts them again: their gradient is 0 up to rounding.
    for k, v in ref_grads.items():
        if k.startswith("convs") and k.endswith("bias"):
            assert v.abs().max() < 1e-5 and grads[k].abs().max() < 1e-5
        else:
            torch.testing.assert_close(grads[k], v, atol=1e-5, rtol=1e-4)
    assert any(v.abs().max() > 1e-2 for k, v in grads.items() if k.startswith("norms"))


def test_widths_and_structure():
    def hidden(net):
        return [c.out_channels for c in net.convs]

    m = DeepF(width=1.0, iterations=5)
    assert hidden(m.net_init) == [64, 128, 1024, 512, 256] == hidden(m.net_iter)
    assert m.net_init.convs[0].in_channels == 4 and m.net_iter.convs[0].in_channels == 7
    assert all(c.kernel_size == (1,) for c in m.net_init.convs)
    assert hidden(DeepF(width=0.25).net_init) == [16, 32, 256, 128, 64]
    assert hidden(DeepF(width=0.01).net_init) == [8, 8, 10, 8, 8]
    one = DeepF(width=0.1, iterations=1)
    assert one.net_iter is None
    with pytest.raises(ValueError):
        DeepF(iterations=0)


# ----------------------------------------------------------------------------- forward pass


def test_output_shapes_weights_and_fundamental(small_batch):
    torch.manual_seed(0)
    b = small_batch
    model = DeepF(width=0.25, iterations=3)
    out = model(b["pts1"], b["pts2"], b["valid"], b["image_size"])
    F, w = out["F"], out["weights"]
    assert F.shape == (2, 3, 3, 3) and w.shape == (2, 3, 40)
    assert F.dtype == torch.float32 and w.dtype == torch.float32
    assert torch.isfinite(F).all() and torch.isfinite(w).all()
    assert (w[1, :, 30:] == 0).all(), "weights must be exactly 0 at padding"
    assert (w[b["valid"][:, None].expand_as(w)] > 0).all()
    torch.testing.assert_close(w.sum(-1), torch.ones(2, 3), atol=1e-6, rtol=0)
    torch.testing.assert_close(torch.linalg.matrix_norm(F), torch.ones(2, 3), atol=1e-5, rtol=0)
    sv = torch.linalg.svdvals(F.double())
    assert (sv[..., 2] < 1e-6 * sv[..., 0]).all(), "rank 2"
    # One model call for one sample of the batch gives the same as in the batch (no cross-talk).
    solo = model(b["pts1"][1:, :30], b["pts2"][1:, :30], b["valid"][1:, :30], b["image_size"][1:])
    torch.testing.assert_close(solo["F"][0], F[1], atol=1e-5, rtol=0)


def test_padding_invariance_with_garbage_coordinates(small_batch):
    torch.manual_seed(1)
    model = DeepF(width=0.25, iterations=3)
    b = small_batch
    p1, p2, v, hw = b["pts1"][:1], b["pts2"][:1], b["valid"][:1], b["image_size"][:1]
    ref = model(p1, p2, v, hw)
    pad = 25
    g1 = torch.tensor([[1e6, -1e6], [float("nan"), 3.0], [float("inf"), float("-inf")], [0.0, 0.0], [5e3, 7.0]])
    garbage1 = g1.repeat(pad // 5, 1)[None]
    garbage2 = garbage1.flip(1) * -3
    # Interleave the padding with the valid points (not only appended at the end).
    perm = torch.randperm(40 + pad)
    P1 = torch.cat([p1, garbage1], 1)[:, perm]
    P2 = torch.cat([p2, garbage2], 1)[:, perm]
    V = torch.cat([v, torch.zeros(1, pad, dtype=torch.bool)], 1)[:, perm]
    out = model(P1, P2, V, hw)
    torch.testing.assert_close(out["F"], ref["F"], atol=1e-5, rtol=0)
    inv = torch.argsort(perm)[:40]  # where the original valid points went
    torch.testing.assert_close(out["weights"][:, :, inv], ref["weights"], atol=1e-6, rtol=1e-4)
    assert (out["weights"][:, :, ~V[0]] == 0).all()


def test_permutation_equivariance(small_batch):
    torch.manual_seed(2)
    model = DeepF(width=0.25, iterations=2)
    b = small_batch
    ref = model(b["pts1"][:1], b["pts2"][:1], b["valid"][:1], b["image_size"][:1])
    perm = torch.randperm(40)
    out = model(b["pts1"][:1, perm], b["pts2"][:1, perm], b["valid"][:1, perm], b["image_size"][:1])
    torch.testing.assert_close(out["F"], ref["F"], atol=1e-5, rtol=0)
    torch.testing.assert_close(out["weights"], ref["weights"][:, :, perm], atol=1e-6, rtol=1e-4)


class _FixedLogits(nn.Module):
    """Stub for a weight network: returns given logits and records its inputs."""

    def __init__(self, logits: torch.Tensor) -> None:
        super().__init__()
        self.logits = logits
        self.inputs: list[torch.Tensor] = []

    def forward(self, x: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        self.inputs.append(x.detach().clone())
        return self.logits


def test_f_is_the_weighted_eight_point_of_the_weights_and_features_are_the_residuals(small_batch):
    b = small_batch
    B, N = 2, 40
    g = torch.Generator().manual_seed(0)
    w_init = torch.rand(B, N, generator=g) + 0.05
    w_iter = torch.rand(B, N, generator=g) + 0.05
    model = DeepF(width=0.1, iterations=3, residual_clamp=0.05)
    model.net_init = _FixedLogits(torch.log(w_init))
    model.net_iter = _FixedLogits(torch.log(w_iter))
    out = model(b["pts1"], b["pts2"], b["valid"], b["image_size"])
    valid = b["valid"]
    for d, w_raw in enumerate([w_init, w_iter, w_iter]):
        w = torch.where(valid, w_raw, torch.zeros_like(w_raw))
        w = w / w.sum(-1, keepdim=True)
        torch.testing.assert_close(out["weights"][:, d], w, atol=1e-6, rtol=1e-5)
        for i in range(B):  # solve on the valid points only: padding must not matter
            n = int(valid[i].sum())
            F_ref = weighted_eight_point(b["pts1"][i:i + 1, :n].double(), b["pts2"][i:i + 1, :n].double(), w[i:i + 1, :n].double())
            np.testing.assert_allclose(out["F"][i, d].numpy(), F_ref[0].numpy(), atol=1e-5)
    # Inputs: 4 normalised coordinates, then weight, clamped symmetric distance, algebraic residual.
    x_init = model.net_init.inputs[0]
    assert x_init.shape == (B, 4, N)
    assert len(model.net_iter.inputs) == 2
    for d, x in enumerate(model.net_iter.inputs):
        assert x.shape == (B, 7, N)
        for i in range(B):
            n = int(valid[i].sum())
            x1n = np_normalize(b["pts1"][i, :n].numpy().astype(np.float64))
            x2n = np_normalize(b["pts2"][i, :n].numpy().astype(np.float64))
            np.testing.assert_allclose(x[i, :4, :n].numpy().T, np.c_[x1n, x2n], atol=1e-6)
            w = out["weights"][i, d, :n].numpy()
            np.testing.assert_allclose(x[i, 4, :n].numpy(), w / w.max(), rtol=1e-6)  # relative weight, N-free
            T = np.array([[2 / W, 0, -1], [0, 2 / H, -1], [0, 0, 1]])
            Fn = np.linalg.inv(T).T @ out["F"][i, d].double().numpy() @ np.linalg.inv(T)
            Fn /= np.linalg.norm(Fn)
            sym = np.minimum(np_sym_epipolar(Fn, x1n, x2n), 0.05)
            alg = np.abs((np.c_[x2n, np.ones(n)] @ Fn * np.c_[x1n, np.ones(n)]).sum(1))
            np.testing.assert_allclose(x[i, 5, :n].numpy(), sym, rtol=1e-3, atol=1e-6)
            np.testing.assert_allclose(x[i, 6, :n].numpy(), alg, rtol=1e-3, atol=1e-7)
            assert (x[i, :, n:] == 0).all()
        assert (x[:, 5] < 0.05 + 1e-7).all() and (x[:, 5] == 0.05).any(), "the residual is clamped"


def test_gradients_reach_every_parameter_and_are_finite(small_batch):
    torch.manual_seed(0)
    b = small_batch
    model = DeepF(width=0.25, iterations=3)
    out = model(b["pts1"], b["pts2"], b["valid"], b["image_size"])
    v1, v2, vv = virtual_correspondences(b["K"], b["K"], b["R"], b["t"], b["image_size"])
    loss = f_loss(out["F"], v1, v2, vv, b["image_size"], clamp=1.0)
    loss.backward()
    for name, p in model.named_parameters():
        assert p.grad is not None, name
        assert torch.isfinite(p.grad).all(), name
    assert model.net_init.convs[0].weight.grad.abs().sum() > 0
    assert model.net_iter.convs[0].weight.grad.abs().sum() > 0


def test_deterministic_given_seed(small_batch):
    b = small_batch
    outs = []
    for _ in range(2):
        torch.manual_seed(123)
        model = DeepF(width=0.25, iterations=2)
        outs.append(model(b["pts1"], b["pts2"], b["valid"], b["image_size"]))
    assert torch.equal(outs[0]["F"], outs[1]["F"]) and torch.equal(outs[0]["weights"], outs[1]["weights"])


def test_input_validation(small_batch):
    b = small_batch
    model = DeepF(width=0.1, iterations=1)
    few = b["valid"].clone()
    few[0, 7:] = False
    with pytest.raises(ValueError, match="fewer than 8"):
        model(b["pts1"], b["pts2"], few, b["image_size"])
    with pytest.raises(ValueError):
        model(b["pts1"], b["pts2"][:, :10], b["valid"], b["image_size"])
    with pytest.raises(ValueError):
        model(b["pts1"], b["pts2"], b["valid"].float(), b["image_size"])


# ----------------------------------------------------------------------------- training


@pytest.fixture
def single_thread():
    """One intra-op thread for the training tests: the result of a few hundred chaotic optimiser
    steps then does not depend on the machine's core count, and small ops do not stall on thread
    hand-offs when the cores are busy (seen: 12 s with one thread vs minutes with two on a loaded
    2-core machine)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _pose_errors(F: torch.Tensor, batch: dict) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation / translation errors (deg) of the candidate closest to GT (a best case for F)."""
    Rc, tc = pose_candidates(F, batch["K"], batch["K"])
    R, t = select_pose(Rc, tc, batch["R"], batch["t"], "closest_to_gt")
    return rotation_error_deg(R, batch["R"]), translation_error_deg(t, batch["t"])


def test_learning_downweights_outliers_and_recovers_the_pose(single_thread):
    """60 % inliers (0.5 px noise) + 40 % gross outliers: after 300 Adam steps with the F-loss the
    network puts > 90 % of its weight on the inliers and its pose error is a small fraction of the
    plain eight-point's. (The clamp is 0.5 instead of the reference's 0.02: at a random
    initialisation with 40 % gross outliers every virtual point is beyond 0.02 and the clamped loss
    has no gradient.)"""
    torch.manual_seed(0)
    n, bs = 128, 8
    train = [make_batch(100 + i, bs, n) for i in range(16)]
    for tb in train:
        tb["virtual"] = virtual_correspondences(tb["K"], tb["K"], tb["R"], tb["t"], tb["image_size"])
    test = make_batch(999, 32, n)
    model = DeepF(width=0.25, iterations=2)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    for step in range(300):
        tb = train[step % len(train)]
        out = model(tb["pts1"], tb["pts2"], tb["valid"], tb["image_size"])
        loss = f_loss(out["F"], *tb["virtual"], tb["image_size"], clamp=0.5)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        out = model(test["pts1"], test["pts2"], test["valid"], test["image_size"])
    w = out["weights"][:, -1]
    inlier_mass = (w * test["inlier"]).sum(-1)
    assert inlier_mass.mean() > 0.9 and inlier_mass.min() > 0.8, inlier_mass
    # AUC of the final weights as an inlier score, per scene (rank statistic).
    aucs = []
    for i in range(32):
        s, y = w[i].numpy(), test["inlier"][i].numpy()
        pos, neg = s[y], s[~y]
        aucs.append((pos[:, None] > neg[None, :]).mean())
    assert np.median(aucs) > 0.9, aucs

    rot_net, tr_net = _pose_errors(out["F"][:, -1], test)
    rot_8pt, tr_8pt = _pose_errors(weighted_eight_point(test["pts1"], test["pts2"]), test)
    # Seen: medians 0.4-0.5 deg / 3-3.6 deg (net) vs 150 deg / 61 deg (plain eight-point).
    assert rot_net.median() < 1.5 and tr_net.median() < 10.0, (rot_net.median(), tr_net.median())
    assert rot_net.median() < 0.25 * rot_8pt.median(), (rot_net.median(), rot_8pt.median())
    assert tr_net.median() < 0.25 * tr_8pt.median(), (tr_net.median(), tr_8pt.median())


def test_pose_loss_training_from_a_bad_initialisation_stays_finite(single_thread):
    """Adam on DeepF with the pose-loss, starting from over-confident (peaky) weights, exercises
    near-degenerate weighted designs and essential matrices; no loss, F or gradient may be NaN/inf."""
    torch.manual_seed(0)
    data = [make_batch(500 + i, 4, 64) for i in range(4)]
    model = DeepF(width=0.125, iterations=2)
    with torch.no_grad():  # bad initialisation: logits 20x too large -> weights on few points
        for net in (model.net_init, model.net_iter):
            net.head.weight.mul_(20.0)
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for step in range(200):
        tb = data[step % len(data)]
        out = model(tb["pts1"], tb["pts2"], tb["valid"], tb["image_size"])
        assert torch.isfinite(out["F"]).all() and torch.isfinite(out["weights"]).all(), step
        rule = "cheirality" if step % 2 else "closest_to_gt"
        loss, stats = pose_loss(out["F"], tb["K"], tb["K"], tb["R"], tb["t"], c_r=1.0, c_t=1.0, rule=rule,
                                pts1=tb["pts1"], pts2=tb["pts2"], valid=tb["valid"])
        assert torch.isfinite(loss), step
        assert all(np.isfinite(v) for v in stats.values()), (step, stats)
        opt.zero_grad()
        loss.backward()
        for p in model.parameters():
            assert torch.isfinite(p.grad).all(), step
        opt.step()
        losses.append(float(loss.detach()))
    assert np.mean(losses[-20:]) < np.mean(losses[:20]), "the pose-loss should decrease"


def test_estimate_does_not_depend_on_the_number_of_matches(small_batch):
    """Every correspondence given twice: the instance-norm statistics, the relative weights fed to
    later passes and the weighted 8-point are all unchanged, so F must be too (a weight feature
    scaling like 1 / N_valid would break this, and with it generalisation across match counts)."""
    torch.manual_seed(0)
    b = small_batch
    model = DeepF(width=0.25, iterations=3).double().eval()
    with torch.no_grad():
        once = model(b["pts1"].double(), b["pts2"].double(), b["valid"], b["image_size"])
        twice = model(b["pts1"].double().repeat(1, 2, 1), b["pts2"].double().repeat(1, 2, 1), b["valid"].repeat(1, 2), b["image_size"])
    torch.testing.assert_close(twice["F"], once["F"], rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(twice["weights"][..., : b["pts1"].shape[1]] * 2, once["weights"], rtol=1e-6, atol=1e-9)
