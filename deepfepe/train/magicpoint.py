"""MagicPoint: detector-only training of the SuperPoint network on synthetic shapes.

Each step draws a batch of shapes images, warps part of them by random homographies (their
keypoints warped with them, out-of-image points dropped, the warp's validity mask kept),
applies photometric augmentation, and minimises the 65-channel detector cross-entropy on hard
(unblurred) labels. Validation measures precision / recall of the detections against the true
corners (within ``match_px``) and the repeatability of detections under a random homography;
the checkpoint with the best F1 is kept. Per-step draws come from (seed, step) generators, so a
killed job resumes from ``last.pt`` to the same final weights.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from deepfepe.fe_data.augment import photometric_augment
from deepfepe.fe_data.homography import sample_homography, valid_mask, warp_images, warp_points
from deepfepe.features.keypoints import detection_scores, extract_keypoints
from deepfepe.features.losses import detector_loss, keypoint_label_map
from deepfepe.features.superpoint import SuperPoint, heatmap_from_logits
from deepfepe.train.checkpoint import config_hash, end_of_step, finite_step, start_or_resume, step_generators, summary
from deepfepe.checkpoint_files import device
from deepfepe.progress import progress_bar

MetricsLogger = Callable[[Mapping[str, float], int], None]


def inside_image(p: torch.Tensor, h: int, w: int) -> torch.Tensor:
    """(N,) mask of (N, 2) pixel points within the image's pixel centres [0, w-1] x [0, h-1]."""
    return (p[:, 0] >= 0) & (p[:, 0] <= w - 1) & (p[:, 1] >= 0) & (p[:, 1] <= h - 1)


def _to_tensor(images: np.ndarray, dev: torch.device) -> torch.Tensor:
    """(B, H, W) uint8 -> (B, 1, H, W) float32 in [0, 1]."""
    return torch.from_numpy(images.astype(np.float32) / 255.0)[:, None].to(dev)


def make_batch(images: np.ndarray, keypoints: list[np.ndarray], cfg: Mapping[str, Any], step: int, dev: torch.device):
    """One augmented training batch of step ``step``.

    Returns:
        x (B,1,H,W), labels (B,1,H,W), valid (B,1,H,W).
    """
    rng, g = step_generators(int(cfg["seed"]), step)
    idx = rng.integers(0, len(images), int(cfg["batch_size"]))
    h, w = images.shape[1:]
    x = _to_tensor(images[idx], dev)
    kps = [torch.from_numpy(keypoints[i].astype(np.float32)) for i in idx]
    Hs = np.stack([sample_homography(rng, h, w, **cfg["homography"]) if rng.random() < cfg["warp_probability"] else np.eye(3) for _ in idx])
    Ht = torch.from_numpy(Hs.astype(np.float32)).to(dev)
    x = warp_images(x, Ht)
    valid = valid_mask(Ht, h, w)
    warped = []
    for k, H in zip(kps, Ht):
        p = warp_points(k.to(dev), H) if len(k) else k.to(dev)
        warped.append(p[inside_image(p, h, w)] if len(p) else p)
    x = photometric_augment(x, g, cfg["photometric"]) if cfg["photometric_probability"] > 0 and rng.random() < cfg["photometric_probability"] else x
    labels = keypoint_label_map(warped, h, w, sigma=0.0)
    return x, labels, valid


@torch.no_grad()
def validate(model: SuperPoint, images: np.ndarray, keypoints: list[np.ndarray], cfg: Mapping[str, Any], dev: torch.device) -> dict[str, float]:
    """Precision, recall, F1 against true corners, and repeatability under one random homography per image."""
    model.eval()
    rng = np.random.default_rng(int(cfg["seed"]) + 10_007)
    tp = n_pred = n_true = 0
    rep_hits = rep_total = 0
    h, w = images.shape[1:]
    bs = 16
    for s in range(0, len(images), bs):
        x = _to_tensor(images[s : s + bs], dev)
        heat = heatmap_from_logits(model.detector_logits(x))
        pts, _ = extract_keypoints(heat, cfg["nms_radius"], cfg["threshold"], cfg["border"], cfg["top_k"])
        Hs = torch.from_numpy(np.stack([sample_homography(rng, h, w, **cfg["homography"]) for _ in range(len(x))]).astype(np.float32)).to(dev)
        heat_w = heatmap_from_logits(model.detector_logits(warp_images(x, Hs)))
        pts_w, _ = extract_keypoints(heat_w, cfg["nms_radius"], cfg["threshold"], cfg["border"], cfg["top_k"])
        for b in range(len(x)):
            a, t, n = detection_scores(pts[b].cpu().numpy(), keypoints[s + b], cfg["match_px"])
            tp, n_pred, n_true = tp + a, n_pred + t, n_true + n
            if len(pts[b]):
                moved = warp_points(pts[b], Hs[b]).cpu().numpy()
                moved = moved[inside_image(torch.from_numpy(moved), h, w).numpy()]
                if len(moved):
                    other = pts_w[b].cpu().numpy()
                    hit = (np.linalg.norm(moved[:, None] - other[None], axis=-1).min(1) <= cfg["match_px"]).sum() if len(other) else 0
                    rep_hits += int(hit)
                    rep_total += len(moved)
    model.train()
    precision = tp / max(n_pred, 1)
    recall = tp / max(n_true, 1)
    f1 = 2 * precision * recall / max(precision + recall, 1e-12)
    return {"precision": precision, "recall": recall, "f1": f1, "repeatability": rep_hits / max(rep_total, 1)}


def train_magicpoint(cfg: Mapping[str, Any], train: tuple[np.ndarray, list[np.ndarray]], val: tuple[np.ndarray, list[np.ndarray]],
                     out_dir: str | Path, log: MetricsLogger | None = None, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) MagicPoint; writes ``best.pt`` and ``last.pt`` under ``out_dir``.

    Args:
        cfg: the ``magicpoint`` parameters (width, iterations, batch_size, lr, seed, val_every,
            checkpoint_every, homography, warp_probability, photometric, photometric_probability,
            nms_radius, threshold, border, top_k, match_px).
        train, val: (images (N, H, W) uint8, keypoints list of (K, 2)).
        log: called with (metrics, step) for per-step and validation metrics (MLflow).
    Returns:
        summary: best validation metrics, best step, skipped steps.
    """
    dev = device()
    out_dir = Path(out_dir)
    h = config_hash(dict(cfg))

    model, opt, state = start_or_resume(lambda: SuperPoint(width=float(cfg["width"]), precision=str(cfg["precision"])).to(dev), cfg, out_dir / "last.pt", h)
    model.train()
    bar = progress_bar(int(cfg["iterations"]), "magicpoint", enabled=progress, initial=state.step)
    while state.step < int(cfg["iterations"]):
        x, labels, valid = make_batch(train[0], train[1], cfg, state.step, dev)
        loss = detector_loss(model(x)["logits"], labels, valid)
        ok, gnorm = finite_step(loss, model, opt, cfg.get("max_grad_norm"))
        state.skipped_steps += int(not ok)
        state.step += 1
        bar.set_loss(float(loss.detach()))
        bar.update(1)
        if log:
            log({"loss": float(loss.detach()), "grad_norm": gnorm, "lr": float(cfg["lr"])}, state.step)
        end_of_step(state, cfg, model, opt, out_dir, h, lambda: validate(model, val[0], val[1], cfg, dev), "f1", log)
    bar.close()
    return summary(state)
