"""Photometric augmentation of grey images in [0, 1] with SuperPoint's reference primitives.

Ops (magnitudes rescaled from the reference's 0..255 range to 0..1): random brightness, random contrast,
additive Gaussian noise, speckle (salt-and-pepper) noise, additive shade (blurred random ellipses) and
motion blur. Every random draw comes from the given ``torch.Generator``, so the output is a deterministic
function of (images, generator state, params). Parameters are drawn independently per image.
"""
from __future__ import annotations

import copy
import math
from typing import Any, Callable, Mapping

import numpy as np
import torch
import torch.nn.functional as F

__all__ = ["DEFAULT_PHOTOMETRIC", "OPS", "photometric_augment"]

# Magic-point (synthetic shapes) values of the reference config; 'prob' is the chance that an op is applied
# to an image (the reference always applies listed ops; 0.5 keeps clean images in the mix).
DEFAULT_PHOTOMETRIC: dict[str, Any] = {
    "random_order": True,
    "random_brightness": {"prob": 0.5, "max_abs_change": 75 / 255},
    "random_contrast": {"prob": 0.5, "strength_range": (0.3, 1.8)},
    "additive_gaussian_noise": {"prob": 0.5, "stddev_range": (0.0, 15 / 255)},
    "additive_speckle_noise": {"prob": 0.5, "prob_range": (0.0, 0.0035)},
    "additive_shade": {
        "prob": 0.5,
        "nb_ellipses": 20,
        "transparency_range": (-0.5, 0.8),
        "kernel_size_range": (50, 100),
    },
    "motion_blur": {"prob": 0.5, "max_kernel_size": 7},
}


def _uniform(g: torch.Generator, low: float, high: float) -> float:
    """One U[low, high) draw: a float64 ``torch.rand`` of the generator, scaled in double precision.

    Python's float arithmetic gives the bits that ``low + (high - low) * <0-d float64 tensor>``
    gives, without the two tensor operations (about 60 draws per augmented image)."""
    return low + (high - low) * torch.rand((), generator=g, device=g.device, dtype=torch.float64).item()


def _randint(g: torch.Generator, low: int, high: int) -> int:
    """One integer in [low, high)."""
    return int(torch.randint(low, high, (1,), generator=g, device=g.device).item())


def random_brightness(img: torch.Tensor, g: torch.Generator, max_abs_change: float, **_: Any) -> torch.Tensor:
    """(1, H, W) -> img + delta, delta ~ U[-max_abs_change, max_abs_change]."""
    return img + _uniform(g, -max_abs_change, max_abs_change)


def random_contrast(img: torch.Tensor, g: torch.Generator, strength_range: tuple[float, float], **_: Any) -> torch.Tensor:
    """(1, H, W) -> (img - mean) * f + mean, f ~ U[strength_range] (mean over the image, as tf.image)."""
    mean = img.mean()
    return (img - mean) * _uniform(g, *strength_range) + mean


def additive_gaussian_noise(
    img: torch.Tensor, g: torch.Generator, stddev_range: tuple[float, float], **_: Any
) -> torch.Tensor:
    """(1, H, W) -> img + N(0, s^2) per pixel, s ~ U[stddev_range]."""
    std = _uniform(g, *stddev_range)
    noise = torch.randn(img.shape, generator=g, device=g.device, dtype=img.dtype).to(img.device)
    return img + std * noise


def additive_speckle_noise(
    img: torch.Tensor, g: torch.Generator, prob_range: tuple[float, float], **_: Any
) -> torch.Tensor:
    """(1, H, W) -> pixels set to 0 with probability p and to 1 with probability p, p ~ U[prob_range]."""
    p = _uniform(g, *prob_range)
    u = torch.rand(img.shape, generator=g, device=g.device, dtype=img.dtype).to(img.device)
    out = torch.where(u <= p, torch.zeros_like(img), img)
    return torch.where(u >= 1.0 - p, torch.ones_like(img), out)


def gaussian_kernel1d(ksize: int, sigma: float, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """(ksize,) sum-normalised Gaussian taps of std ``sigma``, centred on the middle tap, computed in
    ``dtype`` (cv2.getGaussianKernel's values; the detector's label blur uses it too)."""
    x = torch.arange(ksize, dtype=dtype, device=device) - (ksize - 1) / 2
    k = torch.exp(-(x**2) / (2 * sigma**2))
    return k / k.sum()


def opencv_sigma(ksize: int) -> float:
    """The std OpenCV takes for a kernel of ``ksize`` taps when given sigma = 0."""
    return 0.3 * ((ksize - 1) * 0.5 - 1) + 0.8


def additive_shade(
    img: torch.Tensor,
    g: torch.Generator,
    nb_ellipses: int,
    transparency_range: tuple[float, float],
    kernel_size_range: tuple[int, int],
    **_: Any,
) -> torch.Tensor:
    """(1, H, W) -> img * (1 - t * mask), mask = Gaussian-blurred union of random filled ellipses in [0, 1].

    Ellipse semi-axes are in [min_dim / 5, min_dim] with min_dim = min(H, W) / 4, centres keep the ellipse's
    larger semi-axis off the border, t ~ U[transparency_range] (t < 0 brightens), the blur kernel size is
    drawn from kernel_size_range (made odd).
    """
    _, h, w = img.shape
    min_dim = min(h, w) / 4
    # The mask is drawn in NumPy: the same float64 operations element by element as in torch (so the
    # same pixels), at a fraction of the cost of torch's small-tensor calls.
    mask = np.zeros((h, w), dtype=bool)
    for _i in range(int(nb_ellipses)):
        ax = max(_uniform(g, 0, 1) * min_dim, min_dim / 5)
        ay = max(_uniform(g, 0, 1) * min_dim, min_dim / 5)
        r = int(max(ax, ay))
        cx = _randint(g, r, max(w - r, r + 1))
        cy = _randint(g, r, max(h - r, r + 1))
        ang = math.radians(_uniform(g, 0, 90))
        # Only the ellipse's bounding square (half-side max(ax, ay), plus a pixel) can be inside it.
        e = int(math.ceil(max(ax, ay))) + 1
        y0, y1, x0, x1 = max(cy - e, 0), min(cy + e + 1, h), max(cx - e, 0), min(cx + e + 1, w)
        if y0 >= y1 or x0 >= x1:
            continue
        dy = np.arange(y0, y1, dtype=np.float64)[:, None] - cy
        dx = np.arange(x0, x1, dtype=np.float64)[None, :] - cx
        u = (dx * math.cos(ang) + dy * math.sin(ang)) / ax
        v = (-dx * math.sin(ang) + dy * math.cos(ang)) / ay
        mask[y0:y1, x0:x1] |= u * u + v * v <= 1.0
    transparency = _uniform(g, *transparency_range)
    ksize = _randint(g, int(kernel_size_range[0]), int(kernel_size_range[1]))
    ksize += 1 - ksize % 2  # odd
    k = gaussian_kernel1d(ksize, opencv_sigma(ksize), img.dtype, img.device)
    m = torch.from_numpy(mask).to(device=img.device, dtype=img.dtype)[None, None]
    pad = ksize // 2
    # Separable blur; replicate padding has no size limit (reflect would need pad < image size).
    m = F.conv2d(F.pad(m, (pad, pad, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    m = F.conv2d(F.pad(m, (0, 0, pad, pad), mode="replicate"), k.view(1, 1, -1, 1))
    return img * (1.0 - transparency * m[0])


def motion_blur(img: torch.Tensor, g: torch.Generator, max_kernel_size: int, **_: Any) -> torch.Tensor:
    """(1, H, W) -> blur along a random line (horizontal, vertical or a diagonal), Gaussian-weighted.

    Kernel size is odd in [1, max_kernel_size] (1 = identity); weights along the line follow a Gaussian of
    variance ksize^2 / 16 around the centre, normalised to sum 1.
    """
    mode = _randint(g, 0, 4)
    ksize = 2 * _randint(g, 0, (int(max_kernel_size) + 1) // 2) + 1
    if ksize == 1:
        return img
    c = (ksize - 1) // 2
    kernel = torch.zeros(ksize, ksize, dtype=img.dtype, device=img.device)
    idx = torch.arange(ksize, device=img.device)
    if mode == 0:
        kernel[c, :] = 1.0
    elif mode == 1:
        kernel[:, c] = 1.0
    elif mode == 2:
        kernel[idx, idx] = 1.0
    else:
        kernel[ksize - 1 - idx, idx] = 1.0
    grid = idx.to(img.dtype) - c
    kernel = kernel * torch.exp(-(grid[:, None] ** 2 + grid[None, :] ** 2) / (2.0 * ksize * ksize / 16.0))
    kernel = kernel / kernel.sum()
    out = F.conv2d(F.pad(img[None], (c, c, c, c), mode="replicate"), kernel[None, None])
    return out[0]


OPS: dict[str, Callable[..., torch.Tensor]] = {
    "random_brightness": random_brightness,
    "random_contrast": random_contrast,
    "additive_gaussian_noise": additive_gaussian_noise,
    "additive_speckle_noise": additive_speckle_noise,
    "additive_shade": additive_shade,
    "motion_blur": motion_blur,
}


def _resolve(params: Mapping[str, Any]) -> tuple[bool, dict[str, dict[str, Any]]]:
    """Validate params; ops present take missing keys from DEFAULT_PHOTOMETRIC, absent ops are skipped."""
    unknown = set(params) - set(OPS) - {"random_order"}
    if unknown:
        raise ValueError(f"unknown photometric ops: {sorted(unknown)}; known: {sorted(OPS)}")
    ops = {}
    for name in OPS:  # canonical order
        if name in params and params[name] is not None:
            cfg = copy.deepcopy(DEFAULT_PHOTOMETRIC[name])
            cfg.update(params[name])
            ops[name] = cfg
    return bool(params.get("random_order", DEFAULT_PHOTOMETRIC["random_order"])), ops


def photometric_augment(
    images: torch.Tensor, rng: torch.Generator, params: Mapping[str, Any] = DEFAULT_PHOTOMETRIC
) -> torch.Tensor:
    """Randomly augment a batch of grey images.

    Each op of ``params`` is applied to each image with probability ``params[op]['prob']``, in canonical
    order or, with ``random_order``, in a per-image random order; the result is clipped to [0, 1] after every
    op, as in the reference.

    Args:
        images: (B, 1, H, W) float images in [0, 1] (not modified).
        rng: generator all draws come from (its device may differ from the images').
        params: op name -> magnitudes (see DEFAULT_PHOTOMETRIC) plus 'random_order'; ops not listed are
            skipped, missing keys of a listed op take the defaults.
    Returns:
        (B, 1, H, W) augmented images in [0, 1], same dtype/device.
    """
    if images.ndim != 4:
        raise ValueError(f"expected (B, C, H, W) images, got shape {tuple(images.shape)}")
    random_order, ops = _resolve(params)
    names = list(ops)
    out = []
    for img in images:
        order = torch.randperm(len(names), generator=rng, device=rng.device).tolist() if random_order else range(len(names))
        applied = torch.rand(len(names), generator=rng, device=rng.device).tolist()
        for i in order:
            cfg = ops[names[i]]
            if applied[i] < float(cfg["prob"]):
                img = OPS[names[i]](img, rng, **cfg).clamp(0.0, 1.0)
        out.append(img.clamp(0.0, 1.0))
    return torch.stack(out) if out else images.clone()
