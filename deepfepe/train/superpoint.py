"""SuperPoint: joint detector + descriptor training on (frame, homography-warped frame) pairs
with homography-adaptation pseudo-labels.

Frames are resized by ``scale`` (``fe.superpoint.scale``; the labels are in frame pixels and
resized with them) and, when ``crop`` is set, a random ``crop`` window of the resized frame is
taken per sample (the network is fully convolutional, so training on windows of an upscaled frame
costs what training at the frame's own size did). With
``joint_batchnorm`` the frames and their warps go through one forward pass, so BatchNorm's
statistics come from 2 x batch_size images instead of batch_size (the reference runs two passes).

Loss per pair: detector cross-entropy on the frame and on the warped frame (labels blurred with
``sigma_fe``, masked by the warp's valid region) plus ``lambda_desc`` times the sparse descriptor
loss. Validation on held-out frames warped by random homographies: repeatability of detections
and the fraction of mutual-nearest-neighbour matches that land within ``match_px`` of the true
position, and their count per frame; the checkpoint with the best ``select_by`` of these is kept. Same per-step seeding and
resume discipline as MagicPoint.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from deepfepe.fe_data.augment import photometric_augment
from deepfepe.fe_data.homography import sample_homography, valid_mask, warp_images, warp_points
from deepfepe.features.keypoints import extract_keypoints, sample_descriptors
from deepfepe.features.losses import keypoint_label_map, superpoint_loss
from deepfepe.features.matching import mutual_nn_match
from deepfepe.features.scaling import resize_images, scaled_size, to_scaled
from deepfepe.features.superpoint import SuperPoint, heatmap_from_logits
from deepfepe.train.checkpoint import config_hash, finite_step, learning_rate, start_or_resume, end_of_step, step_generators, summary
from deepfepe.checkpoint_files import device
from deepfepe.train.magicpoint import MetricsLogger, _to_tensor, inside_image
from deepfepe.progress import progress_bar


def training_size(frame_hw: tuple[int, int], cfg: Mapping[str, Any]) -> tuple[tuple[int, int], tuple[int, int]]:
    """(resized frame (h, w), training window (h, w)) of ``scale`` and ``crop``.

    Raises:
        ValueError: a crop larger than the resized frame or not divisible by 8.
    """
    hw = scaled_size(*frame_hw, float(cfg.get("scale", 1.0)))
    crop = tuple(int(c) for c in cfg.get("crop") or hw)
    if crop[0] > hw[0] or crop[1] > hw[1] or crop[0] % 8 or crop[1] % 8:
        raise ValueError(f"fe.superpoint.crop {list(crop)} must be divisible by 8 and fit the resized frame {list(hw)} "
                         f"(frames {list(frame_hw)} times fe.superpoint.scale {cfg.get('scale', 1.0)})")
    return hw, crop  # type: ignore[return-value]


def make_pair_batch(images: np.ndarray, keypoints: list[np.ndarray], cfg: Mapping[str, Any], step: int, dev: torch.device):
    """Frames (resized, cropped), their warped copies, blurred labels of both, valid masks, homographies,
    and the step's torch generator."""
    rng, g = step_generators(int(cfg["seed"]), step)
    idx = rng.integers(0, len(images), int(cfg["batch_size"]))
    frame_hw = images.shape[1:]
    hw, (h, w) = training_size(frame_hw, cfg)
    full = resize_images(_to_tensor(images[idx], dev), hw)
    oy = rng.integers(0, hw[0] - h + 1, len(idx))
    ox = rng.integers(0, hw[1] - w + 1, len(idx))
    xa = torch.stack([full[j, :, oy[j]:oy[j] + h, ox[j]:ox[j] + w] for j in range(len(idx))])
    Hs = torch.from_numpy(np.stack([sample_homography(rng, h, w, **cfg["homography"]) for _ in idx]).astype(np.float32)).to(dev)
    xb = warp_images(xa, Hs)
    valid_a = torch.ones_like(xa)
    valid_b = valid_mask(Hs, h, w)
    ka, kb = [], []
    for j, (i, H) in enumerate(zip(idx, Hs)):
        k = torch.from_numpy(keypoints[i].astype(np.float32)).to(dev)
        if len(k):
            k = to_scaled(k, frame_hw, hw) - torch.tensor([ox[j], oy[j]], dtype=k.dtype, device=dev)
            k = k[inside_image(k, h, w)]
        ka.append(k)
        p = warp_points(k, H) if len(k) else k
        kb.append(p[inside_image(p, h, w)] if len(p) else p)
    if rng.random() < cfg["photometric_probability"]:
        xa = photometric_augment(xa, g, cfg["photometric"])
        xb = photometric_augment(xb, g, cfg["photometric"])
    la = keypoint_label_map(ka, h, w, sigma=float(cfg["sigma_fe"]))
    lb = keypoint_label_map(kb, h, w, sigma=float(cfg["sigma_fe"]))
    return xa, xb, la, lb, valid_a, valid_b, Hs, g


@torch.no_grad()
def validate(model: SuperPoint, images: np.ndarray, cfg: Mapping[str, Any], dev: torch.device) -> dict[str, float]:
    """Repeatability, matching accuracy, matches and correct matches (within ``match_px``) per frame, on
    held-out frames under random homographies."""
    model.eval()
    rng = np.random.default_rng(int(cfg["seed"]) + 20_011)
    (h, w), _ = training_size(images.shape[1:], cfg)
    rep_hit = rep_n = match_ok = match_n = 0
    for s in range(len(images)):
        xa = resize_images(_to_tensor(images[s : s + 1], dev), (h, w))
        H = torch.from_numpy(sample_homography(rng, h, w, **cfg["homography"]).astype(np.float32)).to(dev)[None]
        xb = warp_images(xa, H)
        outs = [model(x) for x in (xa, xb)]
        pts = [extract_keypoints(heatmap_from_logits(o["logits"]), cfg["nms_radius"], cfg["threshold"], cfg["border"], cfg["top_k"])[0][0] for o in outs]
        if len(pts[0]) == 0 or len(pts[1]) == 0:
            continue
        moved = warp_points(pts[0], H[0])
        keep = inside_image(moved, h, w)
        d = torch.cdist(moved[keep], pts[1])
        rep_hit += int((d.min(1).values <= cfg["match_px"]).sum()) if d.numel() else 0
        rep_n += int(keep.sum())
        da = sample_descriptors(outs[0]["desc_coarse"], [pts[0]])[0]
        db = sample_descriptors(outs[1]["desc_coarse"], [pts[1]])[0]
        i1, i2, _ = mutual_nn_match(da, db, float(cfg["max_distance"]))
        if len(i1):
            err = torch.linalg.vector_norm(warp_points(pts[0][i1], H[0]) - pts[1][i2], dim=1)
            match_ok += int((err <= cfg["match_px"]).sum())
            match_n += len(i1)
    model.train()
    n = max(len(images), 1)
    return {"repeatability": rep_hit / max(rep_n, 1), "matching_accuracy": match_ok / max(match_n, 1), "matches": match_n / n,
            "correct_matches": match_ok / n}


def train_superpoint(cfg: Mapping[str, Any], train: tuple[np.ndarray, list[np.ndarray]], val_images: np.ndarray, init: str | Path | None,
                     out_dir: str | Path, log: MetricsLogger | None = None, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) SuperPoint from the MagicPoint weights ``init``; writes best.pt / last.pt."""
    dev = device()
    out_dir = Path(out_dir)
    h = config_hash(dict(cfg))

    model, opt, state = start_or_resume(lambda: SuperPoint(width=float(cfg["width"]), precision=str(cfg["precision"])).to(dev), cfg, out_dir / "last.pt", h, init)
    model.train()
    desc_kw = {k: cfg[k] for k in ("n_pos", "n_neg", "pos_margin", "neg_margin")}
    bar = progress_bar(int(cfg["iterations"]), "superpoint", enabled=progress, initial=state.step)
    while state.step < int(cfg["iterations"]):
        lr = learning_rate(cfg, state.step)
        for group in opt.param_groups:
            group["lr"] = lr
        xa, xb, la, lb, va, vb, Hs, g = make_pair_batch(train[0], train[1], cfg, state.step, dev)
        if cfg.get("joint_batchnorm", False):
            both = model(torch.cat([xa, xb]))
            oa, ob = ({k: v[sl] for k, v in both.items()} for sl in (slice(0, len(xa)), slice(len(xa), None)))
        else:
            oa, ob = model(xa), model(xb)
        total, parts = superpoint_loss(oa, ob, la, lb, va, vb, Hs, g, lambda_desc=float(cfg["lambda_desc"]), **desc_kw)
        ok, gnorm = finite_step(total, model, opt, cfg.get("max_grad_norm"))
        state.skipped_steps += int(not ok)
        state.step += 1
        bar.set_loss(float(total.detach()))
        bar.update(1)
        if log:
            log({"loss": float(total.detach()), "grad_norm": gnorm, "lr": lr,
                 **{k: float(v) for k, v in parts.items() if isinstance(v, (int, float)) or (torch.is_tensor(v) and v.numel() == 1)}}, state.step)
        end_of_step(state, cfg, model, opt, out_dir, h, lambda: validate(model, val_images, cfg, dev), str(cfg["select_by"]), log)
    bar.close()
    return summary(state)
