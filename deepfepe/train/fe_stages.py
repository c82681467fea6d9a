"""Feature-extraction stages: shapes, MagicPoint, homography-adaptation labels, SuperPoint.

Thin glue between the parameters, the files each stage reads and writes, and the library
(deepfepe.fe_data.shapes, deepfepe.train.magicpoint / superpoint, deepfepe.features.adaptation).
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Mapping

import h5py
import numpy as np
import torch

from deepfepe import paths
from deepfepe.fe_data.homography import sample_homographies
from deepfepe.sequences.kitti import load_sequence
from deepfepe.fe_data.shapes import generate_split, read_shapes_h5, write_shapes_h5
from deepfepe.errors import LabelsFileError  # noqa: F401  (raised here; defined apart for the CLI)
from deepfepe.features.adaptation import homography_adaptation, pseudo_labels
from deepfepe.features.scaling import resize_images, scaled_pixels, scaled_size, to_frame
from deepfepe.features.sift import to_gray
from deepfepe.features.superpoint import CELL, InferenceSuperPoint, heatmap_from_logits, load_superpoint
from deepfepe.checkpoint_files import device
from deepfepe.progress import progress_bar

LABELS_FORMAT_VERSION = 1


def stage_homography(fe: Mapping[str, Any], stage: str) -> dict[str, Any]:
    """The homography sampler of an FE stage: ``fe.homography`` with the entries the stage
    overrides (``fe.<stage>.homography``: the driving frames want milder warps than synthetic shapes)."""
    return {**fe["homography"], **fe[stage].get("homography", {})}


def stage_photometric(fe: Mapping[str, Any], stage: str) -> dict[str, Any]:
    """The photometric augmentation of an FE stage: ``fe.photometric`` with ``fe.<stage>.photometric``'s overrides."""
    return {**fe["photometric"], **fe[stage].get("photometric", {})}


def trainer_config(params: Mapping[str, Any], stage: str) -> dict[str, Any]:
    """``fe.<stage>`` plus the shared width and the stage's homography and photometric settings."""
    fe = params["fe"]
    homography, photometric = stage_homography(fe, stage), stage_photometric(fe, stage)
    return {**fe[stage], "width": fe["width"], "precision": fe["precision"], "homography": homography, "photometric": photometric}


def run_shapes(params: Mapping[str, Any], split: str, out: str | Path) -> int:
    """Generate one split of synthetic shapes into an HDF5 file; returns the number of images."""
    s = params["fe"]["shapes"]
    images, kps, labels = generate_split(int(s["n_per_primitive"][split]), tuple(s["image_size"]), int(s["seed"]), split)
    write_shapes_h5(out, images, kps, labels, {"seed": int(s["seed"]), "split": split})
    return len(images)


def padded_heatmap(model: torch.nn.Module, x: torch.Tensor) -> torch.Tensor:
    """Heatmap (B, 1, H, W) of images (B, 1, H, W) of any size: edge-padded at the bottom/right to a
    multiple of the network's cell for the forward pass, cropped back after it."""
    h, w = x.shape[-2:]
    ph, pw = -h % CELL, -w % CELL
    if ph or pw:
        x = torch.nn.functional.pad(x, (0, pw, 0, ph), mode="replicate")
    return heatmap_from_logits(model.detector_logits(x))[..., :h, :w]


def run_magicpoint(params: Mapping[str, Any], train_h5: str | Path, val_h5: str | Path, out_dir: str | Path,
                   log: Callable | None = None, progress: bool = True) -> dict[str, Any]:
    """Train MagicPoint on shapes; ``out_dir`` gets best.pt, last.pt and metrics.json."""
    from deepfepe.train.magicpoint import train_magicpoint

    tr = read_shapes_h5(train_h5)
    va = read_shapes_h5(val_h5)
    summary = train_magicpoint(trainer_config(params, "magicpoint"), (tr[0], tr[1]), (va[0], va[1]), out_dir, log, progress)
    _write_json(Path(out_dir) / "metrics.json", summary)
    return summary


def run_ha_labels(params: Mapping[str, Any], domain: str, split: str, model_path: str | Path, out: str | Path,
                  progress: bool = True) -> int:
    """Homography-adaptation pseudo-labels for every ``fe.adaptation.frame_step``-th frame of each
    sequence of a split (consecutive frames are nearly duplicates); returns the frame count.

    MagicPoint sees each frame resized by ``fe.adaptation.scale``; NMS radius and border are given
    in frame pixels and scaled with it, and the keypoints are stored in frame pixels (so SuperPoint
    may train at another scale).

    HDF5 layout: ``keypoints`` (M, 2) float32 of all frames (frame pixels), ``offsets`` (F + 1,)
    int64 (frame f owns rows offsets[f]:offsets[f+1]), ``seq`` (F,) bytes, ``frame`` (F,) int32;
    attrs format_version, domain, split, n_homographies, scale.
    """
    ha = params["fe"]["adaptation"]
    scale = float(ha["scale"])
    homography = stage_homography(params["fe"], "adaptation")
    # BatchNorm folded into the convolutions: 0.20 s instead of 0.30 s per frame at K = 8.
    model = InferenceSuperPoint(load_superpoint(model_path, float(params["fe"]["width"]), str(params["fe"]["precision"])))
    dev = device()
    detector = lambda x: padded_heatmap(model, x)
    root = paths.domain_root(params, domain)
    seqs = [load_sequence(root, s, check_images=False) for s in params["domains"][domain]["splits"][split]]
    all_kp, offsets, seq_ids, frames = [], [0], [], []
    rng = np.random.default_rng([int(params["fe"]["magicpoint"]["seed"]), 99])
    step = int(ha["frame_step"])
    total = sum(len(range(0, len(s), step)) for s in seqs)
    bar = progress_bar(total, f"ha_labels {domain}/{split}", enabled=progress)
    with torch.no_grad():
        for s in seqs:
            frame_hw = s.image_size
            h, w = scaled_size(*frame_hw, scale)
            for i in range(0, len(s), step):
                img = torch.from_numpy(to_gray(s.image(i)).astype(np.float32) / 255.0)[None, None].to(dev)
                img = resize_images(img, (h, w))
                Hs = sample_homographies(rng, int(ha["n_homographies"]), h, w, identity_first=True, **homography)
                heat, _ = homography_adaptation(detector, img, torch.from_numpy(Hs).float().to(dev), batch_size=int(ha["batch_size"]))
                kp = pseudo_labels(heat, scaled_pixels(int(ha["nms_radius"]), scale), ha["threshold"], ha["top_k"],
                                   scaled_pixels(int(ha["border"]), scale))
                kp = to_frame(kp, frame_hw, (h, w)).cpu().numpy()
                all_kp.append(kp.astype(np.float32).reshape(-1, 2))
                offsets.append(offsets[-1] + len(kp))
                seq_ids.append(s.seq)
                frames.append(i)
                bar.update(1)
    bar.close()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp-{os.getpid()}")
    with h5py.File(tmp, "w") as f:
        f.create_dataset("keypoints", data=np.concatenate(all_kp) if all_kp else np.zeros((0, 2), np.float32), compression="gzip")
        f.create_dataset("offsets", data=np.array(offsets, np.int64))
        f.create_dataset("seq", data=np.array(seq_ids, dtype="S16"))
        f.create_dataset("frame", data=np.array(frames, np.int32))
        f.attrs.update(format_version=LABELS_FORMAT_VERSION, domain=domain, split=split, n_homographies=int(ha["n_homographies"]),
                       scale=scale)
    os.replace(tmp, out)
    return len(frames)


def read_ha_labels(params: Mapping[str, Any], path: str | Path) -> tuple[np.ndarray, list[np.ndarray]]:
    """Grey frames (F, H, W) uint8 and their pseudo-label keypoints, from a labels file and the dataset."""
    path = Path(path)
    try:
        with h5py.File(path, "r") as f:
            kp, off = f["keypoints"][:], f["offsets"][:]
            seq, frame = f["seq"][:].astype(str), f["frame"][:]
            domain = str(f.attrs["domain"])
    except (OSError, KeyError) as exc:
        raise LabelsFileError(f"{path}: missing or unreadable pseudo-label file ({exc}); delete it and rerun the ha_labels stage") from None
    root = paths.domain_root(params, domain)
    cache: dict[str, Any] = {}
    images = []
    for s, i in zip(seq, frame):
        if s not in cache:
            cache[s] = load_sequence(root, s, check_images=False)
        images.append(to_gray(cache[s].image(int(i))))
    return np.stack(images), [kp[off[k] : off[k + 1]] for k in range(len(seq))]


def run_superpoint(params: Mapping[str, Any], train_labels: list[str | Path], val_labels: list[str | Path], init: str | Path,
                   out_dir: str | Path, log: Callable | None = None, progress: bool = True) -> dict[str, Any]:
    """Train SuperPoint from MagicPoint on pseudo-labelled frames; ``out_dir`` gets best.pt, last.pt, metrics.json."""
    from deepfepe.train.superpoint import train_superpoint

    cfg = trainer_config(params, "superpoint")
    parts = [read_ha_labels(params, p) for p in train_labels]
    images = np.concatenate([p[0] for p in parts])
    kps = [k for p in parts for k in p[1]]
    val = np.concatenate([read_ha_labels(params, p)[0] for p in val_labels]) if val_labels else images
    idx = np.linspace(0, len(val) - 1, min(len(val), int(cfg["val_frames"]))).astype(int)
    summary = train_superpoint(cfg, (images, kps), val[idx], init, out_dir, log, progress)
    _write_json(Path(out_dir) / "metrics.json", summary)
    return summary


def _write_json(path: Path, data: Any) -> None:
    from deepfepe.io import write_json

    write_json(path, json.loads(json.dumps(data, default=float)))
