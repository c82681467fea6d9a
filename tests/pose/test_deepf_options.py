"""DeepF's options beyond the reference (deepfepe.pose.deepf): the match-score input, log residual
features and detached passes; and the inlier loss (deepfepe.pose.losses).

References: numpy / OpenCV epipolar distances computed here, autograd's own graph.
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from deepfepe.pose.deepf import LOG_EPS, DeepF
from deepfepe.pose.losses import f_loss, inlier_labels, inlier_loss, virtual_correspondences
from tests.pose.np_reference import np_normalize, np_sym_epipolar
from tests.test_deepf import H, K_KITTI, W, _FixedLogits, make_batch


@pytest.fixture(scope="module")
def batch() -> dict[str, torch.Tensor]:
    b = make_batch(seed=11, batch=2, n=48)
    b["valid"][1, 40:] = False
    b["score"] = torch.rand(2, 48, generator=torch.Generator().manual_seed(0))
    return b


def _run(model: DeepF, b: dict, score: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
    return model(b["pts1"], b["pts2"], b["valid"], b["image_size"], score=b["score"] if score is None else score)


def test_score_input_is_a_fifth_channel_of_every_pass(batch):
    model = DeepF(width=0.1, iterations=3, score_input=True)
    assert model.net_init.convs[0].in_channels == 5 and model.net_iter.convs[0].in_channels == 8
    model.net_init = _FixedLogits(torch.zeros(2, 48))
    model.net_iter = _FixedLogits(torch.zeros(2, 48))
    _run(model, batch)
    for x in [model.net_init.inputs[0], *model.net_iter.inputs]:
        v = batch["valid"]
        torch.testing.assert_close(x[:, 4][v], batch["score"][v])
        assert (x[:, :, ~v[1]][1] == 0).all(), "padding rows stay zero"


def test_score_changes_the_estimate_and_is_required(batch):
    torch.manual_seed(0)
    model = DeepF(width=0.25, iterations=2, score_input=True)
    a = _run(model, batch)["F"]
    b = _run(model, batch, score=batch["score"].flip(-1))["F"]
    assert (a - b).abs().max() > 1e-4, "the network must see the score"
    with pytest.raises(ValueError, match="score"):
        model(batch["pts1"], batch["pts2"], batch["valid"], batch["image_size"])
    # A model without score_input ignores it entirely.
    torch.manual_seed(0)
    plain = DeepF(width=0.25, iterations=2)
    torch.testing.assert_close(_run(plain, batch)["F"], plain(batch["pts1"], batch["pts2"], batch["valid"], batch["image_size"])["F"])


def test_log_residual_features_are_the_log_of_the_clamped_residuals(batch):
    b = batch
    model = DeepF(width=0.1, iterations=2, residual_clamp=0.05, residual_features="log")
    model.net_init = _FixedLogits(torch.log(torch.rand(2, 48, generator=torch.Generator().manual_seed(1)) + 0.1))
    model.net_iter = _FixedLogits(torch.zeros(2, 48))
    out = model(b["pts1"], b["pts2"], b["valid"], b["image_size"])
    x = model.net_iter.inputs[0]
    T = np.array([[2 / W, 0, -1], [0, 2 / H, -1], [0, 0, 1]])
    for i in range(2):
        n = int(b["valid"][i].sum())
        x1n = np_normalize(b["pts1"][i, :n].numpy().astype(np.float64), W, H)
        x2n = np_normalize(b["pts2"][i, :n].numpy().astype(np.float64), W, H)
        Fn = np.linalg.inv(T).T @ out["F"][i, 0].double().numpy() @ np.linalg.inv(T)
        Fn /= np.linalg.norm(Fn)
        sym = np.minimum(np_sym_epipolar(Fn, x1n, x2n), 0.05)
        alg = np.minimum(np.abs((np.c_[x2n, np.ones(n)] @ Fn * np.c_[x1n, np.ones(n)]).sum(1)), 0.05)
        # Compared back in residual units: float32 F puts ~1e-6 on a residual, which the log
        # magnifies near the LOG_EPS floor (a 1e-4 inlier residual).
        feats = x[i, 5:7, :n].double().numpy()
        assert np.all(feats <= np.log(0.05 + LOG_EPS) + 1e-6), "clamped before the log"
        np.testing.assert_allclose(np.exp(feats[0]), sym + LOG_EPS, rtol=1e-3, atol=2e-6)
        np.testing.assert_allclose(np.exp(feats[1]), alg + LOG_EPS, rtol=1e-3, atol=2e-6)
        assert (x[i, :, n:] == 0).all()
    with pytest.raises(ValueError, match="residual_features"):
        DeepF(residual_features="linear")


def test_detached_passes_give_the_same_estimates_but_no_gradient_through_earlier_solves(batch):
    torch.manual_seed(3)
    chained = DeepF(width=0.25, iterations=3, score_input=True, residual_features="log")
    detached = DeepF(width=0.25, iterations=3, score_input=True, residual_features="log", detach_passes=True)
    detached.load_state_dict(chained.state_dict())
    a, b = _run(chained, batch), _run(detached, batch)
    torch.testing.assert_close(a["F"], b["F"])
    torch.testing.assert_close(a["weights"], b["weights"])
    v = virtual_correspondences(batch["K"], batch["K"], batch["R"], batch["t"], batch["image_size"])
    for model, out, reaches in ((chained, a, True), (detached, b, False)):
        model.zero_grad()
        f_loss(out["F"][:, -1], *v, batch["image_size"], clamp=1.0).backward()  # the last pass only
        g = model.net_init.convs[0].weight.grad
        assert (g is not None and g.abs().sum() > 0) == reaches, "pass 1 gets a gradient from the last pass only when chained"
        assert model.net_iter.convs[0].weight.grad.abs().sum() > 0


def test_inlier_labels_match_opencv_epipolar_lines(batch):
    b = batch
    K = torch.tensor(K_KITTI).expand(2, 3, 3)
    labels = inlier_labels(b["pts1"], b["pts2"], b["valid"], K, K, b["R"].double(), b["t"].double(), 1.0)
    for i in range(2):
        R, t = b["R"][i].double().numpy(), b["t"][i].double().numpy()
        tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
        F = np.linalg.inv(K_KITTI).T @ tx @ R @ np.linalg.inv(K_KITTI)
        p1, p2 = b["pts1"][i].double().numpy(), b["pts2"][i].double().numpy()
        l2 = cv2.computeCorrespondEpilines(p1.reshape(-1, 1, 2), 1, F).reshape(-1, 3)  # lines in image 2, unit normals
        l1 = cv2.computeCorrespondEpilines(p2.reshape(-1, 1, 2), 2, F).reshape(-1, 3)
        d = np.abs((np.c_[p2, np.ones(len(p2))] * l2).sum(1)) + np.abs((np.c_[p1, np.ones(len(p1))] * l1).sum(1))
        expect = (d < 1.0) & b["valid"][i].numpy()
        np.testing.assert_array_equal(labels[i].numpy(), expect)
    # The synthetic scenes have 60 % noisy inliers: most of them, and few outliers, are labelled.
    frac_in = labels[b["inlier"] & b["valid"]].float().mean()
    frac_out = labels[~b["inlier"] & b["valid"]].float().mean()
    assert frac_in > 0.5 and frac_out < 0.1, (frac_in, frac_out)


def test_inlier_loss_is_the_masked_binary_cross_entropy():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(2, 3, 10, generator=g, requires_grad=True)
    labels = torch.rand(2, 10, generator=g) > 0.5
    valid = torch.ones(2, 10, dtype=torch.bool)
    valid[1, 6:] = False
    padded = logits.detach().clone()
    padded[1, :, 6:] = float("nan")  # padding logits may be anything
    loss = inlier_loss(logits, labels, valid)
    p = torch.sigmoid(logits.detach())
    y = labels[:, None].expand_as(p).float()
    ref = -(y * torch.log(p) + (1 - y) * torch.log(1 - p))
    m = valid[:, None].expand_as(p)
    torch.testing.assert_close(loss, ref[m].mean())
    assert torch.isfinite(inlier_loss(padded, labels, valid))
    loss.backward()
    assert (logits.grad[1, :, 6:] == 0).all() and logits.grad[0].abs().sum() > 0
    # Confident and right costs less than confident and wrong.
    good = inlier_loss(torch.where(labels, 5.0, -5.0)[:, None].expand(2, 3, 10), labels, valid)
    bad = inlier_loss(torch.where(labels, -5.0, 5.0)[:, None].expand(2, 3, 10), labels, valid)
    assert good < 0.01 < 4.0 < bad


def test_f_loss_costs_more_for_a_rotated_translation(batch):
    """The F-loss of the lattice virtual matches is 0 for the true F and grows when the translation
    direction is turned by 15 degrees (it supervises translation, not only rotation)."""
    from scipy.spatial.transform import Rotation

    from deepfepe.geometry import fundamental_from_pose

    b = batch
    K = b["K"].double()
    R, t = b["R"].double(), b["t"].double()
    v = virtual_correspondences(K, K, R, t, b["image_size"])
    axis = torch.linalg.cross(t, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64).expand_as(t))
    turn = torch.tensor(np.stack([Rotation.from_rotvec(np.deg2rad(15.0) * a / np.linalg.norm(a)).as_matrix() for a in axis.numpy()]))
    F_true = fundamental_from_pose(R, t, K, K)
    F_turned = fundamental_from_pose(R, (turn @ t[..., None])[..., 0], K, K)
    for coords, clamp in (("normalized", 0.02), ("pixel", 10.0)):
        l_true = f_loss(F_true, *v, b["image_size"], clamp=clamp, coords=coords)
        l_turned = f_loss(F_turned, *v, b["image_size"], clamp=clamp, coords=coords)
        assert float(l_true) < 1e-9 and float(l_turned) > 1e3 * max(float(l_true), 1e-12), (coords, l_true, l_turned)


def test_length_sorted_chunks_give_the_one_batch_estimates():
    """Inference in length-sorted chunks (each trimmed to its longest pair) returns, for every
    pair, the F of one forward pass over the whole padded batch; the chunks cover every pair once."""
    from deepfepe.pose.deepf import length_chunks
    from deepfepe.train.deepf import PairSet, predict_fundamentals

    b = make_batch(seed=5, batch=12, n=64)
    n_valid = np.array([64, 12, 40, 9, 64, 30, 20, 55, 16, 64, 33, 8])
    for i, n in enumerate(n_valid):
        b["valid"][i, n:] = False
    b["score"] = torch.rand(12, 64, generator=torch.Generator().manual_seed(1))
    chunks = length_chunks(n_valid, size=5)
    assert [len(c) for c in chunks] == [5, 5, 2]
    np.testing.assert_array_equal(np.sort(np.concatenate(chunks)), np.arange(12))
    assert all(n_valid[c].max() <= n_valid[d].min() for c, d in zip(chunks, chunks[1:]))  # by increasing length
    torch.manual_seed(0)
    model = DeepF(width=0.25, iterations=3, score_input=True, residual_features="log", detach_passes=True).eval()
    with torch.no_grad():
        whole = model(b["pts1"], b["pts2"], b["valid"], b["image_size"], score=b["score"])["F"][:, -1].double().numpy()
    K = b["K"].double()
    pairs = PairSet(b["pts1"], b["pts2"], b["score"], b["valid"], K, K, b["R"].double(), b["t"].double(), b["image_size"])
    chunked = predict_fundamentals(model, pairs, torch.device("cpu"))
    unit = lambda F: F / np.linalg.norm(F, axis=(1, 2), keepdims=True) * np.sign(F[:, 2:3, 2:3])  # noqa: E731
    np.testing.assert_allclose(unit(chunked), unit(whole), atol=1e-4)
