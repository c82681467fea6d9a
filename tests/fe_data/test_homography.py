"""Homography sampler bounds and exactness of the pixel-centre warps (against OpenCV)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from deepfepe.fe_data.homography import (
    sample_homographies,
    valid_mask,
    warp_images,
    warp_points,
)

HEIGHT, WIDTH = 48, 64


def _extent_corners(height: int, width: int) -> np.ndarray:
    """(4, 2) corners of the pixel extent, ordered like the sampler's patch (TL, BL, BR, TR)."""
    return np.array([[-0.5, -0.5], [-0.5, height - 0.5], [width - 0.5, height - 0.5], [width - 0.5, -0.5]])


def _patches(hs: np.ndarray, height: int, width: int) -> np.ndarray:
    """(n, 4, 2) source-image patch shown by each warped image: H^-1 of the warped image's extent corners."""
    return np.stack([warp_points(_extent_corners(height, width), np.linalg.inv(h)) for h in hs])


def _smooth_image(height: int, width: int) -> np.ndarray:
    yy, xx = np.mgrid[0:height, 0:width].astype(np.float64)
    img = 0.5 + 0.2 * np.sin(xx / 9.0 + 0.3) + 0.2 * np.cos(yy / 7.0 + xx / 23.0)
    return img.astype(np.float32)


def _textured_image(height: int, width: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    img = cv2.GaussianBlur(rng.random((height, width)).astype(np.float32), (0, 0), 1.0)
    return (img - img.min()) / (img.max() - img.min())


# --------------------------------------------------------------------------------------------- sampler
@pytest.fixture(scope="module")
def sampled() -> np.ndarray:
    return sample_homographies(np.random.default_rng(0), 500, HEIGHT, WIDTH, identity_first=False)


def test_identity_first_is_exact() -> None:
    hs = sample_homographies(np.random.default_rng(1), 4, HEIGHT, WIDTH, identity_first=True)
    assert hs.shape == (4, 3, 3)
    assert np.array_equal(hs[0], np.eye(3))
    assert not np.allclose(hs[1], np.eye(3))


def test_sampler_is_deterministic() -> None:
    a = sample_homographies(np.random.default_rng(7), 5, HEIGHT, WIDTH)
    b = sample_homographies(np.random.default_rng(7), 5, HEIGHT, WIDTH)
    assert np.array_equal(a, b)


def test_no_artifacts_patch_inside_source(sampled: np.ndarray) -> None:
    # H maps source -> warped; the warped image shows the source quad H^-1(warped extent), which must lie in
    # the source extent [-0.5, W-0.5] x [-0.5, H-0.5]. The quad is convex, so its corners suffice.
    patches = _patches(sampled, HEIGHT, WIDTH)
    tol = 1e-6
    assert patches[..., 0].min() >= -0.5 - tol and patches[..., 0].max() <= WIDTH - 0.5 + tol
    assert patches[..., 1].min() >= -0.5 - tol and patches[..., 1].max() <= HEIGHT - 0.5 + tol
    # Pixel-wise: every warped pixel comes from inside the source.
    assert valid_mask(torch.from_numpy(sampled), HEIGHT, WIDTH).min().item() == 1.0
    # And the sampler is not trivial: the patches vary.
    assert patches.std(axis=0).min() > 1.0


def test_allow_artifacts_leaves_the_image() -> None:
    hs = sample_homographies(np.random.default_rng(0), 200, HEIGHT, WIDTH, identity_first=False, allow_artifacts=True)
    patches = _patches(hs, HEIGHT, WIDTH)
    outside = (patches[..., 0] < -0.5 - 1e-6) | (patches[..., 0] > WIDTH - 0.5 + 1e-6)
    assert outside.any(axis=1).mean() > 0.2


def _patch_angles(hs: np.ndarray) -> np.ndarray:
    # The perspective step moves both left corners by the same dx and +-dy (likewise right), so the line from
    # the left-edge midpoint to the right-edge midpoint stays horizontal until the rotation step; its angle in
    # normalised coordinates is the sampled rotation.
    unit = (_patches(hs, HEIGHT, WIDTH) + 0.5) / np.array([WIDTH, HEIGHT])
    d = unit[:, 2:].mean(1) - unit[:, :2].mean(1)
    return np.arctan2(d[:, 1], d[:, 0])


@pytest.mark.parametrize("max_angle", [np.pi / 2, np.pi / 6])
def test_rotation_angles_within_bounds(max_angle: float) -> None:
    hs = sample_homographies(np.random.default_rng(3), 500, HEIGHT, WIDTH, identity_first=False, max_angle=max_angle)
    angles = _patch_angles(hs)
    assert np.abs(angles).max() <= max_angle + 1e-9
    # Each angle is one of the n_angles candidates (or the 0 fallback).
    grid = np.concatenate([[0.0], np.linspace(-max_angle, max_angle, 25)])
    assert np.abs(angles[:, None] - grid[None]).min(axis=1).max() < 1e-6
    assert np.unique(np.round(angles, 6)).size >= 3


def test_scales_truncated_at_two_sigma() -> None:
    # Scaling only, unfiltered: scale ~ N(1, (amp/2)^2) truncated at 2 sigma -> within [1 - amp, 1 + amp].
    amp = 0.2
    hs = sample_homographies(
        np.random.default_rng(4), 500, HEIGHT, WIDTH, identity_first=False, translation=False, rotation=False,
        perspective=False, allow_artifacts=True, scaling_amplitude=amp,
    )
    unit = (_patches(hs, HEIGHT, WIDTH) + 0.5) / np.array([WIDTH, HEIGHT])
    scales = (unit[:, 2, 0] - unit[:, 1, 0]) / 0.85
    assert scales.min() >= 1 - amp - 1e-9 and scales.max() <= 1 + amp + 1e-9
    assert abs(scales.mean() - 1.0) < 0.01 and 0.07 < scales.std() < 0.1  # truncated std = 0.88 * amp / 2
    # Centred patch: no translation was applied.
    assert np.allclose(unit.mean(1), 0.5)


# --------------------------------------------------------------------------------------------- warping
@pytest.fixture(scope="module")
def warps() -> np.ndarray:
    return sample_homographies(np.random.default_rng(5), 6, HEIGHT, WIDTH, identity_first=False)


def test_warp_points_roundtrip(warps: np.ndarray) -> None:
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, [WIDTH, HEIGHT], (50, 2))
    for h in warps:
        back = warp_points(warp_points(pts, h), np.linalg.inv(h))
        assert back.shape == pts.shape and isinstance(back, np.ndarray)
        assert np.abs(back - pts).max() < 1e-4
    # Batched torch version, float32 in -> float32 out.
    tp = torch.from_numpy(np.broadcast_to(pts, (len(warps), 50, 2)).copy()).float()
    th = torch.from_numpy(warps)
    out = warp_points(warp_points(tp, th), torch.linalg.inv(th))
    assert out.shape == tp.shape and out.dtype == torch.float32
    assert (out - tp).abs().max().item() < 1e-4
    # Shared point set broadcast against a batch of homographies.
    assert warp_points(torch.from_numpy(pts), th).shape == (len(warps), 50, 2)


def test_warp_images_matches_opencv(warps: np.ndarray) -> None:
    # cv2.warpPerspective(src, H) samples src at H^-1 x with integer pixel centres: the same convention.
    img = _textured_image(HEIGHT, WIDTH)
    out = warp_images(torch.from_numpy(img)[None, None].expand(len(warps), 1, -1, -1), torch.from_numpy(warps))
    masks = valid_mask(torch.from_numpy(warps), HEIGHT, WIDTH, erode=1)
    for i, h in enumerate(warps):
        ref = cv2.warpPerspective(img, h, (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR)
        m = masks[i, 0].numpy() > 0
        assert m.mean() > 0.8
        assert np.abs(out[i, 0].numpy() - ref)[m].max() < 1e-3


def test_half_pixel_error_would_be_caught(warps: np.ndarray) -> None:
    # The check above is discriminative: the align_corners-style convention (pixel corners at integers)
    # differs from OpenCV by far more than 1e-3 on the same texture.
    img = _textured_image(HEIGHT, WIDTH)
    shift = np.array([[1, 0, 0.5], [0, 1, 0.5], [0, 0, 1.0]])
    h = warps[0]
    wrong = cv2.warpPerspective(img, shift @ h @ np.linalg.inv(shift), (WIDTH, HEIGHT), flags=cv2.INTER_LINEAR)
    out = warp_images(torch.from_numpy(img)[None, None], h)[0, 0].numpy()
    m = valid_mask(h, HEIGHT, WIDTH, erode=1)[0, 0].numpy() > 0
    assert np.abs(out - wrong)[m].max() > 1e-2


def test_warp_then_inverse_restores_image(warps: np.ndarray) -> None:
    img = torch.from_numpy(_smooth_image(HEIGHT, WIDTH))[None, None]
    for h in warps:
        back = warp_images(warp_images(img, h), np.linalg.inv(h))
        # Interior: source pixels that land inside the warped image, away from its border, and off the
        # source's own 1-pixel frame (there the first warp's bilinear taps reach into the zero padding).
        m = valid_mask(np.linalg.inv(h), HEIGHT, WIDTH, erode=2)[0, 0] > 0
        m[[0, -1], :] = False
        m[:, [0, -1]] = False
        assert m.float().mean().item() > 0.5
        assert (back - img)[0, 0][m].abs().max().item() < 0.02


def test_bright_pixel_lands_on_warped_point(warps: np.ndarray) -> None:
    for h in warps:
        for p in [(20, 15), (40, 30), (31, 24)]:
            img = torch.zeros(1, 1, HEIGHT, WIDTH)
            img[0, 0, p[1], p[0]] = 1.0
            out = warp_images(img, h)[0, 0].numpy()
            yy, xx = np.mgrid[0:HEIGHT, 0:WIDTH]
            centroid = np.array([(out * xx).sum(), (out * yy).sum()]) / out.sum()
            pred = warp_points(np.array([p], np.float64), h)[0]
            assert np.linalg.norm(centroid - pred) < 0.5


def test_identity_and_integer_shift_are_exact() -> None:
    img = torch.from_numpy(_textured_image(HEIGHT, WIDTH))[None, None]
    assert (warp_images(img, np.eye(3)) - img).abs().max().item() < 1e-5
    shift = np.array([[1, 0, 5.0], [0, 1, -3.0], [0, 0, 1]])  # x_B = x_A + 5, y_B = y_A - 3
    out = warp_images(img, shift, mode="nearest")
    assert torch.equal(out[..., : HEIGHT - 3, 5:], img[..., 3:, : WIDTH - 5])
    assert out[..., :, :5].abs().max().item() == 0.0


def test_valid_mask_translation_and_erosion() -> None:
    shift = torch.tensor([[1, 0, 10.0], [0, 1, 0], [0, 0, 1]])  # warped column x comes from x - 10
    m = valid_mask(shift, HEIGHT, WIDTH)[0, 0]
    assert m.shape == (HEIGHT, WIDTH) and m.dtype == torch.float32
    assert m[:, :10].max().item() == 0.0 and m[:, 10:].min().item() == 1.0
    e = valid_mask(shift, HEIGHT, WIDTH, erode=2)[0, 0]
    # Erosion eats 2 columns next to the invalid band, not the frame of the image.
    assert e[:, :12].max().item() == 0.0 and e[:, 12:].min().item() == 1.0
    assert valid_mask(np.eye(3), HEIGHT, WIDTH, erode=3).min().item() == 1.0


def test_batch_broadcast_and_out_size(warps: np.ndarray) -> None:
    img = torch.from_numpy(_textured_image(HEIGHT, WIDTH))[None, None]
    many = warp_images(img, torch.from_numpy(warps))
    assert many.shape == (len(warps), 1, HEIGHT, WIDTH)
    for i, h in enumerate(warps):
        assert torch.allclose(many[i], warp_images(img, h)[0], atol=1e-6)
    assert warp_images(img.repeat(3, 2, 1, 1), warps[0]).shape == (3, 2, HEIGHT, WIDTH)
    small = warp_images(img, np.eye(3), out_size=(20, 30))
    assert torch.allclose(small, img[..., :20, :30], atol=1e-5)
