"""Homography adaptation mechanics, pseudo-label extraction, and the precision gain on a noisy detector."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from deepfepe.fe_data.homography import sample_homographies
from deepfepe.features.adaptation import homography_adaptation, pseudo_labels

H, W = 120, 160
# Four filled polygons; their vertices are the true corners (well inside the image, >= 25 px apart).
POLYGONS = [
    np.array([[30, 25], [68, 32], [52, 60]]),
    np.array([[88, 22], [132, 28], [126, 55], [95, 50]]),
    np.array([[32, 72], [72, 70], [66, 98], [28, 94]]),
    np.array([[96, 68], [135, 88], [104, 98]]),
]
GT = np.concatenate(POLYGONS).astype(np.float64)  # (14, 2)


def _scene() -> torch.Tensor:
    img = np.full((H, W), 0.1, np.float32)
    for poly, value in zip(POLYGONS, [0.9, 0.7, 0.8, 0.6]):
        # Anti-aliased, sub-pixel (shift=4) edges: no staircase "corners" along slanted edges.
        cv2.fillPoly(img, [poly.astype(np.int32) * 16], float(value), lineType=cv2.LINE_AA, shift=4)
    return torch.from_numpy(img)[None, None]


def _blur(x: torch.Tensor, sigma: float = 1.5) -> torch.Tensor:
    r = int(3 * sigma)
    k = torch.exp(-torch.arange(-r, r + 1, dtype=x.dtype) ** 2 / (2 * sigma**2))
    k = k / k.sum()
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1))
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1))


def _harris(x: torch.Tensor) -> torch.Tensor:
    """(B, 1, H, W) -> (B, 1, H, W) non-negative Harris response (Sobel gradients, Gaussian window)."""
    kx = torch.tensor([[-1.0, 0, 1], [-2, 0, 2], [-1, 0, 1]]) / 8
    xp = F.pad(x, (1, 1, 1, 1), mode="replicate")
    ix, iy = F.conv2d(xp, kx.view(1, 1, 3, 3)), F.conv2d(xp, kx.t().reshape(1, 1, 3, 3))
    a, b, c = _blur(ix * ix), _blur(iy * iy), _blur(ix * iy)
    return (a * b - c * c - 0.05 * (a + b) ** 2).clamp_min(0)


class NoisyCornerDetector:
    """Saturated Harris response plus fixed-pattern noise tied to pixel positions of its input.

    The noise stands for a detector's non-repeatable responses: 1 % of pixels fire with strength 0.3..1
    (spikes that beat real corners in a single pass) plus dense uniform noise of amplitude 0.3. Because the
    pattern is fixed in the *input* frame, each warp moves it to different source pixels, so homography
    adaptation averages it down while the covariant corner response adds up.
    """

    def __init__(self, seed: int, scale: float):
        g = torch.Generator().manual_seed(seed)
        self.spikes = (torch.rand(1, 1, H, W, generator=g) < 0.01) * (0.3 + 0.7 * torch.rand(1, 1, H, W, generator=g))
        self.dense = 0.3 * torch.rand(1, 1, H, W, generator=g)
        self.scale = scale

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        # tanh saturates corners of all contrasts to ~1 (Harris grows with contrast^4).
        return torch.tanh(_harris(x) / self.scale) + self.spikes + self.dense


def _match(kp: np.ndarray, gt: np.ndarray, tol: float = 3.0) -> np.ndarray:
    """(K,) bool: keypoint i (in score order) is the first within tol px of a not yet matched true corner."""
    used: set[int] = set()
    hits = []
    for p in kp:
        d = np.linalg.norm(gt - p, axis=1)
        j = int(np.argmin(d))
        ok = bool(d[j] <= tol and j not in used)
        if ok:
            used.add(j)
        hits.append(ok)
    return np.array(hits, bool)


def _r_precision(heatmap: torch.Tensor) -> tuple[float, float]:
    """(precision among the top-N, N = #true corners, i.e. precision at recall = precision;
    precision at the rank where recall first reaches 1, 0 if it never does)."""
    kp = pseudo_labels(heatmap, nms_radius=4, threshold=0.0, top_k=0, border=4).numpy()
    hits = _match(kp, GT)
    n = len(GT)
    cum = np.cumsum(hits)
    at_full = n / (int(np.argmax(cum == n)) + 1) if cum[-1] == n else 0.0
    return float(hits[:n].mean()), at_full


@pytest.mark.parametrize(("seed", "allow_artifacts"), [(0, False), (1, False), (2, True)])
def test_adaptation_beats_single_pass(seed: int, allow_artifacts: bool) -> None:
    image = _scene()
    detector = NoisyCornerDetector(seed, scale=0.1 * float(_harris(image).max()))
    hs = sample_homographies(np.random.default_rng(seed), 30, H, W, allow_artifacts=allow_artifacts)
    heat, count = homography_adaptation(detector, image, hs, batch_size=10)
    # Compare on the same region for both: pixels seen by >= 10 of the 30 warps (a third). Near the image
    # frame only a few warps see a pixel, and an average over 1..3 warps does not suppress spikes.
    region = (count >= 10).float()
    assert count[0, 0, GT[:, 1].astype(int), GT[:, 0].astype(int)].min().item() >= 10  # all corners in it
    single_rp, single_full = _r_precision(detector(image) * region)
    adapted_rp, adapted_full = _r_precision(heat * region)
    # Measured over seeds 0-7, with and without artifacts: single pass 0.64-0.79 (spikes outrank 3-5 of
    # the 14 corners, or displace them in NMS), adapted 0.93-1.0, and 1.0 vs <= 0.79 on the seeds used here
    # (one corner = 1/14 = 0.07). Asserted: adapted >= 13/14 and at least 2 more corners found at the same
    # number of detections, which leaves one corner of slack on each side.
    assert adapted_rp >= 13 / 14 - 1e-9
    assert adapted_rp - single_rp >= 2 / 14 - 1e-9
    # At full recall the adapted ranking is also (near) clean; the single one needs many false positives
    # (or never reaches full recall).
    assert adapted_full >= 0.9 and adapted_full > single_full + 0.2


def test_identity_only_is_single_pass() -> None:
    image = _scene()
    detector = NoisyCornerDetector(0, scale=1e-4)
    heat, count = homography_adaptation(detector, image, np.eye(3)[None], batch_size=4)
    assert torch.equal(count, torch.ones_like(count))
    assert (heat - detector(image)).abs().max().item() < 1e-4


def test_covariant_detector_is_preserved_and_batching_invariant() -> None:
    yy, xx = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    smooth = (0.5 + 0.2 * torch.sin(xx / 11.0) + 0.2 * torch.cos(yy / 9.0 + xx / 31.0))[None, None]
    hs = sample_homographies(np.random.default_rng(3), 12, H, W, allow_artifacts=True)
    # The identity "detector" is exactly covariant: adaptation must return the image (up to resampling).
    heat, count = homography_adaptation(lambda x: x, smooth, hs, batch_size=5)
    assert count.min().item() >= 1 and count.max().item() <= len(hs)
    assert count.max().item() > count.min().item()
    assert (heat - smooth)[..., 2:-2, 2:-2].abs().max().item() < 0.01
    heat1, count1 = homography_adaptation(lambda x: x, smooth, hs, batch_size=1)
    assert torch.equal(count1, count)
    assert (heat1 - heat).abs().max().item() < 1e-5


def test_adaptation_rejects_bad_inputs() -> None:
    image = _scene()
    with pytest.raises(ValueError):
        homography_adaptation(lambda x: x, image.repeat(2, 1, 1, 1), np.eye(3)[None])
    with pytest.raises(ValueError):
        homography_adaptation(lambda x: x[..., :-1], image, np.eye(3)[None])


def test_pseudo_labels_nms_threshold_border_topk() -> None:
    heat = torch.zeros(1, 1, 40, 50)
    peaks = {(10, 10): 0.9, (12, 11): 0.5, (30, 20): 0.7, (40, 30): 0.3, (2, 20): 0.95, (25, 35): 0.01}
    for (x, y), v in peaks.items():
        heat[0, 0, y, x] = v
    kp = pseudo_labels(heat, nms_radius=4, threshold=0.015, top_k=600, border=4)
    assert kp.dtype == torch.float32 and kp.shape == (3, 2)
    # (12, 11) suppressed by (10, 10); (2, 20) in the border; (25, 35) below threshold; strongest first.
    assert kp.tolist() == [[10.0, 10.0], [30.0, 20.0], [40.0, 30.0]]
    assert pseudo_labels(heat[0, 0], top_k=2).tolist() == [[10.0, 10.0], [30.0, 20.0]]
    assert pseudo_labels(heat, nms_radius=1).shape == (4, 2)  # (12, 11) survives a radius-1 NMS
    assert pseudo_labels(torch.zeros(1, 1, 20, 20)).shape == (0, 2)
