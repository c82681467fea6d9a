"""Tests for deepfepe.features.matching: mutual NN matching and the SuperPoint extractor."""
from __future__ import annotations

from functools import lru_cache

import numpy as np
import pytest
import skimage.data
import torch

from deepfepe.features.matching import SuperPointExtractor, mutual_nn_match, shift_averaged_heatmap
from deepfepe.features.sift import Keypoints, Matches, fixed_size
from deepfepe.features.superpoint import SuperPoint, heatmap_from_logits


def mutual_nn_reference(d1: np.ndarray, d2: np.ndarray, max_distance: float) -> list[tuple[int, int, float]]:
    """Brute force: full distance matrix, argmin both ways, cross-check, distance bound."""
    dist = np.sqrt(np.maximum(((d1[:, None, :] - d2[None, :, :]) ** 2).sum(-1), 0.0))
    j_of_i = dist.argmin(axis=1)
    i_of_j = dist.argmin(axis=0)
    return [(i, int(j), float(dist[i, j])) for i, j in enumerate(j_of_i) if i_of_j[j] == i and dist[i, j] < max_distance]


def unit(rng: np.random.Generator, k: int, d: int) -> np.ndarray:
    x = rng.standard_normal((k, d))
    return x / np.linalg.norm(x, axis=1, keepdims=True)


@pytest.mark.parametrize("max_distance", [2.0, 1.2, 0.8])
@pytest.mark.parametrize("seed", [0, 1])
def test_mutual_nn_matches_bruteforce(max_distance: float, seed: int) -> None:
    rng = np.random.default_rng(seed)
    d2 = unit(rng, 70, 16)
    # desc1: noisy copies of half of desc2 (true matches) plus unrelated descriptors.
    noisy = d2[:35] + 0.3 * rng.standard_normal((35, 16))
    d1 = np.concatenate([noisy / np.linalg.norm(noisy, axis=1, keepdims=True), unit(rng, 25, 16)])
    ref = mutual_nn_reference(d1, d2, max_distance)
    i1, i2, dist = mutual_nn_match(torch.from_numpy(d1), torch.from_numpy(d2), max_distance)
    assert list(zip(i1.tolist(), i2.tolist())) == [(i, j) for i, j, _ in ref]
    np.testing.assert_allclose(dist.numpy(), [d for _, _, d in ref], atol=1e-9)
    if max_distance == 2.0:
        assert len(ref) >= 30  # the threshold-free case has matches to compare
    if max_distance == 0.8:
        assert 0 < len(ref) < len(mutual_nn_reference(d1, d2, 2.0))  # the bound removes some


def test_mutual_nn_default_threshold_and_empty() -> None:
    rng = np.random.default_rng(4)
    d1, d2 = unit(rng, 40, 8), unit(rng, 50, 8)
    i1, i2, _ = mutual_nn_match(torch.from_numpy(d1), torch.from_numpy(d2))
    assert list(zip(i1.tolist(), i2.tolist())) == [(i, j) for i, j, _ in mutual_nn_reference(d1, d2, 1.0)]
    i1, i2, dist = mutual_nn_match(torch.zeros(0, 8), torch.from_numpy(d2).float())
    assert len(i1) == len(i2) == len(dist) == 0


@lru_cache(maxsize=None)
def astronaut() -> np.ndarray:
    return skimage.data.astronaut()  # (512, 512, 3) uint8 RGB


PARAMS = {"nms_radius": 4, "threshold": 0.0, "border": 4, "top_k": 300, "max_distance": 1.0, "device": "cpu"}


@pytest.mark.parametrize("softargmax", [False, True])
@pytest.mark.parametrize("grey", [False, True])
def test_extractor_end_to_end_odd_size(softargmax: bool, grey: bool) -> None:
    torch.manual_seed(0)
    extractor = SuperPointExtractor(SuperPoint(width=0.25, descriptor_dim=64), {**PARAMS, "softargmax": softargmax})
    image = astronaut()[100:197, 150:301]  # (97, 151, 3): neither side divisible by 8
    if grey:
        image = np.ascontiguousarray(image.mean(axis=2).astype(np.uint8))
    h, w = image.shape[:2]
    kp = extractor.detect(image)
    assert isinstance(kp, Keypoints)
    assert kp.xy.dtype == np.float32 and kp.desc.dtype == np.float32
    assert 20 <= len(kp.xy) <= 300 and kp.desc.shape == (len(kp.xy), 64)
    b = PARAMS["border"]
    if softargmax:  # refinement moves points by at most 2 pixels, never outside the image
        assert (kp.xy >= 0).all() and (kp.xy[:, 0] <= w - 1).all() and (kp.xy[:, 1] <= h - 1).all()
        assert (kp.xy >= b - 2).all() and (kp.xy[:, 0] < w - b + 2).all() and (kp.xy[:, 1] < h - b + 2).all()
        assert not np.all(kp.xy == np.round(kp.xy))  # sub-pixel
    else:  # integer pixels inside the border
        np.testing.assert_array_equal(kp.xy, np.round(kp.xy))
        assert (kp.xy >= b).all() and (kp.xy[:, 0] < w - b).all() and (kp.xy[:, 1] < h - b).all()
    np.testing.assert_allclose(np.linalg.norm(kp.desc, axis=1), 1.0, atol=1e-5)

    # Self-matching: mutual NN pairs every keypoint with itself at distance ~0.
    m = extractor.match(kp, kp)
    assert isinstance(m, Matches) and m.ratio.dtype == np.float32
    assert np.mean(np.all(m.pts1 == m.pts2, axis=1)) >= 0.9 and len(m.ratio) >= 0.9 * len(kp.xy)
    assert float(m.ratio.max()) < 1e-3
    # ratio = distance / 2, so fixed_size's score 1 - ratio is ~1 here; padding unchanged.
    pts1, pts2, score, valid = fixed_size(m, len(m.ratio) + 5)
    assert valid.sum() == len(m.ratio) and (score[valid] > 0.99).all() and (score[~valid] == 0).all()


def test_extractor_match_ratio_is_half_distance() -> None:
    rng = np.random.default_rng(2)
    d2 = unit(rng, 30, 32).astype(np.float32)
    noisy = d2 + 0.2 * rng.standard_normal(d2.shape).astype(np.float32)
    d1 = (noisy / np.linalg.norm(noisy, axis=1, keepdims=True)).astype(np.float32)
    xy1 = rng.uniform(0, 100, (30, 2)).astype(np.float32)
    xy2 = rng.uniform(0, 100, (30, 2)).astype(np.float32)
    extractor = SuperPointExtractor(SuperPoint(width=0.1, descriptor_dim=32), {**PARAMS, "softargmax": False})
    m = extractor.match(Keypoints(xy1, d1), Keypoints(xy2, d2))
    ref = mutual_nn_reference(d1.astype(np.float64), d2.astype(np.float64), 1.0)
    assert len(ref) > 20
    np.testing.assert_array_equal(m.pts1, xy1[[i for i, _, _ in ref]])
    np.testing.assert_array_equal(m.pts2, xy2[[j for _, j, _ in ref]])
    np.testing.assert_allclose(m.ratio, [d / 2 for _, _, d in ref], atol=1e-5)
    empty = extractor.match(Keypoints(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.float32)), Keypoints(xy2, d2))
    assert empty.pts1.shape == (0, 2) and empty.ratio.shape == (0,)


def test_heatmap_averaged_over_every_cell_phase_moves_with_the_image() -> None:
    """A stride-8 detector is equivariant only to shifts by whole cells. Averaged over all 64
    sub-cell shifts its heatmap moves with the image by any whole pixel (away from the borders the
    padding reaches), which a single pass does not; without shifts it is the plain forward pass."""
    torch.manual_seed(0)
    net = SuperPoint(width=0.25, descriptor_dim=32).eval()
    scene = torch.from_numpy(astronaut()[40:240, 60:380].mean(axis=2).astype(np.float32) / 255.0)[None, None]
    h, w = 160, 256
    every = [(dy, dx) for dy in range(8) for dx in range(8) if dy or dx]
    with torch.no_grad():
        base = scene[..., 8:8 + h, 8:8 + w]
        plain, out = shift_averaged_heatmap(net, base)
        ref = net(base)
        assert torch.equal(plain, heatmap_from_logits(ref["logits"])) and torch.equal(out["desc_coarse"], ref["desc_coarse"])
        single_err, avg_err = [], []
        avg_base = shift_averaged_heatmap(net, base, every)[0]
        for sy, sx in [(0, 1), (3, 0), (2, 5)]:
            moved = scene[..., 8 - sy:8 - sy + h, 8 - sx:8 - sx + w]  # moved[y, x] = base[y - sy, x - sx]
            inner = (slice(None), slice(None), slice(56, h - 56), slice(56, w - 56))
            back = lambda m: m[..., sy:, sx:][..., :h - sy, :w - sx]  # moved's heatmap on base's pixels
            crop = lambda m: m[..., :h - sy, :w - sx]
            single_err.append(float((back(shift_averaged_heatmap(net, moved)[0]) - crop(plain))[inner].abs().max()))
            avg_err.append(float((back(shift_averaged_heatmap(net, moved, every)[0]) - crop(avg_base))[inner].abs().max()))
    peak = float(avg_base.max())
    assert max(avg_err) < 1e-5 * max(peak, 1e-3), (avg_err, peak)
    assert min(single_err) > 100 * max(max(avg_err), 1e-9), (single_err, avg_err)
    with pytest.raises(ValueError, match=r"\[0, 8\)"):
        shift_averaged_heatmap(net, base, [(8, 0)])


def test_extractor_with_shifts_detects_on_the_averaged_heatmap() -> None:
    """shifts reach the detections: NMS keypoints of the extractor are those of the averaged heatmap."""
    from deepfepe.features.keypoints import extract_keypoints

    torch.manual_seed(1)
    net = SuperPoint(width=0.25, descriptor_dim=32)
    image = np.ascontiguousarray(astronaut()[100:196, 150:302].mean(axis=2).astype(np.uint8))
    ex = SuperPointExtractor(net, {**PARAMS, "softargmax": False, "shifts": [[4, 4]]})
    kp = ex.detect(image)
    with torch.no_grad():
        heat = shift_averaged_heatmap(ex.model, torch.from_numpy(image.astype(np.float32) / 255.0)[None, None], [(4, 4)])[0]
    ref = extract_keypoints(heat, PARAMS["nms_radius"], PARAMS["threshold"], PARAMS["border"], PARAMS["top_k"])[0][0]
    np.testing.assert_array_equal(kp.xy, ref.numpy())
    plain = SuperPointExtractor(net, {**PARAMS, "softargmax": False}).detect(image)
    assert len(plain.xy) != len(kp.xy) or not np.array_equal(plain.xy, kp.xy)
