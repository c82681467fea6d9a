"""The extraction scale (deepfepe.features.scaling and its use by SuperPointExtractor / EndToEnd):
pixel-centre maps against closed forms and OpenCV, and keypoints that come back to frame pixels."""
from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

from deepfepe.features.matching import SuperPointExtractor
from deepfepe.features.scaling import resize_images, scaled_pixels, scaled_size, to_frame, to_scaled
from deepfepe.features.superpoint import SuperPoint

EXTRACT = {"nms_radius": 4, "threshold": 0.0, "border": 4, "top_k": 0, "max_distance": 1.0, "softargmax": True}


def test_maps_are_inverse_and_match_the_pixel_centre_convention():
    xy = torch.tensor([[0.0, 0.0], [415.0, 127.0], [12.25, 3.5]])
    up = to_scaled(xy, (128, 416), (256, 832))
    torch.testing.assert_close(up, 2 * xy + 0.5)  # x' = (x + 0.5) 2 - 0.5
    torch.testing.assert_close(to_frame(up, (128, 416), (256, 832)), xy)
    odd = to_scaled(xy, (128, 416), (200, 650))
    torch.testing.assert_close(to_frame(odd, (128, 416), (200, 650)), xy)
    assert scaled_size(128, 416, 2.0) == (256, 832) and scaled_size(128, 416, 1.5) == (192, 624)
    assert scaled_pixels(4, 2.0) == 8 and scaled_pixels(4, 1.0) == 4
    with pytest.raises(ValueError):
        scaled_size(128, 416, 0.0)


@pytest.mark.parametrize("scale", [2.0, 1.5])
def test_resized_content_lands_where_the_map_says(scale):
    """A Gaussian blob at a sub-pixel position, resized by torch (and by cv2.resize as the reference
    sampler): its centroid maps back to the drawn position within 0.02 px."""
    h, w = 64, 96
    x0, y0 = 40.3, 21.7
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.exp(-((xx - x0) ** 2 + (yy - y0) ** 2) / (2 * 3.0 ** 2))
    hw = scaled_size(h, w, scale)
    big = resize_images(torch.from_numpy(img)[None, None], hw)[0, 0].numpy()
    ref = cv2.resize(img, (hw[1], hw[0]), interpolation=cv2.INTER_LINEAR)
    np.testing.assert_allclose(big, ref, atol=1e-6)
    YY, XX = np.mgrid[0:hw[0], 0:hw[1]].astype(np.float64)
    c = torch.tensor([[(big * XX).sum(), (big * YY).sum()]]) / big.sum()
    back = to_frame(c, (h, w), hw)[0].numpy()
    np.testing.assert_allclose(back, [x0, y0], atol=0.02)


def test_scaled_extractor_keypoints_follow_a_known_shift():
    """Scale 2: an image and the same image shifted by (4, 8) frame pixels (one 8-pixel cell of the
    resized image horizontally, two vertically, so a stride-8 network sees the same content one cell
    over) give the same interior keypoints, moved by the shift, within 0.1 px. (Greedy NMS over an
    untrained network's dense response chains across the image, so some keypoints move; a wrong
    pixel-centre map would move all of them by 0.25 px or more.)"""
    torch.manual_seed(0)
    net = SuperPoint(width=0.25)
    rng = np.random.default_rng(0)
    base = cv2.GaussianBlur((rng.random((112, 176)) * 255).astype(np.float32), (0, 0), 1.5)
    base = cv2.normalize(base, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    dx, dy = 4, 8
    a = base[16:80, 16:144]
    b = base[16 - dy:80 - dy, 16 - dx:144 - dx]  # content of a appears (dx, dy) further right / down in b
    ex = SuperPointExtractor(net, {**EXTRACT, "scale": 2.0})
    ka, kb = ex.detect(a), ex.detect(b)
    assert len(ka.xy) > 20
    assert ka.xy.max(0)[0] < a.shape[1] and ka.xy.max(0)[1] < a.shape[0], "keypoints are in frame pixels"
    inner = lambda p: (p[:, 0] > 16) & (p[:, 0] < a.shape[1] - 16) & (p[:, 1] > 16) & (p[:, 1] < a.shape[0] - 16)
    moved = ka.xy[inner(ka.xy)] + np.array([dx, dy], np.float32)
    d = np.linalg.norm(moved[:, None] - kb.xy[None], axis=-1).min(1)
    assert len(moved) > 10 and np.median(d) < 0.01 and np.mean(d < 0.1) > 0.4, d
    # Scale 1 keeps the previous behaviour: the same keypoints as the unscaled extractor.
    one = SuperPointExtractor(net, {**EXTRACT, "scale": 1.0}).detect(a)
    plain = SuperPointExtractor(net, EXTRACT).detect(a)
    np.testing.assert_array_equal(one.xy, plain.xy)
