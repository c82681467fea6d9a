"""ApolloScape to the KITTI odometry layout (`deepfepe convert-apolloscape`).

ApolloScape keeps one folder per record of a road, per camera, with a pose file per record and
camera. Two layouts are read:

- self-localization (the one DeepFEPE's reference code reads, road ``Road11``)::

      <road>/image/<day>/<Record>/Camera 5/<stamp>_Camera_5.jpg
      <road>/pose/<day>/<Record>/Camera 5.txt        rows: image_name roll,pitch,yaw,x,y,z

- scene parsing::

      <road>/ColorImage/<Record>/Camera 5/<name>.jpg
      <road>/Pose/<Record>/Camera 5/pose.txt         rows: 16 numbers (4x4, row-major) image_name

Both poses map camera to world (the optical frame: x right, y down, z forward), which is the
KITTI convention (the written poses are relative to the record's first frame, KITTI's world);
Euler angles compose as R = Rz(yaw) Ry(pitch) Rx(roll). Each record becomes one
KITTI sequence (``00``, ``01``, ... in record order) with PNG images, ``calib.txt`` (the camera's
intrinsics scaled to the written size as P0 and P2), ``poses/XX.txt`` and ``times.txt`` (seconds
since the record's first frame, from the ``HHMMSSmmm`` stamp in the image names), and
``mapping.json`` maps each sequence back to its record. Images without a pose row are reported
and left out, never paired with another image's pose.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import cv2
import numpy as np

# Intrinsics (fx, fy, cx, cy) at the full 3384x2710 resolution: ApolloScape's dataset API.
CAMERAS: dict[int, tuple[float, float, float, float]] = {
    5: (2304.54786556982, 2305.875668062, 1686.23787612802, 1354.98486439791),
    6: (2300.39065314361, 2301.31478860597, 1713.21615190657, 1342.91100799715),
}
FULL_SIZE = (2710, 3384)  # (h, w) the intrinsics refer to
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png")
_STAMP = re.compile(r"(?:^|_)(\d{2})(\d{2})(\d{2})(\d{3})(?:_|$)")


class ApolloScapeError(ValueError):
    """Bad ApolloScape input: no record of the camera, unreadable pose rows, images of mixed sizes."""


@dataclass
class Record:
    """One record of one camera: its image folder, pose file and name (relative path under the image root)."""

    name: str
    images: Path
    pose_file: Path
    frames: list[Path] = field(default_factory=list)


def euler_to_rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R = Rz(yaw) Ry(pitch) Rx(roll), angles in radians (ApolloScape's convention)."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), math.sin(yaw)
    Rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    Ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    Rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


def read_pose_file(path: Path) -> dict[str, np.ndarray]:
    """{image name: (4, 4) camera-to-world} of a pose file in either layout's format.

    A row holds one image name and either 6 numbers (roll, pitch, yaw in radians, then x, y, z) or
    16 (a row-major 4x4 matrix), separated by spaces or commas; the name may come first or last.

    Raises:
        ApolloScapeError: a row with another count of numbers (file and line named).
    """
    poses: dict[str, np.ndarray] = {}
    for n, line in enumerate(path.read_text().splitlines(), 1):
        tokens = [t for t in re.split(r"[\s,]+", line.strip()) if t]
        if not tokens:
            continue
        names = [t for t in tokens if not _is_number(t)]
        nums = [float(t) for t in tokens if _is_number(t)]
        if len(names) != 1 or len(nums) not in (6, 16):
            raise ApolloScapeError(f"{path}:{n}: expected an image name and 6 (roll,pitch,yaw,x,y,z) or 16 (4x4) numbers, "
                                   f"got {line.strip()!r}")
        if len(nums) == 6:
            T = np.eye(4)
            T[:3, :3] = euler_to_rotation(*nums[:3])
            T[:3, 3] = nums[3:]
        else:
            T = np.array(nums).reshape(4, 4)
        poses[Path(names[0]).name] = T
    return poses


def _is_number(t: str) -> bool:
    try:
        float(t)
    except ValueError:
        return False
    return True


def find_records(src: Path, camera: int) -> list[Record]:
    """Every record of ``camera`` under ``src`` (a road folder), sorted by name.

    Raises:
        ApolloScapeError: no image folder ``Camera <camera>`` under ``src/image`` or ``src/ColorImage``.
    """
    cam = f"Camera {camera}"
    records = []
    for img_root, pose_root in (("image", "pose"), ("ColorImage", "Pose")):
        base = src / img_root
        if not base.is_dir():
            continue
        for d in sorted(p for p in base.rglob(cam) if p.is_dir()):
            rel = d.parent.relative_to(base)
            candidates = [src / pose_root / rel / f"{cam}.txt", src / pose_root / rel / cam / "pose.txt"]
            pose = next((c for c in candidates if c.is_file()), candidates[0])
            frames = sorted(f for f in d.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES)
            records.append(Record(rel.as_posix(), d, pose, frames))
    if not records:
        raise ApolloScapeError(f"no '{cam}' image folder under {src}/image (self-localization layout) or "
                               f"{src}/ColorImage (scene-parsing layout); is {src} a road folder, and is the camera right?")
    return records


def frame_time(name: str) -> float | None:
    """Seconds of day from the ``HHMMSSmmm`` stamp of an image name, or None when it has none."""
    m = _STAMP.search(Path(name).stem)
    if not m:
        return None
    h, mi, s, ms = (int(g) for g in m.groups())
    return h * 3600 + mi * 60 + s + ms / 1000.0


def scaled_intrinsics(camera: int, hw: tuple[int, int]) -> np.ndarray:
    """(3, 3) K of ``camera`` for images of size ``hw`` (h, w), pixel centres at integers."""
    from deepfepe.sequences.resize import scale_intrinsics

    fx, fy, cx, cy = CAMERAS[camera]
    return scale_intrinsics(np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]]), FULL_SIZE, hw)


def convert(src: str | Path, dst: str | Path, camera: int = 5, records: Sequence[str] | None = None,
            resize: tuple[int, int] | None = None, progress: Callable[[int, str], Any] | None = None) -> dict[str, Any]:
    """Convert the records of one road to the KITTI layout under ``dst``.

    Args:
        records: record names to keep (their last path part, e.g. ``Record001``, or the whole
            relative name); None keeps all.
        resize: (h, w) to write the images at; None keeps their size.
        progress: called with (frames done, record name) after each frame.
    Returns:
        The mapping written to ``dst/mapping.json``: {sequence id: {record, camera, frames,
        missing_poses (image names left out), size (h, w), intrinsics [fx, fy, cx, cy]}}.
    Raises:
        ApolloScapeError: an unknown camera or record, a record without its pose file, an image
            OpenCV cannot decode, images of mixed sizes in a record, or a record with fewer than
            two posed frames.
    """
    from deepfepe.sequences.kitti import write_sequence
    from deepfepe.sequences.resize import resize_image
    from deepfepe.io import write_json

    if camera not in CAMERAS:
        raise ApolloScapeError(f"camera {camera}: intrinsics are known for cameras {sorted(CAMERAS)}")
    src, dst = Path(src), Path(dst)
    found = find_records(src, camera)
    if records:
        wanted = set(records)
        found = [r for r in found if r.name in wanted or r.name.split("/")[-1] in wanted]
        missing = wanted - {r.name for r in found} - {r.name.split("/")[-1] for r in found}
        if missing:
            raise ApolloScapeError(f"records not found for camera {camera} under {src}: {sorted(missing)}")
    mapping: dict[str, Any] = {}
    done = 0
    for k, rec in enumerate(found):
        if not rec.pose_file.is_file():
            raise ApolloScapeError(f"record {rec.name}: no pose file {rec.pose_file}")
        poses = read_pose_file(rec.pose_file)
        posed = [f for f in rec.frames if f.name in poses]
        skipped = [f.name for f in rec.frames if f.name not in poses]
        if len(posed) < 2:
            raise ApolloScapeError(f"record {rec.name}: {len(posed)} image(s) with a pose in {rec.pose_file}; a sequence needs two")
        first = cv2.imread(str(posed[0]), cv2.IMREAD_COLOR)
        if first is None:
            raise ApolloScapeError(f"cannot decode image {posed[0]}")
        size = first.shape[:2]
        out_hw = tuple(resize) if resize else size
        seq = f"{k:02d}"

        def images(rec: Record = rec, posed: list[Path] = posed, size: tuple[int, int] = size, out_hw=out_hw):
            nonlocal done
            for f in posed:
                img = cv2.imread(str(f), cv2.IMREAD_COLOR)
                if img is None:
                    raise ApolloScapeError(f"cannot decode image {f}")
                if img.shape[:2] != size:
                    raise ApolloScapeError(f"{f} is {img.shape[1]}x{img.shape[0]}, but {posed[0].name} is {size[1]}x{size[0]}")
                done += 1
                if progress:
                    progress(done, rec.name)
                yield resize_image(img[..., ::-1], out_hw)

        stamps = [frame_time(f.name) for f in posed]
        times = [t - stamps[0] for t in stamps] if all(t is not None for t in stamps) else None
        K = scaled_intrinsics(camera, out_hw)
        T = np.stack([poses[f.name] for f in posed])
        T = np.linalg.inv(T[0]) @ T  # KITTI's world is the first camera; relative poses are unchanged
        write_sequence(dst, seq, images(), K, T, times=times)
        mapping[seq] = {"record": rec.name, "camera": camera, "frames": len(posed), "missing_poses": skipped,
                        "size": list(out_hw), "intrinsics": [float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])],
                        "source_images": str(rec.images), "pose_file": str(rec.pose_file)}
    write_json(dst / "mapping.json", mapping)
    return mapping
