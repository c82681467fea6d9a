"""Photometric augmentation: magnitudes, determinism, range."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from deepfepe.fe_data.augment import DEFAULT_PHOTOMETRIC, _uniform, additive_shade, gaussian_kernel1d, opencv_sigma, photometric_augment

B, H, W = 16, 40, 56


def _images(seed: int = 0, amplitude: float = 0.1) -> torch.Tensor:
    """Mid-grey textured images (0.5 +- amplitude) so that moderate ops do not clip."""
    g = torch.Generator().manual_seed(seed)
    return 0.5 + amplitude * (2 * torch.rand(B, 1, H, W, generator=g) - 1)


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def test_brightness_shifts_mean_keeps_std() -> None:
    x = _images()
    y = photometric_augment(x, _gen(1), {"random_brightness": {"prob": 1.0}})
    delta = (y - x).flatten(1)
    # One constant offset per image, within +-75/255, and the draws spread over the range.
    assert torch.allclose(delta, delta[:, :1].expand_as(delta), atol=1e-6)
    d = delta[:, 0]
    assert d.abs().max().item() <= 75 / 255 + 1e-6
    assert d.max().item() > 0.1 and d.min().item() < -0.1
    assert torch.allclose(y.flatten(1).std(1), x.flatten(1).std(1), atol=1e-5)


def test_contrast_scales_std_keeps_mean() -> None:
    x = _images()
    y = photometric_augment(x, _gen(2), {"random_contrast": {"prob": 1.0}})
    assert torch.allclose(y.flatten(1).mean(1), x.flatten(1).mean(1), atol=1e-5)
    ratio = y.flatten(1).std(1) / x.flatten(1).std(1)
    assert ratio.min().item() >= 0.3 - 1e-5 and ratio.max().item() <= 1.8 + 1e-5
    assert ratio.max().item() - ratio.min().item() > 0.5
    # Per-pixel: an affine map of the intensities about the mean.
    m = x.flatten(1).mean(1, keepdim=True)
    assert torch.allclose((y.flatten(1) - m), (x.flatten(1) - m) * ratio[:, None], atol=1e-5)


def test_gaussian_noise_std_in_range() -> None:
    x = torch.full((B, 1, H, W), 0.5)
    y = photometric_augment(x, _gen(3), {"additive_gaussian_noise": {"prob": 1.0, "stddev_range": (0.02, 0.05)}})
    std = (y - x).flatten(1).std(1)
    assert std.min().item() > 0.02 * 0.9 and std.max().item() < 0.05 * 1.1
    assert (y - x).mean().abs().item() < 2e-3


def test_speckle_noise_salt_and_pepper() -> None:
    x = torch.full((B, 1, H, W), 0.5)
    y = photometric_augment(x, _gen(4), {"additive_speckle_noise": {"prob": 1.0, "prob_range": (0.05, 0.05)}})
    n = B * H * W
    zeros, ones = (y == 0).sum().item() / n, (y == 1).sum().item() / n
    assert abs(zeros - 0.05) < 0.01 and abs(ones - 0.05) < 0.01
    assert ((y == 0) | (y == 1) | (y == 0.5)).all()


def test_shade_is_multiplicative_and_bounded() -> None:
    x = torch.full((B, 1, H, W), 0.5)
    y = photometric_augment(x, _gen(5), {"additive_shade": {"prob": 1.0, "kernel_size_range": (11, 21)}})
    factor = y / x  # = 1 - t * mask with t in [-0.5, 0.8], mask in [0, 1]
    assert factor.min().item() >= 0.2 - 1e-5 and factor.max().item() <= 1.5 + 1e-5
    # With a transparency bounded away from 0 every image gets darkened somewhere, never brightened.
    z = photometric_augment(x, _gen(5), {"additive_shade": {"prob": 1.0, "transparency_range": (0.3, 0.6)}})
    f = (z / x).flatten(1)
    assert f.max().item() <= 1.0 + 1e-6 and f.min().item() >= 0.4 - 1e-5
    assert f.min(1).values.max().item() < 0.95
    # Smooth: the blurred mask has no steps.
    assert (y[..., 1:] - y[..., :-1]).abs().max().item() < 0.1


def test_motion_blur_preserves_constant_and_smooths() -> None:
    const = torch.full((B, 1, H, W), 0.3)
    blurred = photometric_augment(const, _gen(6), {"motion_blur": {"prob": 1.0}})
    assert torch.allclose(blurred, const, atol=1e-6)
    x = _images(amplitude=0.3)
    y = photometric_augment(x, _gen(6), {"motion_blur": {"prob": 1.0, "max_kernel_size": 7}})
    assert y.std().item() < x.std().item()  # averaging independent pixels lowers the variance
    assert torch.allclose(y.mean(), x.mean(), atol=5e-3)


def test_deterministic_and_seed_dependent() -> None:
    x = _images(amplitude=0.4)
    a = photometric_augment(x, _gen(7), DEFAULT_PHOTOMETRIC)
    b = photometric_augment(x, _gen(7), DEFAULT_PHOTOMETRIC)
    c = photometric_augment(x, _gen(8), DEFAULT_PHOTOMETRIC)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)
    assert torch.equal(x, _images(amplitude=0.4))  # input untouched


def test_all_ops_output_in_unit_range() -> None:
    x = torch.rand(B, 1, H, W, generator=_gen(9))
    params = {name: {**cfg, "prob": 1.0} for name, cfg in DEFAULT_PHOTOMETRIC.items() if isinstance(cfg, dict)}
    params["additive_gaussian_noise"]["stddev_range"] = (0.2, 0.3)  # force clipping
    params["random_brightness"]["max_abs_change"] = 0.5
    y = photometric_augment(x, _gen(10), params)
    assert y.shape == x.shape and y.dtype == x.dtype
    assert y.min().item() >= 0.0 and y.max().item() <= 1.0
    assert (y == 0).any() or (y == 1).any()


def test_probability_zero_is_identity_and_unknown_op_rejected() -> None:
    x = _images()
    params = {name: {**cfg, "prob": 0.0} for name, cfg in DEFAULT_PHOTOMETRIC.items() if isinstance(cfg, dict)}
    assert torch.equal(photometric_augment(x, _gen(11), params), x)
    # prob 0.5: some images changed, some not.
    y = photometric_augment(x, _gen(12), {"random_brightness": {"prob": 0.5}})
    changed = (y != x).flatten(1).any(1)
    assert 0 < changed.sum().item() < B
    with pytest.raises(ValueError, match="unknown"):
        photometric_augment(x, _gen(0), {"jpeg": {}})


@pytest.mark.parametrize("ksize, sigma", [(3, 0.2), (5, 1.0), (51, None), (149, None)])
def test_gaussian_kernel_is_opencvs(ksize: int, sigma: float | None) -> None:
    """The one Gaussian kernel of the package (shade blur, detector label blur) against
    cv2.getGaussianKernel, with OpenCV's own sigma for sigma = 0 where none is given."""
    s = opencv_sigma(ksize) if sigma is None else sigma
    got = gaussian_kernel1d(ksize, s, torch.float64, torch.device("cpu")).numpy()
    ref = cv2.getGaussianKernel(ksize, 0 if sigma is None else sigma, ktype=cv2.CV_64F).ravel()
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-15)


def _shade_in_torch(img: torch.Tensor, g: torch.Generator, nb_ellipses: int, transparency_range, kernel_size_range, **_) -> torch.Tensor:
    """additive_shade written with torch tensors throughout: 0-d float64 draws scaled as tensors,
    the ellipse mask drawn with torch (the form the NumPy mask and float draws must reproduce)."""
    def uniform(low, high):
        return float(low + (high - low) * torch.rand((), generator=g, dtype=torch.float64))

    def randint(low, high):
        return int(torch.randint(low, high, (1,), generator=g).item())

    _, h, w = img.shape
    min_dim = min(h, w) / 4
    mask = torch.zeros(h, w, dtype=torch.bool)
    for _i in range(int(nb_ellipses)):
        ax = max(uniform(0, 1) * min_dim, min_dim / 5)
        ay = max(uniform(0, 1) * min_dim, min_dim / 5)
        r = int(max(ax, ay))
        cx, cy = randint(r, max(w - r, r + 1)), randint(r, max(h - r, r + 1))
        ang = math.radians(uniform(0, 90))
        e = int(math.ceil(max(ax, ay))) + 1
        y0, y1, x0, x1 = max(cy - e, 0), min(cy + e + 1, h), max(cx - e, 0), min(cx + e + 1, w)
        if y0 >= y1 or x0 >= x1:
            continue
        dy = torch.arange(y0, y1, dtype=torch.float64)[:, None] - cy
        dx = torch.arange(x0, x1, dtype=torch.float64)[None, :] - cx
        u = (dx * math.cos(ang) + dy * math.sin(ang)) / ax
        v = (-dx * math.sin(ang) + dy * math.cos(ang)) / ay
        mask[y0:y1, x0:x1] |= u * u + v * v <= 1.0
    t = uniform(*transparency_range)
    ksize = randint(int(kernel_size_range[0]), int(kernel_size_range[1]))
    ksize += 1 - ksize % 2
    k = gaussian_kernel1d(ksize, opencv_sigma(ksize), img.dtype, img.device)
    m, pad = mask.to(img.dtype)[None, None], ksize // 2
    m = F.conv2d(F.pad(m, (pad, pad, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    m = F.conv2d(F.pad(m, (0, 0, pad, pad), mode="replicate"), k.view(1, 1, -1, 1))
    return img * (1.0 - t * m[0])


@pytest.mark.parametrize("size", [(120, 160), (128, 416), (33, 47)])
def test_the_shade_is_the_torch_forms_to_the_bit(size) -> None:
    """The NumPy ellipse mask and the float draws give the bytes of the all-torch form, and leave the
    generator where it leaves it (so every later draw of a batch is the same too)."""
    cfg = DEFAULT_PHOTOMETRIC["additive_shade"]
    for seed in range(40):
        img = torch.rand((1, *size), generator=torch.Generator().manual_seed(1000 + seed))
        g1, g2 = torch.Generator().manual_seed(seed), torch.Generator().manual_seed(seed)
        got, want = additive_shade(img, g1, **cfg), _shade_in_torch(img, g2, **cfg)
        assert got.dtype == want.dtype and torch.equal(got, want), seed
        assert torch.equal(g1.get_state(), g2.get_state())
    # Large ellipses cover much of a small image; tiny ones none of a large image: both kinds occur.
    assert not torch.equal(additive_shade(img, torch.Generator().manual_seed(0), **cfg), img)


def test_a_uniform_draw_is_the_tensor_arithmetics_to_the_bit() -> None:
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    for low, high in [(0.0, 1.0), (-75 / 255, 75 / 255), (0.3, 1.8), (-0.5, 0.8), (0.0, 0.0035), (0.0, 90.0)]:
        for _ in range(200):
            a = _uniform(g1, low, high)
            b = low + (high - low) * torch.rand((), generator=g2, dtype=torch.float64)
            assert isinstance(a, float) and a == float(b) and math.copysign(1.0, a) == math.copysign(1.0, float(b))
