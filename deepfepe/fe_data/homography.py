"""Random homographies (SuperPoint's sampler) and exact pixel-centre warps of images, points and masks.

Conventions used throughout:

* points are (x, y) pixels with integer values at pixel centres, so an image of width W covers the
  continuous extent x in [-0.5, W - 0.5] (likewise y);
* a homography ``H`` maps points of image A to image B: x_B ~ H x_A;
* warping image A into B's frame samples A at H^-1 x_B (``grid_sample``, ``align_corners=False``, with the
  exact pixel <-> normalised map u = (2x + 1) / W - 1), which is what ``cv2.warpPerspective(A, H, ...)`` does.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

__all__ = [
    "sample_homography",
    "sample_homographies",
    "warp_images",
    "warp_points",
    "valid_mask",
    "homography_from_points",
]

# Source points whose homogeneous w falls below this lie on/behind the line at infinity of the warp.
_W_EPS = 1e-9


# --------------------------------------------------------------------------------------------- sampling
def _truncated_normal(rng: np.random.Generator, mean: float, std: float, size: int) -> np.ndarray:
    """(size,) draws of N(mean, std^2) truncated at +-2 std (rejection sampling, acceptance ~95 %)."""
    if std <= 0 or size == 0:
        return np.full(size, float(mean))
    out = np.empty(size)
    filled = 0
    while filled < size:
        z = rng.standard_normal(size - filled)
        z = z[np.abs(z) <= 2.0]
        out[filled : filled + z.size] = z
        filled += z.size
    return mean + std * out


def _inside_unit(quads: np.ndarray) -> np.ndarray:
    """(M, 4, 2) normalised quads -> (M,) bool: all corners inside [0, 1]^2 (small tolerance for round-off)."""
    return np.all((quads >= -1e-12) & (quads <= 1.0 + 1e-12), axis=(1, 2))


def homography_from_points(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Exact homography from 4 point pairs (float64 DLT with h33 = 1).

    Args:
        src, dst: (4, 2) points; no three collinear.
    Returns:
        (3, 3) H with dst ~ H src.
    """
    src = np.asarray(src, np.float64)
    dst = np.asarray(dst, np.float64)
    a = np.zeros((8, 8))
    b = np.zeros(8)
    for i, ((x, y), (u, v)) in enumerate(zip(src, dst)):
        a[2 * i] = [x, y, 1, 0, 0, 0, -x * u, -y * u]
        a[2 * i + 1] = [0, 0, 0, x, y, 1, -x * v, -y * v]
        b[2 * i], b[2 * i + 1] = u, v
    return np.append(np.linalg.solve(a, b), 1.0).reshape(3, 3)


def sample_homography(
    rng: np.random.Generator,
    height: int,
    width: int,
    translation: bool = True,
    rotation: bool = True,
    scaling: bool = True,
    perspective: bool = True,
    n_scales: int = 5,
    n_angles: int = 25,
    scaling_amplitude: float = 0.2,
    perspective_amplitude_x: float = 0.2,
    perspective_amplitude_y: float = 0.2,
    patch_ratio: float = 0.85,
    max_angle: float = np.pi / 2,
    allow_artifacts: bool = False,
) -> np.ndarray:
    """Random homography with the semantics of SuperPoint's reference sampler.

    A square patch of side ``patch_ratio`` is centred in the normalised image [0, 1]^2 and perturbed, in the
    reference's order: perspective (left/right edges shifted horizontally and shrunk/grown vertically, each
    displacement ~ N(0, (amplitude/2)^2) truncated at 2 sigma, amplitudes capped by the margin unless
    ``allow_artifacts``), scaling about the patch centre (one of ``n_scales`` truncated-normal candidates
    around 1 with std ``scaling_amplitude / 2``), translation (uniform within the remaining margin) and
    rotation about the patch centre (one of ``n_angles`` angles in linspace(-max_angle, max_angle)). Without
    ``allow_artifacts`` only candidates keeping the patch inside the image are kept (scale 1 / angle 0 are
    added as always-valid fallbacks); with it, one of the sampled candidates is taken unfiltered. As in the
    reference, the perturbations act in normalised coordinates, so on a non-square image a rotation is
    anisotropic in pixels.

    Returns:
        (3, 3) float64 pixel homography H mapping source-image points to warped-image points: H maps the
        patch (the source region the warped image shows) onto the full warped image, i.e. the extent corners
        (-0.5, -0.5) ... (W - 0.5, H - 0.5) of the warped image come from H^-1 of themselves, which lie
        inside the source extent when ``allow_artifacts`` is False.
    """
    margin = (1.0 - patch_ratio) / 2.0
    # Patch corners (x, y) in the order top-left, bottom-left, bottom-right, top-right.
    patch = margin + np.array([[0.0, 0.0], [0.0, patch_ratio], [patch_ratio, patch_ratio], [patch_ratio, 0.0]])

    if perspective:
        amp_x, amp_y = perspective_amplitude_x, perspective_amplitude_y
        if not allow_artifacts:
            # Displacements are bounded by 2 sigma = amplitude, so capping at the margin keeps corners inside.
            amp_x, amp_y = min(amp_x, margin), min(amp_y, margin)
        d_y = _truncated_normal(rng, 0.0, amp_y / 2, 1)[0]
        d_left, d_right = _truncated_normal(rng, 0.0, amp_x / 2, 2)
        patch = patch + np.array([[d_left, d_y], [d_left, -d_y], [d_right, d_y], [d_right, -d_y]])

    if scaling:
        scales = _truncated_normal(rng, 1.0, scaling_amplitude / 2, n_scales)
        if not allow_artifacts:
            scales = np.concatenate([[1.0], scales])  # scale 1 is always valid
        if scales.size:
            centre = patch.mean(axis=0, keepdims=True)
            cands = (patch - centre)[None] * scales[:, None, None] + centre
            valid = np.arange(len(cands)) if allow_artifacts else np.flatnonzero(_inside_unit(cands))
            patch = cands[valid[rng.integers(valid.size)]]

    if translation:
        t_min, t_max = patch.min(axis=0), (1.0 - patch).min(axis=0)
        # low + (high - low) * u also covers high < low (a patch larger than the image, with artifacts).
        patch = patch + (-t_min + (t_max + t_min) * rng.random(2))

    if rotation:
        angles = np.linspace(-max_angle, max_angle, n_angles)
        if not allow_artifacts:
            angles = np.concatenate([[0.0], angles])  # angle 0 is always valid
        if angles.size:
            centre = patch.mean(axis=0, keepdims=True)
            c, s = np.cos(angles), np.sin(angles)
            rot = np.stack([np.stack([c, -s], -1), np.stack([s, c], -1)], -2)  # (M, 2, 2)
            cands = np.einsum("mij,nj->mni", rot, patch - centre) + centre
            valid = np.arange(len(cands)) if allow_artifacts else np.flatnonzero(_inside_unit(cands))
            patch = cands[valid[rng.integers(valid.size)]]

    size = np.array([width, height], np.float64)
    unit = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]])
    # Normalised [0, 1] spans the pixel extent [-0.5, size - 0.5].
    return homography_from_points(patch * size - 0.5, unit * size - 0.5)


def sample_homographies(
    rng: np.random.Generator, n: int, height: int, width: int, identity_first: bool = True, **kw: Any
) -> np.ndarray:
    """(n, 3, 3) float64 homographies from :func:`sample_homography` (``kw`` forwarded to it).

    With ``identity_first`` the first one is exactly the identity (homography adaptation needs the
    unwarped view so that every pixel is covered at least once).
    """
    hs = np.empty((n, 3, 3))
    for i in range(n):
        hs[i] = np.eye(3) if (identity_first and i == 0) else sample_homography(rng, height, width, **kw)
    return hs


# ---------------------------------------------------------------------------------------------- warping
def _as_batched_h(h: torch.Tensor | np.ndarray, device: torch.device | str | None = None) -> torch.Tensor:
    """(3, 3) or (B, 3, 3) array/tensor -> (B, 3, 3) float64 tensor (float64 so that inverses stay exact)."""
    t = torch.as_tensor(h, dtype=torch.float64, device=device)
    if t.ndim == 2:
        t = t[None]
    if t.ndim != 3 or t.shape[-2:] != (3, 3):
        raise ValueError(f"expected a (3, 3) or (B, 3, 3) homography, got shape {tuple(t.shape)}")
    return t


def _pixel_grid(height: int, width: int, device: torch.device) -> torch.Tensor:
    """(height * width, 3) float64 homogeneous pixel centres, row-major."""
    ys, xs = torch.meshgrid(
        torch.arange(height, dtype=torch.float64, device=device),
        torch.arange(width, dtype=torch.float64, device=device),
        indexing="ij",
    )
    return torch.stack([xs.reshape(-1), ys.reshape(-1), torch.ones_like(xs).reshape(-1)], -1)


def _source_coords(h: torch.Tensor, height: int, width: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Source locations H^-1 x of every output pixel centre.

    Args:
        h: (B, 3, 3) float64 source -> output homographies.
    Returns:
        xy: (B, height, width, 2) float64 source pixel coordinates;
        front: (B, height, width) bool, False where the point maps through the line at infinity.
    """
    h_inv = torch.linalg.inv(h)
    src = torch.einsum("bij,nj->bni", h_inv, _pixel_grid(height, width, h.device))
    w = src[..., 2]
    front = w > _W_EPS
    xy = src[..., :2] / torch.where(front, w, torch.ones_like(w))[..., None]
    # Points behind the line at infinity are sent far outside so that sampling gives padding.
    xy = torch.where(front[..., None], xy, torch.full_like(xy, -1e6))
    return xy.reshape(-1, height, width, 2), front.reshape(-1, height, width)


def warp_images(
    images: torch.Tensor,
    H: torch.Tensor | np.ndarray,
    out_size: tuple[int, int] | None = None,
    mode: str = "bilinear",
) -> torch.Tensor:
    """Warp images A into the frame of B = H(A): output pixel x_B samples A at H^-1 x_B (zeros outside).

    Args:
        images: (B, C, H, W) float images (a batch of 1 is broadcast against B homographies).
        H: (3, 3) or (B, 3, 3) source -> output homographies (a single one is broadcast over the batch).
        out_size: (H', W') of the output; defaults to the input size.
        mode: ``grid_sample`` interpolation, 'bilinear' or 'nearest'.
    Returns:
        (B, C, H', W') warped images, same dtype as ``images``.
    """
    h = _as_batched_h(H, images.device)
    n_img, n_h = images.shape[0], h.shape[0]
    if n_img != n_h:
        if n_img == 1:
            images = images.expand(n_h, *images.shape[1:])
        elif n_h == 1:
            h = h.expand(n_img, 3, 3)
        else:
            raise ValueError(f"batch sizes differ: {n_img} images vs {n_h} homographies")
    src_h, src_w = images.shape[-2:]
    out_h, out_w = out_size if out_size is not None else (src_h, src_w)
    xy, _ = _source_coords(h, out_h, out_w)
    # Exact pixel-centre -> normalised map for align_corners=False.
    scale = torch.tensor([src_w, src_h], dtype=torch.float64, device=images.device)
    grid = (2.0 * xy + 1.0) / scale - 1.0
    grid = grid.clamp(-1e4, 1e4)  # keep far-away samples finite in float32
    return F.grid_sample(images, grid.to(images.dtype), mode=mode, padding_mode="zeros", align_corners=False)


def warp_points(points: torch.Tensor | np.ndarray, H: torch.Tensor | np.ndarray) -> torch.Tensor | np.ndarray:
    """Map points by homographies: p' ~ H p.

    Args:
        points: (N, 2) or (B, N, 2) (x, y) pixels, numpy or torch.
        H: (3, 3) or (B, 3, 3); batches broadcast (a single H or a single point set is shared).
    Returns:
        Warped points of the broadcast shape ((N, 2) when both inputs are unbatched or B == 1 with (N, 2)
        points), same type and dtype as ``points``. Points on the line at infinity come back inf/nan.
    """
    is_np = isinstance(points, np.ndarray)
    p = torch.as_tensor(points)
    out_dtype = p.dtype if p.is_floating_point() else torch.float32
    h = _as_batched_h(H, p.device)
    unbatched = p.ndim == 2 and (torch.as_tensor(H).ndim == 2 or h.shape[0] == 1)
    p64 = p.to(torch.float64)
    if p64.ndim == 2:
        p64 = p64[None]
    if p64.ndim != 3 or p64.shape[-1] != 2:
        raise ValueError(f"expected (N, 2) or (B, N, 2) points, got shape {tuple(p.shape)}")
    ph = torch.cat([p64, torch.ones_like(p64[..., :1])], -1)
    q = torch.einsum("bij,bnj->bni", h, ph.expand(max(h.shape[0], ph.shape[0]), -1, -1))
    out = (q[..., :2] / q[..., 2:]).to(out_dtype)
    if unbatched:
        out = out[0]
    return out.numpy() if is_np else out


def valid_mask(
    H: torch.Tensor | np.ndarray,
    height: int,
    width: int,
    erode: int = 0,
    src_size: tuple[int, int] | None = None,
) -> torch.Tensor:
    """Pixels of the warped image whose source location H^-1 x lies inside the source image extent.

    Inside means within [-0.5, W - 0.5] x [-0.5, H - 0.5] (the area covered by source pixels) and in front of
    the line at infinity. ``erode`` > 0 additionally drops pixels within ``erode`` pixels (square window) of
    an invalid pixel, removing the band where bilinear sampling mixes in the zero padding; the frame of the
    output image itself is not treated as invalid.

    Args:
        H: (3, 3) or (B, 3, 3) source -> warped homographies.
        height, width: size of the warped image.
        erode: erosion radius in pixels.
        src_size: (H, W) of the source image; defaults to (height, width).
    Returns:
        (B, 1, height, width) float32 mask of 0/1 on H's device.
    """
    h = _as_batched_h(H, H.device if isinstance(H, torch.Tensor) else None)
    src_h, src_w = src_size if src_size is not None else (height, width)
    xy, front = _source_coords(h, height, width)
    tol = 1e-6  # corners of an artifact-free patch sit exactly on the extent
    x, y = xy[..., 0], xy[..., 1]
    inside = front & (x >= -0.5 - tol) & (x <= src_w - 0.5 + tol) & (y >= -0.5 - tol) & (y <= src_h - 0.5 + tol)
    mask = inside[:, None].to(torch.float32)
    if erode > 0:
        # Dilate the invalid set; zero padding keeps the frame border valid.
        invalid = F.max_pool2d(1.0 - mask, 2 * erode + 1, stride=1, padding=erode)
        mask = 1.0 - invalid
    return mask
