"""KITTI odometry on-disk layout: one writer (rendered data) and one loader (rendered or real).

Layout under a dataset root::

    sequences/XX/image_2/000000.png ...   colour images of the left camera
    sequences/XX/image_3/000000.png ...   colour images of the right camera (optional; any subset
                                          of the frames: the stereo pairs of the cache)
    sequences/XX/calib.txt                rows 'P0: ...' .. 'P3: ...' (3x4 projections, 12 numbers)
    sequences/XX/times.txt                one timestamp (seconds) per image
    poses/XX.txt                          camera-0 camera-to-world 3x4 poses, one row per image

KITTI's poses are those of camera 0; camera 2 sits at ``P2 = K [I | t]``. The loader returns
camera-2 poses ``T_w_c2 = T_w_c0 [I | -t]`` so relative poses match the images. The renderer
writes ``P0 = P2 = K [I | 0]``, for which both coincide. ApolloScape converted to this layout
is read the same way.

A stereo pair is camera 2 and camera 3 at one frame: rectified (same ``K``, no rotation), so
``X3 = X2 + (t3 - t2)`` for ``P_i = K [I | t_i]`` (KITTI: about 0.54 m sideways,
:attr:`KittiSequence.stereo_t`). The renderer writes ``P3 = K [I | (-b, 0, 0)]``: camera 3 sits
``b`` metres to the right of camera 2.
"""
from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import cv2
import numpy as np

from deepfepe.paths import has_stereo_pairs
from deepfepe.sequences.kitti_poses import KittiFormatError, read_kitti_poses, write_kitti_poses
from deepfepe.errors import KittiLayoutError  # noqa: F401  (raised here; defined apart for the CLI)




def calib_lines(K: np.ndarray, right_baseline: float = 0.0) -> str:
    """calib.txt text for a pinhole camera at the origin (P0 = P1 = P2 = K [I | 0]) and a right
    camera ``right_baseline`` metres to its right (P3 = K [I | (-b, 0, 0)]; b = 0 puts it at the
    origin too)."""
    def row(t: np.ndarray) -> str:  # P = K [I | t] = [K | K t]
        return " ".join(f"{v:.12e}" for v in np.hstack([K, K @ np.asarray(t, float).reshape(3, 1)]).ravel())
    origin, right = row(np.zeros(3)), row(np.array([-float(right_baseline), 0.0, 0.0]))
    return "".join(f"P{i}: {origin if i < 3 else right}\n" for i in range(4))


def read_calib(path: Path, camera: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """Intrinsics K (3, 3) and camera offset t (3,) of ``P<camera> = K [I | t]`` in calib.txt."""
    if not path.is_file():
        raise KittiLayoutError(f"missing calibration file {path} (expected rows 'P0:' .. 'P3:' of 12 numbers)")
    rows: dict[str, np.ndarray] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if ":" not in line:
            continue
        key, vals = line.split(":", 1)
        try:
            arr = np.array([float(v) for v in vals.split()])
        except ValueError:
            raise KittiLayoutError(f"{path}:{n}: non-numeric value in row {key!r}") from None
        rows[key.strip()] = arr
    key = f"P{camera}"
    if key not in rows or rows[key].size != 12:
        raise KittiLayoutError(f"{path}: row {key!r} with 12 numbers not found (rows: {sorted(rows)})")
    P = rows[key].reshape(3, 4)
    K = P[:, :3]
    if abs(K[2, 2]) < 1e-12 or abs(K[1, 0]) > 1e-9 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise KittiLayoutError(f"{path}: {key} is not of the form K [I | t] with upper-triangular K")
    t = np.linalg.solve(K, P[:, 3])
    return K / K[2, 2], t


@dataclass
class KittiSequence:
    """One sequence of a KITTI-layout dataset.

    Attributes:
        root: dataset root; seq: sequence id ('09').
        K: (3, 3) intrinsics of camera 2; poses: (N, 4, 4) camera-2 camera-to-world poses.
        image_paths: N image files; image_size: (height, width), the same for every image.
        stereo_t: (3,) ``t3 - t2``: a point in camera 2 is at ``X + stereo_t`` in camera 3 (the
            right camera of the same frame; no rotation between the two).
        K_right: (3, 3) intrinsics of camera 3.
    """

    root: Path
    seq: str
    K: np.ndarray
    poses: np.ndarray
    image_paths: list[Path]
    image_size: tuple[int, int]
    stereo_t: np.ndarray
    K_right: np.ndarray

    def __len__(self) -> int:
        return len(self.image_paths)

    def image(self, i: int) -> np.ndarray:
        """Image i as (H, W, 3) uint8 RGB."""
        return read_image(self.image_paths[i])

    def right_image_path(self, i: int) -> Path:
        """Where the right camera's (camera 3's) image of frame i is (it may not exist)."""
        return self.root / "sequences" / self.seq / "image_3" / self.image_paths[i].name

    def right_image(self, i: int) -> np.ndarray:
        """The right camera's image of frame i as (H, W, 3) uint8 RGB (a clear error if missing)."""
        img = read_image(self.right_image_path(i))
        if img.shape[:2] != self.image_size:
            raise KittiLayoutError(f"{self.right_image_path(i)} is {img.shape[1]}x{img.shape[0]}, the left images "
                                   f"{self.image_size[1]}x{self.image_size[0]}")
        return img


def stereo_frames(stereo: Mapping[str, Any] | None, split: str, n_frames: int, step: int | None = None) -> list[int]:
    """The frames of a sequence of ``split`` with a stereo pair (cameras 2 and 3): every
    ``step``-th from 0 where :func:`deepfepe.paths.has_stereo_pairs`, none otherwise.

    ``step``: None for ``frame_step``, every frame that has one (the renderer's right camera, the
    end-to-end adaptations' train caches); a cache stage's ``cache_frame_step`` (a multiple of
    ``frame_step``, so a subset) for the sparser share its caches keep, 0 for none."""
    if not has_stereo_pairs(stereo, split):
        return []
    step = int(stereo["frame_step"] if step is None else step)
    return list(range(0, int(n_frames), step)) if step else []


def read_image(path: Path) -> np.ndarray:
    """An image file as (H, W, 3) uint8 RGB, with a clear error when it cannot be decoded."""
    path = Path(path)
    if not path.is_file():
        raise KittiLayoutError(f"missing image {path}")
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise KittiLayoutError(f"cannot decode image {path} (truncated or not an image); re-render or re-copy it")
    return img[..., ::-1].copy()


def load_sequence(root: str | Path, seq: str, check_images: bool = True) -> KittiSequence:
    """Load one sequence, checking that calib, poses and images agree.

    Args:
        root: dataset root (contains ``sequences/`` and ``poses/``).
        seq: sequence id.
        check_images: read every image header to check that all sizes agree.
    Raises:
        KittiLayoutError: a file is missing, or counts / sizes disagree (message names the path).
    """
    root = Path(root)
    sdir = root / "sequences" / seq
    if not sdir.is_dir():
        raise KittiLayoutError(f"missing sequence folder {sdir}")
    K, t2 = read_calib(sdir / "calib.txt", camera=2)
    K_right, t3 = read_calib(sdir / "calib.txt", camera=3)
    pose_file = root / "poses" / f"{seq}.txt"
    if not pose_file.is_file():
        raise KittiLayoutError(f"missing ground-truth poses {pose_file}")
    try:
        poses0 = read_kitti_poses(pose_file)
    except KittiFormatError as exc:
        raise KittiLayoutError(str(exc)) from None
    img_dir = sdir / "image_2"
    if not img_dir.is_dir():
        raise KittiLayoutError(f"missing image folder {img_dir}")
    paths = sorted(img_dir.glob("*.png"))
    if not paths:
        raise KittiLayoutError(f"no .png images in {img_dir}")
    if len(paths) != len(poses0):
        raise KittiLayoutError(f"{pose_file} has {len(poses0)} poses but {img_dir} has {len(paths)} images")
    times = sdir / "times.txt"
    if times.is_file():
        n_t = sum(1 for line in times.read_text().splitlines() if line.strip())
        if n_t != len(paths):
            raise KittiLayoutError(f"{times} has {n_t} timestamps but {img_dir} has {len(paths)} images")
    size = None
    if check_images:
        for p in paths:
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise KittiLayoutError(f"cannot decode image {p} (truncated or not an image)")
            if size is None:
                size = img.shape[:2]
            elif img.shape[:2] != size:
                raise KittiLayoutError(f"mixed image sizes in {img_dir}: {paths[0].name} is {size[1]}x{size[0]}, {p.name} is {img.shape[1]}x{img.shape[0]}")
    else:
        size = read_image(paths[0]).shape[:2]
    T_c0_c2 = np.eye(4)
    T_c0_c2[:3, 3] = -t2
    return KittiSequence(root, seq, K, poses0 @ T_c0_c2, paths, (int(size[0]), int(size[1])), t3 - t2, K_right)


def write_sequence(root: str | Path, seq: str, images: Iterable[np.ndarray], K: np.ndarray, poses: np.ndarray, fps: float = 10.0,
                   times: Sequence[float] | None = None, right_images: Iterable[tuple[int, np.ndarray]] = (),
                   right_baseline: float = 0.0) -> None:
    """Write one sequence in KITTI layout, atomically.

    Images go to a temporary folder beside the target that is renamed into place only after
    every file is written, so an interrupted run never leaves a half sequence that looks done.
    The pose file is written last (it is the marker of completion).

    Args:
        images: iterable of (H, W, 3) uint8 RGB, one per pose.
        K: (3, 3) intrinsics; poses: (N, 4, 4) camera-to-world.
        times: (N,) timestamps in seconds for times.txt; default ``i / fps``.
        right_images: (frame index, (H, W, 3) uint8 RGB) of the right camera, for any frames.
        right_baseline: metres from the left camera to the right one (calib.txt's P3).
    """
    root = Path(root)
    sdir = root / "sequences" / seq
    tmp = root / "sequences" / f".{seq}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "image_2").mkdir(parents=True)
    try:
        n = 0
        for i, img in enumerate(images):
            if not cv2.imwrite(str(tmp / "image_2" / f"{i:06d}.png"), np.ascontiguousarray(img[..., ::-1])):
                raise OSError(f"could not write image {i} of sequence {seq} under {tmp}")
            n += 1
        if n != len(poses):
            raise ValueError(f"sequence {seq}: {n} images for {len(poses)} poses")
        for i, img in right_images:
            if not 0 <= int(i) < n:
                raise ValueError(f"sequence {seq}: right image of frame {i}, which is not one of its {n} frames")
            (tmp / "image_3").mkdir(exist_ok=True)
            if not cv2.imwrite(str(tmp / "image_3" / f"{int(i):06d}.png"), np.ascontiguousarray(img[..., ::-1])):
                raise OSError(f"could not write right image {i} of sequence {seq} under {tmp}")
        (tmp / "calib.txt").write_text(calib_lines(K, right_baseline))
        stamps = [i / fps for i in range(n)] if times is None else list(times)
        if len(stamps) != n:
            raise ValueError(f"sequence {seq}: {len(stamps)} timestamps for {n} images")
        (tmp / "times.txt").write_text("".join(f"{t:.6e}\n" for t in stamps))
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    pose_file = root / "poses" / f"{seq}.txt"
    if pose_file.exists():
        pose_file.unlink()
    if sdir.exists():
        shutil.rmtree(sdir)
    os.replace(tmp, sdir)
    pose_file.parent.mkdir(parents=True, exist_ok=True)
    write_kitti_poses(pose_file, poses)
