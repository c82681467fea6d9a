"""Tests for deepfepe.features.keypoints: exact greedy NMS, extraction, soft-argmax, descriptor sampling."""
from __future__ import annotations

import numpy as np
import pytest
import torch

import torch.nn.functional as F

from deepfepe.features.keypoints import (_greedy_kept_cpu, _greedy_kept_torch, extract_keypoints, nms, sample_descriptors,
                                         softargmax_refine, window_max)


def greedy_nms_reference(heat: np.ndarray, radius: int) -> set[tuple[int, int]]:
    """Brute-force greedy NMS on one (H, W) map: kept (row, col) set.

    Visit positive pixels by decreasing score (ties: lower raster index first); keep a pixel
    unless a kept pixel is within Chebyshev distance ``radius``.
    """
    h, w = heat.shape
    flat = heat.reshape(-1)
    order = np.argsort(-flat, kind="stable")
    kept: list[tuple[int, int]] = []
    for idx in order:
        if flat[idx] <= 0:
            break
        r, c = divmod(int(idx), w)
        if all(max(abs(r - kr), abs(c - kc)) > radius for kr, kc in kept):
            kept.append((r, c))
    return set(kept)


def kept_set(heat: torch.Tensor) -> set[tuple[int, int]]:
    return {(int(r), int(c)) for r, c in torch.nonzero(heat > 0).tolist()}


@pytest.mark.parametrize("radius", [0, 1, 2, 3, 4, 7])
@pytest.mark.parametrize("shape", [(2, 1, 5, 3), (1, 1, 37, 64), (3, 2, 16, 17)])
def test_window_max_equals_max_pool2d(radius: int, shape: tuple[int, ...]) -> None:
    """The separable doubling window max is exactly torch's max_pool2d with 'same' padding,
    also where the window is larger than the image and on ties (quantised values)."""
    g = torch.Generator().manual_seed(radius)
    x = torch.randint(-3, 4, shape, generator=g).float() + (torch.rand(shape, generator=g) if radius % 2 else 0.0)
    assert torch.equal(window_max(x, radius), F.max_pool2d(x, 2 * radius + 1, stride=1, padding=radius))


@pytest.mark.parametrize("radius", [1, 2, 4])
@pytest.mark.parametrize("quantise", [False, True])
def test_nms_equals_bruteforce_greedy(radius: int, quantise: bool) -> None:
    g = torch.Generator().manual_seed(radius + 10 * quantise)
    heat = torch.rand(3, 1, 24, 32, generator=g)
    if quantise:  # many exact ties: exercises the raster-order tie break
        heat = torch.floor(heat * 6) / 6
    heat[1, 0, :5] = 0.0  # background region
    out = nms(heat, radius)
    for b in range(3):
        ref = greedy_nms_reference(heat[b, 0].numpy(), radius)
        assert kept_set(out[b, 0]) == ref
        # Kept pixels keep their score; everything else is 0.
        mask = out[b, 0] > 0
        torch.testing.assert_close(out[b, 0][mask], heat[b, 0][mask])


@pytest.mark.parametrize("kept_fn", [_greedy_kept_cpu, _greedy_kept_torch], ids=["opencv", "torch"])
@pytest.mark.parametrize("radius", [1, 2, 4, 9])
def test_both_nms_paths_equal_bruteforce_greedy(kept_fn, radius: int) -> None:
    """The CPU path (OpenCV dilation) and the device path (torch window maxima) each keep exactly
    the brute-force greedy set, windows larger than the image and exact ties included."""
    g = torch.Generator().manual_seed(100 + radius)
    heat = torch.floor(torch.rand(4, 1, 13, 21, generator=g, dtype=torch.float64) * 5) / 5  # ties, 0s
    heat[2] = 0.0  # an image with no candidate
    kept = kept_fn(heat, radius)
    assert kept.dtype == torch.bool and kept.shape == heat.shape
    for b in range(4):
        assert {(int(r), int(c)) for r, c in torch.nonzero(kept[b, 0]).tolist()} == greedy_nms_reference(heat[b, 0].numpy(), radius)


def test_nms_paths_agree_on_an_extraction_sized_map() -> None:
    """On a 256 x 832 map like a 2x SuperPoint heatmap (sparse blobs of candidates, quantised
    scores) the two paths keep the same pixels, so extraction on the CPU gives what it gave."""
    g = torch.Generator().manual_seed(5)
    blobs = F.max_pool2d((torch.rand(2, 1, 256, 832, generator=g) > 0.997).float(), 7, stride=1, padding=3)
    heat = torch.round(torch.rand(2, 1, 256, 832, generator=g) * 200) / 200 * blobs
    cpu, dev = _greedy_kept_cpu(heat, 4), _greedy_kept_torch(heat, 4)
    assert int(cpu.sum()) > 500
    assert torch.equal(cpu, dev)


@pytest.mark.parametrize("radius", [1, 3])
def test_nms_guarantees(radius: int) -> None:
    g = torch.Generator().manual_seed(7)
    heat = torch.rand(1, 1, 40, 40, generator=g)
    out = nms(heat, radius)[0, 0]
    kept = torch.nonzero(out > 0)
    # Kept pixels are pairwise more than radius apart (Chebyshev).
    cheb = (kept[:, None, :] - kept[None, :, :]).abs().max(dim=2).values
    cheb.fill_diagonal_(radius + 1)
    assert int(cheb.min()) > radius
    # Every positive pixel has a kept pixel of >= score within radius (itself if kept).
    near = torch.nn.functional.max_pool2d(out[None, None], 2 * radius + 1, stride=1, padding=radius)[0, 0]
    assert bool((near >= heat[0, 0]).all())
    # Greedy (unlike the iterated approximation) may keep a pixel next to a higher, suppressed one.
    assert bool((torch.nn.functional.max_pool2d(heat, 2 * radius + 1, stride=1, padding=radius)[0, 0][out > 0]
                 > out[out > 0]).any())


def test_nms_radius_zero_and_background() -> None:
    heat = torch.tensor([[[[0.0, 0.5, 0.5], [-1.0, 0.2, 0.0]]]])
    torch.testing.assert_close(nms(heat, 0), torch.tensor([[[[0.0, 0.5, 0.5], [0.0, 0.2, 0.0]]]]))
    # Equal neighbours: the lower raster index wins.
    torch.testing.assert_close(nms(heat, 1), torch.tensor([[[[0.0, 0.5, 0.0], [0.0, 0.0, 0.0]]]]))


def peaks_heatmap() -> torch.Tensor:
    """(2, 1, 32, 32) map with isolated peaks (x, y, score)."""
    heat = torch.zeros(2, 1, 32, 32)
    for x, y, s in [(10, 10, 0.9), (20, 12, 0.5), (1, 15, 0.95), (15, 30, 0.8), (25, 25, 0.3), (5, 25, 0.05)]:
        heat[0, 0, y, x] = s
    heat[0, 0, 11, 11] = 0.6  # suppressed by (10, 10) for radius >= 1
    heat[1, 0, 4, 6] = 0.7
    return heat


def test_extract_keypoints_threshold_border_topk() -> None:
    heat = peaks_heatmap()
    kps, scores = extract_keypoints(heat, radius=2, threshold=0.1, border=0, top_k=0)
    assert kps[0].tolist() == [[1, 15], [10, 10], [15, 30], [20, 12], [25, 25]]
    torch.testing.assert_close(scores[0], torch.tensor([0.95, 0.9, 0.8, 0.5, 0.3]))
    assert kps[1].tolist() == [[6, 4]]
    assert kps[0].dtype == torch.float32
    # The threshold is inclusive.
    kps, _ = extract_keypoints(heat, radius=2, threshold=0.3, border=0, top_k=None)
    assert kps[0].tolist() == [[1, 15], [10, 10], [15, 30], [20, 12], [25, 25]]
    kps, _ = extract_keypoints(heat, radius=2, threshold=0.31, border=0, top_k=None)
    assert kps[0].tolist() == [[1, 15], [10, 10], [15, 30], [20, 12]]
    # border=2 drops x=1 and y=30 (y >= 32 - 2); the NMS-suppressed (11, 11) stays suppressed.
    kps, scores = extract_keypoints(heat, radius=2, threshold=0.1, border=2, top_k=-1)
    assert kps[0].tolist() == [[10, 10], [20, 12], [25, 25]]
    # top_k keeps the highest scores after border removal.
    kps, scores = extract_keypoints(heat, radius=2, threshold=0.1, border=2, top_k=2)
    assert kps[0].tolist() == [[10, 10], [20, 12]]
    torch.testing.assert_close(scores[0], torch.tensor([0.9, 0.5]))
    assert kps[1].tolist() == [[6, 4]]
    # Without NMS the neighbour (11, 11) survives.
    kps, _ = extract_keypoints(heat, radius=0, threshold=0.1, border=2, top_k=3)
    assert kps[0].tolist() == [[10, 10], [11, 11], [20, 12]]
    kps, scores = extract_keypoints(heat, radius=2, threshold=0.99, border=0, top_k=5)
    assert kps[0].shape == (0, 2) and scores[0].shape == (0,)


def test_softargmax_analytic_centroid() -> None:
    g = torch.Generator().manual_seed(3)
    heat = torch.zeros(1, 1, 20, 24, dtype=torch.float64)
    window = torch.rand(5, 5, generator=g, dtype=torch.float64)
    x, y = 9, 7
    heat[0, 0, y - 2:y + 3, x - 2:x + 3] = window
    heat[0, 0, y, x + 3] = 100.0  # just outside the 5x5 window: must not matter
    d = torch.arange(-2, 3, dtype=torch.float64)
    ex = x + (window * d[None, :]).sum() / window.sum()
    ey = y + (window * d[:, None]).sum() / window.sum()
    out = softargmax_refine(heat, [torch.tensor([[x, y]], dtype=torch.float32)], patch=5)[0]
    torch.testing.assert_close(out, torch.stack([ex, ey])[None], atol=1e-12, rtol=0)
    # patch=3 uses only the inner 3x3.
    inner = window[1:4, 1:4]
    d3 = torch.arange(-1, 2, dtype=torch.float64)
    out3 = softargmax_refine(heat, [torch.tensor([[x, y]])], patch=3)[0]
    exp3 = torch.stack([x + (inner * d3[None]).sum() / inner.sum(), y + (inner * d3[:, None]).sum() / inner.sum()])
    torch.testing.assert_close(out3, exp3[None], atol=1e-12, rtol=0)


def test_softargmax_single_peak_and_border() -> None:
    heat = torch.zeros(2, 1, 16, 16)
    heat[0, 0, 5, 6] = 0.8
    heat[1, 0, 0, 0] = 0.5  # corner: window zero padded
    heat[1, 0, 0, 1] = 0.5
    heat[1, 0, 10, 10] = 0.0  # all-zero window
    kps = [torch.tensor([[6.0, 5.0]]), torch.tensor([[0.0, 0.0], [10.0, 10.0]])]
    out = softargmax_refine(heat, kps)
    assert out[0].tolist() == [[6.0, 5.0]]
    assert out[1].tolist() == [[0.5, 0.0], [10.0, 10.0]]


def test_softargmax_gradcheck() -> None:
    g = torch.Generator().manual_seed(5)
    heat = (torch.rand(2, 1, 8, 8, generator=g, dtype=torch.float64) + 0.1).requires_grad_(True)
    kps = [torch.tensor([[3.0, 4.0], [0.0, 7.0]]), torch.tensor([[6.0, 1.0]])]

    def fn(h: torch.Tensor) -> tuple[torch.Tensor, ...]:
        return tuple(softargmax_refine(h, kps, patch=5))

    assert torch.autograd.gradcheck(fn, (heat,), eps=1e-6, atol=1e-8)


@pytest.mark.parametrize("hc,wc", [(4, 6), (3, 5)])
def test_sample_descriptors_linear_ramp(hc: int, wc: int) -> None:
    # Channels: coarse column index, coarse row index, constant 1. Bilinear interpolation of a
    # linear function is exact, so the sample at pixel (x, y) is (u, v, 1) / |(u, v, 1)| with
    # u = (x - 3.5) / 8 and v = (y - 3.5) / 8 clamped to the outermost cell centres.
    jj, ii = torch.meshgrid(torch.arange(wc, dtype=torch.float64), torch.arange(hc, dtype=torch.float64), indexing="xy")
    desc = torch.stack([jj, ii, torch.ones_like(jj)])[None].repeat(2, 1, 1, 1)  # (2, 3, hc, wc)
    desc[1] *= 2.0  # scale does not survive normalisation
    xy = torch.tensor(
        [[3.5, 3.5], [11.5, 3.5], [7.0, 5.0], [8.0, 9.0], [0.0, 0.0], [8 * wc - 1.0, 8 * hc - 1.0], [13.25, 10.75]],
        dtype=torch.float64,
    )
    out = sample_descriptors(desc, [xy, xy[:3]], stride=8)
    u = ((xy[:, 0] - 3.5) / 8).clamp(0, wc - 1)
    v = ((xy[:, 1] - 3.5) / 8).clamp(0, hc - 1)
    exp = torch.stack([u, v, torch.ones_like(u)], dim=1)
    exp = exp / exp.norm(dim=1, keepdim=True)
    torch.testing.assert_close(out[0], exp, atol=1e-12, rtol=0)
    torch.testing.assert_close(out[1], exp[:3], atol=1e-12, rtol=0)
    # Pixel centre 8 i + 3.5 is exactly cell (i, j): check (u, v) recovered from the ratio.
    torch.testing.assert_close(out[0][:2, 0] / out[0][:2, 2], torch.tensor([0.0, 1.0], dtype=torch.float64))


def test_sample_descriptors_random_map_matches_scipy_and_its_gradient_reaches_the_map() -> None:
    """Random (non-linear) descriptor maps against scipy's order-1 map_coordinates at the coarse
    coordinates (x - 3.5) / 8, clamped to the outermost cell centres, then L2-normalised; the
    descriptor loss trains through this function, so its gradient must reach every corner cell."""
    import scipy.ndimage

    g = torch.Generator().manual_seed(3)
    desc = torch.randn(1, 6, 5, 7, generator=g, dtype=torch.float64, requires_grad=True)
    xy = torch.rand(40, 2, generator=g, dtype=torch.float64) * torch.tensor([8 * 7 + 6.0, 8 * 5 + 6.0]) - 3.0
    (out,) = sample_descriptors(desc, [xy], stride=8)
    u = ((xy[:, 0] - 3.5) / 8).clamp(0, 6).numpy()
    v = ((xy[:, 1] - 3.5) / 8).clamp(0, 4).numpy()
    d = desc.detach()[0].numpy()
    ref = np.stack([scipy.ndimage.map_coordinates(d[c], [v, u], order=1) for c in range(6)], axis=1)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    np.testing.assert_allclose(out.detach().numpy(), ref, atol=1e-12)
    (grad,) = torch.autograd.grad(out[:, 0].sum(), desc)
    i = int(np.argmin(np.hypot(u - 3.2, v - 1.7)))  # a point inside: its four cells get gradient
    cells = {(int(np.floor(v[i])) + dv, int(np.floor(u[i])) + du) for dv in (0, 1) for du in (0, 1)}
    assert all(float(grad[0, :, r, c].abs().sum()) > 0 for r, c in cells)


def test_sample_descriptors_empty() -> None:
    desc = torch.rand(1, 4, 2, 2)
    out = sample_descriptors(desc, [torch.zeros(0, 2)])
    assert out[0].shape == (0, 4)
