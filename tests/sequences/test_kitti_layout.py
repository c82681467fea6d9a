"""The KITTI-layout writer and loader: round trip, camera-2 offset, and clear errors on bad layouts."""
from __future__ import annotations

import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest

from deepfepe.sequences.kitti import KittiLayoutError, load_sequence, read_calib, write_sequence
from deepfepe.sequences.kitti_poses import write_kitti_poses

K = np.array([[241.0, 0, 207.5], [0, 241.0, 63.5], [0, 0, 1]])


def _poses(n: int) -> np.ndarray:
    P = np.tile(np.eye(4), (n, 1, 1))
    P[:, 2, 3] = np.arange(n) * 0.8
    a = np.deg2rad(0.5) * np.arange(n)
    P[:, 0, 0], P[:, 0, 2], P[:, 2, 0], P[:, 2, 2] = np.cos(a), np.sin(a), -np.sin(a), np.cos(a)
    return P


def _images(n: int, h: int = 32, w: int = 48) -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    return [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(n)]


@pytest.fixture
def layout(tmp_path) -> Path:
    write_sequence(tmp_path, "07", _images(5), K, _poses(5))
    return tmp_path


def test_round_trip(layout):
    s = load_sequence(layout, "07")
    assert len(s) == 5 and s.image_size == (32, 48)
    np.testing.assert_array_equal(s.K, K)
    np.testing.assert_array_equal(s.poses, _poses(5))
    for i, img in enumerate(_images(5)):
        np.testing.assert_array_equal(s.image(i), img)
    assert (layout / "sequences/07/times.txt").read_text().splitlines()[1] == f"{0.1:.6e}"
    assert not list((layout / "sequences").glob(".07.tmp*"))


def test_camera2_offset_is_applied(layout):
    """Real KITTI: P2 = K [I | t]; camera-2 poses must project world points like P2 does."""
    t = np.array([0.06, -0.002, 0.003])
    P2 = K @ np.hstack([np.eye(3), t[:, None]])
    P0 = K @ np.hstack([np.eye(3), np.zeros((3, 1))])
    rows = [f"P{i}: " + " ".join(f"{v:.12e}" for v in (P2 if i == 2 else P0).ravel()) for i in range(4)]
    (layout / "sequences/07/calib.txt").write_text("\n".join(rows) + "\n")
    K2, t2 = read_calib(layout / "sequences/07/calib.txt")
    np.testing.assert_allclose(t2, t, atol=1e-12)
    s = load_sequence(layout, "07")
    X = np.array([1.0, 0.5, 12.0, 1.0])
    for i in range(len(s)):
        x_ref = P2 @ (np.linalg.inv(_poses(5)[i]) @ X)
        x_our = K2 @ (np.linalg.inv(s.poses[i]) @ X)[:3]
        np.testing.assert_allclose(x_our[:2] / x_our[2], x_ref[:2] / x_ref[2], atol=1e-9)


def test_missing_calib(layout):
    (layout / "sequences/07/calib.txt").unlink()
    with pytest.raises(KittiLayoutError, match="calib.txt"):
        load_sequence(layout, "07")


def test_fewer_poses_than_images(layout):
    write_kitti_poses(layout / "poses/07.txt", _poses(4))
    with pytest.raises(KittiLayoutError, match=r"07.txt has 4 poses but .*image_2 has 5 images"):
        load_sequence(layout, "07")


def test_mixed_image_sizes(layout):
    cv2.imwrite(str(layout / "sequences/07/image_2/000003.png"), np.zeros((30, 48, 3), np.uint8))
    with pytest.raises(KittiLayoutError, match="mixed image sizes.*000003.png"):
        load_sequence(layout, "07")


def test_corrupt_image(layout):
    p = layout / "sequences/07/image_2/000002.png"
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(KittiLayoutError, match="cannot decode image .*000002.png"):
        load_sequence(layout, "07")


def test_missing_sequence_poses_and_images(layout):
    with pytest.raises(KittiLayoutError, match="missing sequence folder .*sequences/08"):
        load_sequence(layout, "08")
    (layout / "poses/07.txt").unlink()
    with pytest.raises(KittiLayoutError, match="missing ground-truth poses .*poses/07.txt"):
        load_sequence(layout, "07")
    write_kitti_poses(layout / "poses/07.txt", _poses(5))
    shutil.rmtree(layout / "sequences/07/image_2")
    with pytest.raises(KittiLayoutError, match="missing image folder"):
        load_sequence(layout, "07")


def test_bad_calib_row(layout):
    (layout / "sequences/07/calib.txt").write_text("P0: 1 2 3\nP2: 1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(KittiLayoutError, match="'P2' with 12 numbers"):
        load_sequence(layout, "07")


def test_interrupted_write_keeps_previous_sequence(layout):
    """An error while writing leaves the earlier complete sequence in place."""

    def bad_images():
        yield _images(1)[0]
        raise RuntimeError("interrupted")

    with pytest.raises(RuntimeError):
        write_sequence(layout, "07", bad_images(), K, _poses(5))
    s = load_sequence(layout, "07")
    assert len(s) == 5
    assert not list((layout / "sequences").glob(".07.tmp*"))
