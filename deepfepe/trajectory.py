"""Visual odometry over any ordered image sequence with any variant (`deepfepe trajectory`).

The frames come from a folder of images (sorted by file name) or from a video file that OpenCV
reads. Every frame is detected once; each consecutive pair gets the variant's relative pose
(:class:`deepfepe.estimate.PairEstimator`, so learned variants run at their working size with
scaled intrinsics), and the poses are chained with the VO stage's rule
(:func:`deepfepe.evaluate.vo.chain_pairs`): unit steps, and a failed pair counts as no rotation
and one step straight ahead. ``step_m`` scales every step to that many metres.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator, Mapping

import cv2
import numpy as np
import pandas as pd

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


class TrajectoryError(ValueError):
    """Bad input to the trajectory command (no frames, frames of mixed sizes, an undecodable frame)."""


def image_files(folder: Path) -> list[Path]:
    """The image files of a folder (by suffix, case-insensitive), sorted by name."""
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def frames(source: str | Path) -> tuple[int | None, Iterator[tuple[str, np.ndarray]]]:
    """(frame count or None when a video does not say, iterator of (name, (H, W, 3) uint8 RGB)).

    Raises:
        TrajectoryError: the source is missing, an empty folder, or a video OpenCV cannot open;
            while iterating, a frame that cannot be decoded (named).
    """
    from deepfepe.sequences.kitti import KittiLayoutError, read_image

    src = Path(source)
    if src.is_dir():
        files = image_files(src)
        if not files:
            raise TrajectoryError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in {src}")

        def from_folder() -> Iterator[tuple[str, np.ndarray]]:
            for f in files:
                try:
                    yield f.name, read_image(f)
                except KittiLayoutError as exc:
                    raise TrajectoryError(str(exc)) from None

        return len(files), from_folder()
    if not src.is_file():
        raise TrajectoryError(f"{src}: no such folder of images or video file")
    cap = cv2.VideoCapture(str(src))
    if not cap.isOpened():
        raise TrajectoryError(f"{src}: not a folder, and OpenCV cannot read it as a video")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))

    def from_video() -> Iterator[tuple[str, np.ndarray]]:
        i = 0
        try:
            while True:
                ok, img = cap.read()
                if not ok:
                    break
                yield f"{src.name}#{i}", img[..., ::-1].copy()
                i += 1
        finally:
            cap.release()

    return (n if n > 0 else None), from_video()


def run_trajectory(params: Mapping[str, Any], variant: str, source: str | Path, K: np.ndarray,
                   superpoint: str | Path | None = None, deepf: str | Path | None = None, step_m: float = 1.0,
                   progress: bool = True) -> dict[str, Any]:
    """The trajectory of a frame sequence.

    Args:
        K: (3, 3) intrinsics at the frames' own size.
        step_m: metres per step (1: unit steps).
    Returns:
        {"poses": (F, 4, 4) camera-to-world, first frame at the origin; "pairs": one row per
        consecutive pair (frame1, frame2, name1, name2, matches, correspondences, inliers, failed);
        "n_frames", "n_failed", "resolution" {"input", "used"}, "variant"}.
    Raises:
        TrajectoryError: fewer than two frames, frames of mixed sizes, an undecodable frame.
        deepfepe.estimate.EstimateError: a missing checkpoint.
    """
    from deepfepe.estimate import PairEstimator
    from deepfepe.evaluate.vo import chain_pairs
    from deepfepe.progress import progress_bar

    if not (np.isfinite(step_m) and step_m > 0):
        raise TrajectoryError(f"the step length must be a positive number of metres, got {step_m}")
    total, it = frames(source)
    est = prev = None
    first_name = size = None
    rows, Rs, ts = [], [], []
    bar = progress_bar(total, f"trajectory {variant}", enabled=progress)
    for i, (name, img) in enumerate(it):
        if est is None:
            first_name, size = name, img.shape[:2]
            est = PairEstimator(params, variant, size, K, superpoint, deepf)
        elif img.shape[:2] != size:
            raise TrajectoryError(f"frame {name} is {img.shape[1]}x{img.shape[0]} pixels, but {first_name} is "
                                  f"{size[1]}x{size[0]}: all frames of a sequence must have one size")
        cur = (name, est.detect(img))
        if prev is not None:
            r = est.estimate(prev[1], cur[1])
            e = r["est"]
            rows.append({"frame1": i - 1, "frame2": i, "name1": prev[0], "name2": name, "matches": r["matches"],
                         "correspondences": int(len(r["pts1"])), "inliers": int(e.inliers), "failed": int(not e.ok)})
            Rs.append(e.R)  # chain_pairs replaces failed pairs' estimates
            ts.append(e.t)
        prev = cur
        bar.update(1)
    bar.close()
    if not rows:
        raise TrajectoryError(f"{source}: {0 if est is None else 1} frame(s); a trajectory needs at least two")
    pairs = pd.DataFrame(rows)
    poses = chain_pairs(np.stack(Rs), np.stack(ts), pairs["failed"].to_numpy() == 1)
    poses[:, :3, 3] *= float(step_m)
    return {"poses": poses, "pairs": pairs, "n_frames": len(rows) + 1, "n_failed": int(pairs["failed"].sum()),
            "resolution": {"input": list(est.src_hw), "used": list(est.hw)}, "variant": variant}


def plot_trajectory(poses: np.ndarray, out: str | Path, gt: np.ndarray | None = None, title: str = "") -> None:
    """Top view (x, z) of a trajectory (F, 4, 4), and of the ground truth when given (the
    estimate Sim(3)-aligned to it), written atomically to ``out``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from deepfepe.geometry.alignment import align_trajectory
    from deepfepe.io import atomic_path

    fig, ax = plt.subplots(figsize=(6, 5.5))
    if gt is not None:
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], color="black", lw=2.0, label="ground truth")
        poses = align_trajectory(poses, gt, with_scale=True)
    ax.plot(poses[:, 0, 3], poses[:, 2, 3], lw=1.2, label="estimate" + (" (Sim(3)-aligned)" if gt is not None else ""))
    ax.plot(poses[:1, 0, 3], poses[:1, 2, 3], "o", color="tab:green", label="first frame")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("x")
    ax.set_ylabel("z (forward)")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    out = Path(out)
    with atomic_path(out, suffix=out.suffix) as tmp:
        fig.savefig(tmp, dpi=120, format=out.suffix.lstrip(".") or "png")
    plt.close(fig)
