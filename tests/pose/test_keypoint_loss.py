"""The end-to-end keypoint loss (deepfepe.pose.losses.keypoint_epipolar_loss).

References: epipolar lines from cv2.computeCorrespondEpilines on F = K^-T [t]x R K^-1 built here in
numpy, finite differences (torch.autograd.gradcheck).
"""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from deepfepe.pose.losses import keypoint_epipolar_loss
from tests.test_deepf import make_batch


def _cv_distance(b: dict, i: int) -> np.ndarray:
    """Symmetric epipolar distance (pixels) of pair i's matches from OpenCV's epipolar lines."""
    K, R, t = (b[k][i].double().numpy() for k in ("K", "R", "t"))
    tx = np.array([[0, -t[2], t[1]], [t[2], 0, -t[0]], [-t[1], t[0], 0]])
    F = np.linalg.inv(K).T @ tx @ R @ np.linalg.inv(K)
    x1, x2 = b["pts1"][i].double().numpy(), b["pts2"][i].double().numpy()
    l2 = cv2.computeCorrespondEpilines(x1.reshape(-1, 1, 2), 1, F).reshape(-1, 3)  # lines in image 2, a^2 + b^2 = 1
    l1 = cv2.computeCorrespondEpilines(x2.reshape(-1, 1, 2), 2, F).reshape(-1, 3)
    return np.abs((l2[:, :2] * x2).sum(1) + l2[:, 2]) + np.abs((l1[:, :2] * x1).sum(1) + l1[:, 2])


@pytest.fixture()
def batch() -> dict[str, torch.Tensor]:
    """Two pairs of 40 matches: the scene's inliers, offset along x in image 2 by 0..3 px, and its outliers."""
    b = make_batch(seed=5, batch=2, n=40)
    gen = torch.Generator().manual_seed(0)
    b["pts2"] = b["pts2"] + torch.stack([3.0 * torch.rand(2, 40, generator=gen), torch.zeros(2, 40)], -1)
    b["valid"][1, 32:] = False
    return b


def _loss(b: dict, threshold: float, pts1=None, pts2=None) -> torch.Tensor:
    return keypoint_epipolar_loss(b["pts1"] if pts1 is None else pts1, b["pts2"] if pts2 is None else pts2, b["valid"],
                                  b["K"], b["K"], b["R"], b["t"], threshold)


@pytest.mark.parametrize("threshold", [0.5, 2.0, 1.0e6])
def test_value_is_the_mean_opencv_distance_of_the_matches_under_the_threshold(batch, threshold):
    d = [_cv_distance(batch, i)[batch["valid"][i].numpy()] for i in range(2)]
    d = np.concatenate(d)
    keep = d < threshold
    assert 0 < keep.sum() < len(d) or threshold > 1e5, "the cases mix kept and dropped matches"
    np.testing.assert_allclose(float(_loss(batch, threshold)), d[keep].mean(), rtol=1e-5)


def test_padding_is_ignored_whatever_it_holds(batch):
    ref = _loss(batch, 2.0)
    pts1, pts2 = batch["pts1"].clone().requires_grad_(), batch["pts2"].clone()
    with torch.no_grad():
        pts1[1, 32:] = float("nan")
        pts2[1, 32:] = 1.0e9
    loss = _loss(batch, 2.0, pts1, pts2)
    torch.testing.assert_close(loss, ref)
    loss.backward()
    assert torch.isfinite(pts1.grad).all() and (pts1.grad[1, 32:] == 0).all()


def test_gradient_matches_finite_differences_and_pulls_points_onto_their_lines(batch):
    b = {k: (v.double() if v.is_floating_point() else v) for k, v in batch.items()}
    p1, p2 = b["pts1"].clone().requires_grad_(), b["pts2"].clone().requires_grad_()
    assert torch.autograd.gradcheck(lambda a, c: _loss(b, 2.0, a, c), (p1, p2))
    loss = _loss(b, 2.0, p1, p2)
    loss.backward()
    before = _loss(b, 1.0e6).item()
    with torch.no_grad():  # a small step against the gradient lowers every kept match's distance
        stepped = _loss(b, 1.0e6, p1 - 0.05 * p1.grad / p1.grad.abs().max(), p2 - 0.05 * p2.grad / p2.grad.abs().max()).item()
    assert stepped < before
    far = torch.from_numpy(np.stack([_cv_distance(batch, i) >= 2.0 for i in range(2)]))
    assert far.any() and (p2.grad[far] == 0).all(), "matches beyond the threshold get no gradient"


def test_no_match_under_the_threshold_gives_zero_and_still_backpropagates(batch):
    pts2 = batch["pts2"].clone().requires_grad_()
    loss = _loss(batch, 1.0e-12, pts2=pts2)
    assert loss.item() == 0.0
    loss.backward()
    assert (pts2.grad == 0).all()
