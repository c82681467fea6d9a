"""Texture bank for the renderer: photos shipped with scikit-image plus procedural textures.

Every texture is a 512x512 RGB float32 tile in [0, 1] with a mip pyramid (power-of-two levels,
so wrapped tiling stays seamless at every level). Loading needs no network: scikit-image's
``skimage.data`` images used here are inside the installed package.
"""
from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

TILE = 512
MIP_LEVELS = 7  # 512 .. 8 texels

PROCEDURAL = ("noise", "stripes")


def _photo(name: str) -> np.ndarray:
    import skimage.data

    loader = getattr(skimage.data, name, None)
    if loader is None:
        raise ValueError(f"unknown texture {name!r}: not in skimage.data and not procedural {PROCEDURAL}")
    img = np.asarray(loader())
    if img.dtype == bool:
        img = img.astype(np.uint8) * 255
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    img = img[..., :3].astype(np.float32) / 255.0
    # Crop to a square from the centre, then resize to the tile size.
    h, w = img.shape[:2]
    s = min(h, w)
    img = img[(h - s) // 2 : (h - s) // 2 + s, (w - s) // 2 : (w - s) // 2 + s]
    return cv2.resize(img, (TILE, TILE), interpolation=cv2.INTER_AREA)


def _procedural(name: str) -> np.ndarray:
    # Fixed seed: a texture is part of the scene description, not of a sequence's randomness.
    rng = np.random.default_rng(12345)
    if name == "noise":
        octaves = np.zeros((TILE, TILE), np.float32)
        for k, size in enumerate((8, 32, 128, 512)):
            base = rng.standard_normal((size, size)).astype(np.float32)
            octaves += cv2.resize(base, (TILE, TILE), interpolation=cv2.INTER_CUBIC) / (1.6**k)
        g = (octaves - octaves.min()) / (np.ptp(octaves) + 1e-6)
    elif name == "stripes":
        x = np.arange(TILE, dtype=np.float32)
        g = np.tile(0.5 + 0.4 * np.sign(np.sin(2 * np.pi * x / 32.0)), (TILE, 1))
        g += 0.1 * rng.standard_normal((TILE, TILE)).astype(np.float32)
    else:
        raise ValueError(f"unknown procedural texture {name!r}")
    g = np.clip(g, 0, 1)
    return np.repeat(g[..., None], 3, axis=2)


@lru_cache(maxsize=64)
def texture_pyramid(name: str) -> tuple[np.ndarray, ...]:
    """Mip pyramid of one texture: level k is (512 / 2^k, 512 / 2^k, 3) float32."""
    base = _procedural(name) if name in PROCEDURAL else _photo(name)
    levels = [base]
    for _ in range(MIP_LEVELS - 1):
        levels.append(cv2.resize(levels[-1], None, fx=0.5, fy=0.5, interpolation=cv2.INTER_AREA))
    return tuple(levels)


def _texel_coords(t: np.ndarray, size: int, length: int) -> np.ndarray:
    """(length,) float32: tile coordinates t (n,) wrapped into [0, 1), as texel coordinates of a
    ``size``-texel tile (texel centres at integers), zero-padded after the n-th."""
    # t - floor(t) equals np.mod(t, 1.0) to the bit (both round the exact fraction once) and is
    # about 20x faster.
    frac = t - np.floor(t)
    frac *= size
    frac -= 0.5
    out = np.zeros(length, np.float32)
    out[: len(t)] = frac
    return out


def sample(name: str, level: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Bilinear, wrapped lookup of texture ``name`` at mip ``level``.

    Args:
        u, v: (n,) texture coordinates in tiles (1.0 = one tile; any real value, wrapped).
    Returns:
        (n, 3) float32 RGB.
    """
    tex = texture_pyramid(name)[level]
    size = tex.shape[0]
    # Pixel centres: tile coordinate 0 is the left edge of texel 0.
    n = u.shape[0]
    # cv2.remap maps must stay below 32767 along each axis: lay the samples out in rows.
    width = 1024
    pad = (-n) % width
    mx = _texel_coords(u, size, n + pad).reshape(-1, width)
    my = _texel_coords(v, size, n + pad).reshape(-1, width)
    out = cv2.remap(tex, mx, my, interpolation=cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return out.reshape(-1, 3)[:n]
