"""Tests for deepfepe.features.losses: values against independent numpy/scipy references."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.ndimage
import torch
import torch.nn.functional as F

from deepfepe.features.losses import (
    cell_centres,
    descriptor_loss,
    detector_loss,
    detector_targets,
    keypoint_label_map,
    sample_negative_cells,
    superpoint_loss,
)


def gen(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def unit_desc(b: int, d: int, hc: int, wc: int, seed: int = 0) -> torch.Tensor:
    return F.normalize(torch.randn(b, d, hc, wc, generator=gen(seed)), dim=1)


def translation(tx: float, ty: float, b: int = 1) -> torch.Tensor:
    return torch.tensor([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]).expand(b, 3, 3).clone()


# ---------------------------------------------------------------- numpy references


def np_splat(kps: np.ndarray, h: int, w: int) -> np.ndarray:
    """Bilinear splat, one keypoint and one corner at a time, then clamp to [0, 1]."""
    m = np.zeros((h, w))
    for x, y in kps:
        x0, y0 = math.floor(x), math.floor(y)
        fx, fy = x - x0, y - y0
        for xx, yy, wt in ((x0, y0, (1 - fx) * (1 - fy)), (x0 + 1, y0, fx * (1 - fy)), (x0, y0 + 1, (1 - fx) * fy), (x0 + 1, y0 + 1, fx * fy)):
            if 0 <= xx < w and 0 <= yy < h:
                m[yy, xx] += wt
    return np.clip(m, 0, 1)


def np_targets(label: np.ndarray) -> np.ndarray:
    """(H, W) -> (65, Hc, Wc) with explicit loops; dustbin = max(0, 1 - mass), normalised."""
    h, w = label.shape
    t = np.zeros((65, h // 8, w // 8))
    for i in range(h // 8):
        for j in range(w // 8):
            for dy in range(8):
                for dx in range(8):
                    t[dy * 8 + dx, i, j] = label[8 * i + dy, 8 * j + dx]
            t[64, i, j] = max(0.0, 1.0 - t[:64, i, j].sum())
            t[:, i, j] /= t[:, i, j].sum()
    return t


def np_detector_loss(logits: np.ndarray, label: np.ndarray, valid: np.ndarray) -> float:
    """Mean cross-entropy over cells whose 64 pixels are all valid; inputs (B,65,Hc,Wc), (B,H,W), (B,H,W)."""
    total, count = 0.0, 0
    for b in range(logits.shape[0]):
        t = np_targets(label[b])
        for i in range(logits.shape[2]):
            for j in range(logits.shape[3]):
                if not valid[b, 8 * i : 8 * i + 8, 8 * j : 8 * j + 8].all():
                    continue
                z = logits[b, :, i, j]
                logp = z - z.max() - np.log(np.exp(z - z.max()).sum())
                total += -(t[:, i, j] * logp).sum()
                count += 1
    return total / count


def np_bilinear(desc: np.ndarray, x: float, y: float) -> np.ndarray:
    """desc (D, Hc, Wc) at pixel (x, y), nodes at cell centres 8j+3.5, normalised."""
    u, v = (x - 3.5) / 8, (y - 3.5) / 8
    _, hc, wc = desc.shape
    j0, i0 = min(int(np.floor(u)), wc - 2), min(int(np.floor(v)), hc - 2)
    a, c = u - j0, v - i0
    out = (1 - c) * ((1 - a) * desc[:, i0, j0] + a * desc[:, i0, j0 + 1]) + c * ((1 - a) * desc[:, i0 + 1, j0] + a * desc[:, i0 + 1, j0 + 1])
    return out / np.linalg.norm(out)


def np_descriptor_loss_all(desc_a, desc_b, Hm, valid_b, pos_margin, neg_margin, min_dist):
    """Every in-hull, valid positive and every cell farther than min_dist as a negative."""
    b_, _, hc, wc = desc_a.shape
    h, w = 8 * hc, 8 * wc
    pos, negs, correct = [], [], []
    for b in range(b_):
        for i in range(hc):
            for j in range(wc):
                p = Hm[b] @ np.array([8 * j + 3.5, 8 * i + 3.5, 1.0])
                x, y = p[0] / p[2], p[1] / p[2]
                if not (3.5 <= x <= w - 4.5 and 3.5 <= y <= h - 4.5):
                    continue
                if valid_b[b, int(round(y)), int(round(x))] <= 0.5:
                    continue
                da = desc_a[b, :, i, j]
                s_pos = da @ np_bilinear(desc_b[b], x, y)
                pos.append(s_pos)
                best = -np.inf
                for ii in range(hc):
                    for jj in range(wc):
                        if np.hypot(8 * jj + 3.5 - x, 8 * ii + 3.5 - y) > min_dist:
                            s = da @ desc_b[b, :, ii, jj]
                            negs.append(s)
                            best = max(best, s)
                correct.append(s_pos > best)
    pos_term = np.maximum(0, pos_margin - np.array(pos)).mean()
    hinge = np.maximum(0, np.array(negs) - neg_margin)
    neg_term = hinge.sum() / ((hinge > 0).sum() + 1)
    return pos_term + neg_term, len(pos), pos_term, neg_term, float(np.mean(correct))


# ---------------------------------------------------------------- keypoint_label_map


def test_label_map_subpixel_split_without_blur():
    m = keypoint_label_map([torch.tensor([[10.25, 5.0]]), torch.tensor([[2.25, 7.5]])], 16, 16, sigma=0.0)
    expected = np.zeros((2, 1, 16, 16))
    expected[0, 0, 5, 10], expected[0, 0, 5, 11] = 0.75, 0.25
    expected[1, 0, 7, 2], expected[1, 0, 7, 3], expected[1, 0, 8, 2], expected[1, 0, 8, 3] = 0.375, 0.125, 0.375, 0.125
    np.testing.assert_allclose(m.numpy(), expected, atol=1e-7)


def test_label_map_pixel_centre_is_exactly_one_and_clamped():
    kps = torch.tensor([[3.0, 4.0], [9.0, 1.0], [9.0, 1.0], [-0.5, 2.0], [100.0, 3.0]])
    m = keypoint_label_map([kps], 8, 16, sigma=0.0)[0, 0]
    assert m[4, 3].item() == 1.0  # exact
    assert m[1, 9].item() == 1.0  # two coincident keypoints saturate at 1
    assert m[2, 0].item() == 0.5  # the half falling left of the image is dropped
    assert m.sum().item() == 2.5  # the keypoint at x=100 contributes nothing
    assert keypoint_label_map([torch.zeros(0, 2)], 8, 8, sigma=1.0).abs().sum() == 0


@pytest.mark.parametrize("sigma", [0.2, 0.7, 1.5])
def test_label_map_blur_matches_scipy(sigma):
    rng = np.random.default_rng(1)
    h, w = 24, 32
    kps = [rng.uniform(-1, [w, h], size=(n, 2)) for n in (7, 12)]
    kps[1][:3] = np.round(kps[1][:3])  # some exactly on pixel centres
    kps[1][3] = kps[1][4]  # and a coincident pair
    m = keypoint_label_map([torch.from_numpy(k) for k in kps], h, w, sigma=sigma)
    for b, k in enumerate(kps):
        ref = scipy.ndimage.gaussian_filter(np_splat(k, h, w), sigma, mode="constant", cval=0.0, truncate=4.0)
        np.testing.assert_allclose(m[b, 0].numpy(), ref, atol=1e-6)
    assert m.min() >= 0 and m.max() <= 1


# ---------------------------------------------------------------- detector_targets


def test_detector_targets_empty_one_hot_and_normalised():
    kps = torch.tensor([[8 * 1 + 5.0, 8 * 0 + 2.0], [8 * 2 + 7.25, 8 * 1 + 0.0]])  # cell (0,1) pixel (2,5); split over cells (1,2)/(1,3)
    t = detector_targets(keypoint_label_map([kps], 16, 32, sigma=0.0))
    assert t.shape == (1, 65, 2, 4)
    torch.testing.assert_close(t.sum(dim=1), torch.ones(1, 2, 4))
    pure_dustbin = torch.zeros(65)
    pure_dustbin[64] = 1
    for i, j in [(0, 0), (0, 2), (0, 3), (1, 0), (1, 1)]:
        assert torch.equal(t[0, :, i, j], pure_dustbin)
    one_hot = torch.zeros(65)
    one_hot[2 * 8 + 5] = 1
    assert torch.equal(t[0, :, 0, 1], one_hot)
    # a keypoint split 0.75 / 0.25 over a cell border keeps those fractions as keypoint probability
    assert t[0, 0 * 8 + 7, 1, 2].item() == 0.75 and t[0, 64, 1, 2].item() == 0.25
    assert t[0, 0 * 8 + 0, 1, 3].item() == 0.25 and t[0, 64, 1, 3].item() == 0.75


def test_detector_targets_channel_layout_matches_loops():
    rng = np.random.default_rng(2)
    label = rng.uniform(size=(2, 16, 24))
    label[0, :8, :8] = 0  # an empty cell
    label[1, 8:, 8:16] *= 0.01  # a cell with mass < 1 -> non-zero dustbin
    t = detector_targets(torch.from_numpy(label).float().unsqueeze(1)).numpy()
    for b in range(2):
        np.testing.assert_allclose(t[b], np_targets(label[b]), atol=1e-6)


# ---------------------------------------------------------------- detector_loss


def _random_detector_case(seed: int):
    rng = np.random.default_rng(seed)
    b, hc, wc = 2, 3, 4
    kps = [torch.from_numpy(rng.uniform(0, [8 * wc, 8 * hc], size=(n, 2))) for n in (6, 9)]
    label = keypoint_label_map(kps, 8 * hc, 8 * wc, sigma=0.6)
    logits = torch.from_numpy(rng.normal(size=(b, 65, hc, wc)) * 2).float()
    valid = np.ones((b, 8 * hc, 8 * wc), bool)
    valid[0, :, 20:] = False  # cells with j >= 2 of image 0 partly/fully invalid
    valid[1, 13, 5] = False  # one pixel invalidates cell (1, 0) of image 1
    return logits, label, valid


def test_detector_loss_matches_numpy_cross_entropy():
    logits, label, valid = _random_detector_case(3)
    got = detector_loss(logits, label, torch.from_numpy(valid).unsqueeze(1))
    ref = np_detector_loss(logits.double().numpy(), label[:, 0].double().numpy(), valid)
    assert got.item() == pytest.approx(ref, rel=1e-5)
    ref_all = np_detector_loss(logits.double().numpy(), label[:, 0].double().numpy(), np.ones_like(valid))
    assert detector_loss(logits, label, None).item() == pytest.approx(ref_all, rel=1e-5)


def test_detector_loss_any_rule_counts_partly_valid_cells():
    logits, label, valid = _random_detector_case(7)
    any_valid = valid.copy()
    for b in range(2):  # numpy reference of the "any" rule: a cell counts if one pixel is valid
        for i in range(3):
            for j in range(4):
                any_valid[b, 8 * i : 8 * i + 8, 8 * j : 8 * j + 8] = valid[b, 8 * i : 8 * i + 8, 8 * j : 8 * j + 8].any()
    got = detector_loss(logits, label, torch.from_numpy(valid).unsqueeze(1), cell_rule="any")
    ref = np_detector_loss(logits.double().numpy(), label[:, 0].double().numpy(), any_valid)
    assert got.item() == pytest.approx(ref, rel=1e-5)
    assert got.item() != pytest.approx(detector_loss(logits, label, torch.from_numpy(valid).unsqueeze(1)).item(), rel=1e-4)


def test_detector_loss_ignores_invalid_cells():
    logits, label, valid = _random_detector_case(4)
    v = torch.from_numpy(valid).unsqueeze(1)
    base = detector_loss(logits, label, v)
    changed = logits.clone()
    changed[0, :, :, 2:] = torch.randn(65, 3, 2, generator=gen(5)) * 50
    changed[1, :, 1, 0] = float("inf")  # even a non-finite logit in an ignored cell
    changed.requires_grad_(True)
    loss = detector_loss(changed, label, v)
    assert loss.item() == base.item()
    loss.backward()
    assert torch.isfinite(changed.grad).all()
    assert changed.grad[0, :, :, 2:].abs().sum() == 0 and changed.grad[1, :, 1, 0].abs().sum() == 0
    # no valid cell at all: 0, not NaN
    assert detector_loss(logits, label, torch.zeros_like(v)).item() == 0.0


def test_detector_loss_lowest_at_log_targets():
    logits, label, valid = _random_detector_case(6)
    v = torch.from_numpy(valid).unsqueeze(1)
    t = detector_targets(label)
    at_targets = detector_loss(torch.log(t.clamp_min(1e-30)), label, v)
    # at the optimum the cross-entropy is the targets' entropy
    m = torch.ones(2, 3, 4, dtype=torch.bool)
    m[0, :, 2:] = False
    m[1, 1, 0] = False
    entropy = -(t * torch.log(t.clamp_min(1e-30))).sum(dim=1)[m].mean()
    assert at_targets.item() == pytest.approx(entropy.item(), abs=1e-5)
    for seed in range(5):
        rnd = torch.randn(2, 65, 3, 4, generator=gen(seed)) * 3
        assert at_targets < detector_loss(rnd, label, v)
        assert at_targets < detector_loss(torch.log(t.clamp_min(1e-30)) + 0.3 * rnd, label, v)


# ---------------------------------------------------------------- descriptor helpers


def test_sample_negative_cells_respects_exclusion_radius():
    hc, wc = 6, 9
    pts = torch.tensor([[8 * 4 + 3.5, 8 * 2 + 3.5], [20.0, 11.0], [3.5, 3.5]])
    idx, ok = sample_negative_cells(pts, hc, wc, n_neg=30, min_dist=8.0, generator=gen(9))
    assert idx.shape == (3, 30) and ok.all()
    centres = cell_centres(hc, wc)
    for p in range(3):
        assert len(set(idx[p].tolist())) == 30  # without replacement
        d = (centres[idx[p]] - pts[p]).norm(dim=1)
        assert (d > 8.0).all()
    # the true cell and its 4-neighbours (exactly 8 px away) are never drawn
    assert not set(idx[0].tolist()) & {2 * 9 + 4, 1 * 9 + 4, 3 * 9 + 4, 2 * 9 + 3, 2 * 9 + 5}
    # more requested than eligible: exactly the eligible set, the rest masked out
    idx, ok = sample_negative_cells(pts[:1], 2, 3, n_neg=100, min_dist=8.0, generator=gen(10))
    c = cell_centres(2, 3)
    eligible = set(((c - pts[:1]).norm(dim=1) > 8).nonzero().squeeze(1).tolist())
    assert idx.shape == (1, 6) and set(idx[0][ok[0]].tolist()) == eligible


# ---------------------------------------------------------------- descriptor_loss


def test_descriptor_loss_identity_matches_perfectly():
    d = unit_desc(2, 128, 6, 8, seed=11)
    loss, st = descriptor_loss(d, d.clone(), translation(0, 0, 2), None, gen(12))
    assert st["n_pos"] == 2 * 6 * 8
    assert st["pos_term"] < 1e-6 and st["accuracy"] == 1.0
    assert loss.item() == pytest.approx(st["pos_term"] + st["neg_term"], abs=1e-6)


def test_descriptor_loss_shuffled_is_chance():
    d = unit_desc(2, 64, 12, 16, seed=13)
    perm = torch.randperm(12 * 16, generator=gen(14))
    shuffled = d.flatten(2)[:, :, perm].view_as(d)
    _, st = descriptor_loss(d, shuffled, translation(0, 0, 2), None, gen(15), n_neg=100)
    assert st["n_pos"] == 2 * 12 * 16
    assert st["accuracy"] < 0.05  # chance is 1 / (n_neg + 1)
    assert st["pos_term"] > 0.8


def test_descriptor_loss_integer_translation_bookkeeping():
    b, hc, wc = 2, 6, 8
    d = unit_desc(b, 32, hc, wc, seed=16)
    # B is A moved by +2 cells in x, +1 cell in y: x_B = x_A + 16, y_B = y_A + 8
    db = torch.roll(d, shifts=(1, 2), dims=(2, 3))
    loss, st = descriptor_loss(d, db, translation(16, 8, b), None, gen(17))
    assert st["n_pos"] == b * (hc - 1) * (wc - 2)  # the others leave the image
    assert st["pos_term"] < 1e-6 and st["accuracy"] == 1.0
    # the opposite direction pairs the wrong cells
    _, wrong = descriptor_loss(d, db, translation(-16, -8, b), None, gen(17))
    assert wrong["accuracy"] < 0.2 and wrong["pos_term"] > 0.5


def test_descriptor_loss_matches_numpy_with_all_pairs():
    """Small grid, n_pos and n_neg above the cell count: the sampling is exhaustive and deterministic."""
    b, hc, wc = 2, 4, 5
    d_a = unit_desc(b, 8, hc, wc, seed=18)
    d_b = F.normalize(d_a + 0.7 * torch.randn(b, 8, hc, wc, generator=gen(19)), dim=1)
    c = torch.tensor([20.0, 16.0])
    Hs = []
    for ang, s, persp in ((0.08, 1.05, 1e-3), (-0.05, 0.95, -8e-4)):
        R = torch.tensor([[s * math.cos(ang), -s * math.sin(ang), 0.0], [s * math.sin(ang), s * math.cos(ang), 0.0], [persp, 0.0, 1.0]])
        Hs.append(translation(*(c + 1.3)) @ R @ translation(*(-c)))
    H = torch.cat(Hs)
    valid_b = torch.ones(b, 1, 8 * hc, 8 * wc)
    valid_b[1, :, :, 30:] = 0
    ref = np_descriptor_loss_all(d_a.double().numpy(), d_b.double().numpy(), H.double().numpy(), valid_b[:, 0].numpy(), 1.0, 0.2, 8.0)
    for seed in (20, 21):
        loss, st = descriptor_loss(d_a, d_b, H, valid_b, gen(seed), n_pos=600, n_neg=100)
        assert loss.item() == pytest.approx(ref[0], rel=1e-5)
        assert (st["n_pos"], st["pos_term"], st["neg_term"], st["accuracy"]) == pytest.approx(ref[1:], rel=1e-5)
    assert 10 < ref[1] < 2 * hc * wc  # some positives were dropped, some kept


def test_descriptor_loss_caps_positives_per_image():
    d = unit_desc(2, 16, 12, 16, seed=22)
    _, st = descriptor_loss(d, d, translation(0, 0, 2), None, gen(23), n_pos=50, n_neg=10)
    assert st["n_pos"] == 100


def test_descriptor_loss_is_differentiable():
    a = torch.randn(2, 8, 6, 8, generator=gen(24), requires_grad=True)
    b = torch.randn(2, 8, 6, 8, generator=gen(25), requires_grad=True)
    H = translation(3.3, -2.1, 2)
    H[1, 0, 1] = 0.05
    loss, st = descriptor_loss(F.normalize(a, dim=1), F.normalize(b, dim=1), H, None, gen(26))
    loss.backward()
    for g in (a.grad, b.grad):
        assert torch.isfinite(g).all() and g.abs().sum() > 0
    assert st["pos_term"] > 0 and st["neg_term"] > 0


def test_descriptor_loss_no_positive_is_zero_not_nan():
    a = unit_desc(2, 8, 4, 4, seed=27).requires_grad_(True)
    for H in (translation(1e4, 0, 2), torch.zeros(2, 3, 3)):
        loss, st = descriptor_loss(a, a, H, None, gen(28))
        assert st["n_pos"] == 0 and loss.item() == 0.0 and torch.isfinite(loss)
        loss.backward()
        assert torch.isfinite(a.grad).all()
    # all of B invalid
    loss, st = descriptor_loss(a, a, translation(0, 0, 2), torch.zeros(2, 1, 32, 32), gen(29))
    assert st["n_pos"] == 0 and loss.item() == 0.0


def test_descriptor_loss_sign_of_homography_is_irrelevant():
    d = unit_desc(1, 16, 6, 8, seed=30)
    H = translation(2.5, 1.0)
    H[0, 2, 0] = 1e-3
    l1, s1 = descriptor_loss(d, d, H, None, gen(31))
    l2, s2 = descriptor_loss(d, d, -3.0 * H, None, gen(31))
    assert s1["n_pos"] == s2["n_pos"] > 0
    assert l1.item() == pytest.approx(l2.item(), abs=1e-6)


# ---------------------------------------------------------------- superpoint_loss


def test_superpoint_loss_is_exact_sum():
    logits_a, label_a, valid = _random_detector_case(32)
    logits_b, label_b, _ = _random_detector_case(33)
    valid_a = torch.ones_like(label_a)
    valid_b = torch.from_numpy(valid).unsqueeze(1).float()
    out_a = {"logits": logits_a, "desc_coarse": unit_desc(2, 16, 3, 4, seed=34)}
    out_b = {"logits": logits_b, "desc_coarse": unit_desc(2, 16, 3, 4, seed=35)}
    H = translation(1.5, 0.5, 2)
    lam = 0.37
    total, parts = superpoint_loss(out_a, out_b, label_a, label_b, valid_a, valid_b, H, gen(36), lambda_desc=lam, n_neg=5)
    assert torch.equal(total, parts["det"] + parts["det_warp"] + lam * parts["desc"])
    assert torch.equal(parts["det"], detector_loss(logits_a, label_a, valid_a))
    assert torch.equal(parts["det_warp"], detector_loss(logits_b, label_b, valid_b))
    desc, st = descriptor_loss(out_a["desc_coarse"], out_b["desc_coarse"], H, valid_b, gen(36), n_neg=5)
    assert torch.equal(parts["desc"], desc) and parts["n_pos"] == st["n_pos"] > 0
    assert parts["desc"] > 0
