"""End-to-end DeepFEPE: images -> SuperPoint -> Softargmax keypoints -> mutual-NN matches -> DeepF -> loss.

Gradients reach SuperPoint only through the Softargmax sub-pixel keypoint coordinates (the
heatmap-weighted centroid of the 5x5 window around each NMS keypoint): NMS, the descriptor
sampling and the mutual-nearest-neighbour matching choose *which* points are paired and are not
differentiable, exactly as in the paper. DeepF gets gradients through its
weights as in :mod:`deepfepe.train.deepf`; the losses are the same, plus (``e2e.keypoint_loss``)
the true epipolar distance of the matched keypoints, a direct signal for their coordinates. After
the image steps, :mod:`deepfepe.train.adaptation` continues DeepF on the fine-tuned features.

Keypoints, descriptors and matches use the ``fe.extract`` settings of the correspondence cache
(NMS radius, threshold, border, top-k, descriptor distance bound, best ``max_matches`` matches by
descriptor distance), so DeepF sees the same kind of correspondences it was pre-trained on.

SuperPoint's BatchNorm layers stay in eval mode (running statistics frozen) while training: a
step sees 2 x batch_size images of one or two sequences, too few for batch statistics, and a
step that gives SuperPoint no gradient (Softargmax off, or ``train_fe: false``) then leaves it
exactly unchanged.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch
from torch import Tensor, nn

from deepfepe.sequences.kitti import load_sequence
from deepfepe.sequences.kitti_poses import relative_poses
from deepfepe.features.keypoints import extract_keypoints, sample_descriptors, softargmax_refine
from deepfepe.features.matching import mutual_nn_match, shift_averaged_heatmap
from deepfepe.features.scaling import resize_images, scaled_pixels, scaled_size, to_frame
from deepfepe.features.sift import to_gray
from deepfepe.features.superpoint import CELL, InferenceSuperPoint, SuperPoint
from deepfepe.paths import adaptation_iterations, domain_root
from deepfepe.pose.deepf import MIN_POINTS, DeepF
from deepfepe.pose.deepf_pose import poses_from_fundamentals
from deepfepe.pose.losses import keypoint_epipolar_loss
from deepfepe.train.checkpoint import config_hash, start_or_resume
from deepfepe.checkpoint_files import device, load_checkpoint, save_checkpoint
from deepfepe.train.deepf import PairSet, batch_loss, pose_scores, training_loop, validate, variant_f_loss_weight
from deepfepe.pose.deepf import make_model
from deepfepe.progress import progress_iter

MetricsLogger = Callable[[Mapping[str, float], int], None]


# ----------------------------------------------------------------------------- data


@dataclass
class ImagePairs:
    """Consecutive frame pairs of some sequences, images held once in memory.

    images: (M, H, W) uint8 grey frames; first, second: (P,) long indices into ``images``;
    K (P, 3, 3), R (P, 3, 3), t (P, 3) float64 (X2 = R X1 + t, t in the poses' units); image_size (P, 2)
    float32 (h, w); seq, frame1: the pair's sequence id and first frame (for reports).
    """

    images: Tensor
    first: Tensor
    second: Tensor
    K: Tensor
    R: Tensor
    t: Tensor
    image_size: Tensor
    seq: list[str]
    frame1: list[int]

    def __len__(self) -> int:
        return int(self.first.shape[0])

    def take(self, idx: Tensor | np.ndarray, dev: torch.device, images: bool = True) -> dict[str, Tensor]:
        """Pairs ``idx`` (B,): img1, img2 (B, 1, H, W) float32 in [0, 1] (unless ``images`` is
        False), K1 = K2, R, t, image_size."""
        idx = torch.as_tensor(idx, dtype=torch.long)
        img = lambda which: (self.images[which[idx]].to(dev, torch.float32) / 255.0)[:, None]
        geometry = {"K1": self.K[idx].to(dev), "K2": self.K[idx].to(dev), "R": self.R[idx].to(dev), "t": self.t[idx].to(dev),
                    "image_size": self.image_size[idx].to(dev)}
        return {"img1": img(self.first), "img2": img(self.second), **geometry} if images else geometry


def read_image_pairs(params: Mapping[str, Any], domain: str, split: str, progress: bool = False) -> ImagePairs:
    """Every consecutive pair (i, i + 1) of the split's sequences, as the correspondence cache pairs them.

    Raises:
        ValueError: no pairs, or frames whose size is not divisible by 8 or differs between sequences.
    """
    seqs = [load_sequence(domain_root(params, domain), s) for s in params["domains"][domain]["splits"][split]]
    frames: list[np.ndarray] = []
    first, K, R, t, seq_ids, frame1 = [], [], [], [], [], []
    sizes = {s.image_size for s in seqs}
    if len(sizes) > 1:
        raise ValueError(f"{domain}/{split}: sequences have different image sizes {sorted(sizes)}; end-to-end batches need one size")
    for s in progress_iter(seqs, f"images {domain}/{split}", enabled=progress):
        h, w = s.image_size
        if h % CELL or w % CELL:
            raise ValueError(f"{domain}/{split} sequence {s.seq}: image size {h}x{w} is not divisible by {CELL}")
        base = len(frames)
        frames.extend(to_gray(s.image(i)) for i in range(len(s)))
        Rs, ts = relative_poses(s.poses)
        for i in range(len(s) - 1):
            first.append(base + i)
            K.append(s.K)
            R.append(Rs[i])
            t.append(ts[i])
            seq_ids.append(s.seq)
            frame1.append(i)
    if not first:
        raise ValueError(f"{domain}/{split}: no frame pairs to train on")
    h, w = next(iter(sizes))
    f64 = lambda a: torch.from_numpy(np.ascontiguousarray(np.stack(a), np.float64))
    first_t = torch.tensor(first, dtype=torch.long)
    return ImagePairs(torch.from_numpy(np.stack(frames)), first_t, first_t + 1, f64(K), f64(R), f64(t),
                      torch.tensor([[h, w]], dtype=torch.float32).expand(len(first), 2).contiguous(), seq_ids, frame1)


# ----------------------------------------------------------------------------- model


class EndToEnd(nn.Module):
    """SuperPoint + DeepF with the keypoint, matching and Softargmax steps between them.

    Args:
        superpoint: the feature network (``logits`` (B, 65, Hc, Wc), ``desc_coarse`` (B, D, Hc, Wc)).
        deepf: the pose network.
        extract: ``fe.extract`` settings: nms_radius, threshold, border, top_k, max_distance, max_matches,
            scale (the extraction scale, :mod:`deepfepe.features.scaling`, as the cache's extractor),
            shifts (the extra shifted copies whose heatmaps are averaged, as the cache's extractor).
        softargmax: refine keypoints with the differentiable 5x5 Softargmax (False: integer NMS
            keypoints, no gradient reaches SuperPoint).
    """

    def __init__(self, superpoint: SuperPoint, deepf: DeepF, extract: Mapping[str, Any], softargmax: bool = True) -> None:
        super().__init__()
        self.superpoint = superpoint
        self.deepf = deepf
        self.nms_radius = int(extract["nms_radius"])
        self.threshold = float(extract["threshold"])
        self.border = int(extract["border"])
        self.top_k = int(extract["top_k"])
        self.max_distance = float(extract["max_distance"])
        self.max_matches = int(extract["max_matches"])
        self.scale = float(extract.get("scale", 1.0))
        self.shifts = [tuple(int(v) for v in s) for s in extract.get("shifts", [])]
        self.softargmax = bool(softargmax)

    def train(self, mode: bool = True) -> "EndToEnd":
        """Train mode for everything except SuperPoint's BatchNorm statistics (see the module docstring)."""
        super().train(mode)
        for m in self.superpoint.modules():
            if isinstance(m, nn.modules.batchnorm._BatchNorm):
                m.eval()
        return self

    def keypoints(self, images: Tensor, network: nn.Module | None = None) -> tuple[list[Tensor], list[Tensor]]:
        """images (B, 1, H, W) in [0, 1] -> per image keypoints (K_b, 2) (x, y) pixels of the images
        (differentiable w.r.t. SuperPoint when ``softargmax``) and unit descriptors (K_b, D) (no
        gradient). SuperPoint runs at the extraction scale, exactly as the cache's extractor;
        ``network`` replaces it (validation passes an :class:`InferenceSuperPoint` copy)."""
        frame_hw = tuple(images.shape[-2:])
        hw = scaled_size(*frame_hw, self.scale)
        heat, out = shift_averaged_heatmap(self.superpoint if network is None else network, resize_images(images, hw),
                                           self.shifts)  # (B, 1, H', W')
        kps, _ = extract_keypoints(heat, scaled_pixels(self.nms_radius, self.scale), self.threshold,
                                   scaled_pixels(self.border, self.scale), self.top_k)
        if self.softargmax:
            kps = softargmax_refine(heat, kps, patch=5)
        with torch.no_grad():
            desc = sample_descriptors(out["desc_coarse"], [k.detach() for k in kps], stride=CELL)
        return [to_frame(k, frame_hw, hw) for k in kps], desc

    def correspondences(self, img1: Tensor, img2: Tensor) -> dict[str, Tensor]:
        """Matches of each pair, padded to the batch's largest count N.

        Args:
            img1, img2: (B, 1, H, W) in [0, 1].
        Returns:
            pts1, pts2 (B, N, 2) pixels (0 where padded), valid (B, N) bool, n_matches (B,) long.
        """
        B = img1.shape[0]
        kps, desc = self.keypoints(torch.cat([img1, img2]))
        return self.pad_matches([self.match(kps[b], desc[b], kps[B + b], desc[B + b]) for b in range(B)], img1.device)

    def match(self, kps1: Tensor, desc1: Tensor, kps2: Tensor, desc2: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        """Mutual-NN matches of two images' keypoints (K_i, 2) / descriptors (K_i, D): the matched
        points (M, 2) of each, closest first and at most ``max_matches``, as the cache keeps them,
        and their scores (M,) ``1 - distance / 2`` (the cache's score)."""
        i1, i2, dist = mutual_nn_match(desc1, desc2, self.max_distance)
        order = torch.argsort(dist, stable=True)[: self.max_matches]
        return kps1[i1[order]], kps2[i2[order]], 1.0 - dist[order].detach() / 2.0

    @staticmethod
    def pad_matches(matches: list[tuple[Tensor, Tensor, Tensor]], dev: torch.device) -> dict[str, Tensor]:
        """Per-pair matches (M_b, 2) x 2 and scores (M_b,) -> pts1, pts2 (B, N, 2) and score (B, N)
        zero-padded to the largest M_b, valid (B, N) bool, n_matches (B,) long."""
        n = torch.tensor([len(m[0]) for m in matches], dtype=torch.long)
        N = max(1, int(n.max()))
        pad = lambda p: torch.cat([p, p.new_zeros((N - len(p),) + tuple(p.shape[1:]))])
        valid = torch.arange(N)[None, :] < n[:, None]
        return {"pts1": torch.stack([pad(m[0]) for m in matches]), "pts2": torch.stack([pad(m[1]) for m in matches]),
                "score": torch.stack([pad(m[2]) for m in matches]), "valid": valid.to(dev), "n_matches": n}


def build_model(cfg: Mapping[str, Any], superpoint_init: str | Path, deepf_init: str | Path) -> EndToEnd:
    """EndToEnd from the ``superpoint`` stage's and the init variant's checkpoints."""
    sp = SuperPoint(width=float(cfg["width"]), precision=str(cfg["precision"]))
    load_checkpoint(superpoint_init, sp)
    df = make_model(cfg)
    load_checkpoint(deepf_init, df)
    model = EndToEnd(sp, df, cfg["extract"], bool(cfg["softargmax"]))
    for p in model.superpoint.parameters():
        p.requires_grad_(bool(cfg["train_fe"]))
    for p in model.deepf.parameters():
        p.requires_grad_(bool(cfg["train_pe"]))
    return model


def with_correspondences(model: EndToEnd, b: Mapping[str, Tensor], c: Mapping[str, Tensor] | None = None) -> tuple[dict[str, Tensor], Tensor]:
    """The batch ``b`` (ImagePairs.take) with its matches ``c`` (computed from its images when not
    given), restricted to pairs with >= 8 matches; also returns the kept mask (B,)."""
    if c is None:
        c = model.correspondences(b["img1"], b["img2"])
    keep = c["valid"].sum(1) >= MIN_POINTS
    out = {k: v[keep] for k, v in c.items() if k != "n_matches"}
    out.update({k: b[k][keep] for k in ("K1", "K2", "R", "t", "image_size")})
    return out, keep


def e2e_loss(model: EndToEnd, b: Mapping[str, Tensor], cfg: Mapping[str, Any], step: int) -> tuple[Tensor, dict[str, float]]:
    """The variant's loss (F-loss or pose-loss) of one image batch, plus ``keypoint_loss.weight``
    times the epipolar distance of its matched keypoints (:func:`deepfepe.pose.losses.keypoint_epipolar_loss`);
    NaN when no pair has 8 matches."""
    c, keep = with_correspondences(model, b)
    if not bool(keep.any()):
        return torch.tensor(float("nan")), {"pairs_used": 0.0}
    loss, parts = batch_loss(model.deepf, c, cfg, step)
    kl = cfg["keypoint_loss"]
    if float(kl["weight"]) > 0:
        aux = keypoint_epipolar_loss(c["pts1"], c["pts2"], c["valid"], c["K1"], c["K2"], c["R"], c["t"], float(kl["threshold_px"]))
        loss = loss + float(kl["weight"]) * aux
        parts["keypoint_loss"] = float(aux.detach())
    return loss, {**parts, "pairs_used": float(keep.sum()), "matches_mean": float(c["valid"].sum(1).float().mean())}


@torch.no_grad()
def validate_e2e(model: EndToEnd, pairs: ImagePairs, ev: Mapping[str, Any], dev: torch.device, batch_size: int = 8) -> dict[str, float]:
    """Full-pipeline validation (SuperPoint -> matches -> DeepF -> E -> recoverPose), scored like
    :func:`deepfepe.train.deepf.validate`; pairs with fewer than 8 matches fail."""
    was = model.training
    model.eval()
    P = len(pairs)
    R = np.tile(np.eye(3), (P, 1, 1))
    t = np.tile([0.0, 0.0, 1.0], (P, 1))  # placeholders of failed pairs (scored as failures)
    ok = np.zeros(P, bool)
    # A frame is in two pairs; describe each frame once (half of the SuperPoint passes).
    frames = torch.unique(torch.cat([pairs.first, pairs.second]))
    feats: dict[int, tuple[Tensor, Tensor]] = {}
    fast = InferenceSuperPoint(model.superpoint)  # the current weights, BatchNorm folded: what the cache stage will run
    for s in range(0, len(frames), 2 * batch_size):
        f = frames[s:s + 2 * batch_size]
        kps, desc = model.keypoints((pairs.images[f].to(dev, torch.float32) / 255.0)[:, None], network=fast)
        feats.update(zip(f.tolist(), zip(kps, desc)))
    for s in range(0, P, batch_size):
        idx = torch.arange(s, min(P, s + batch_size))
        m = [model.match(*feats[int(pairs.first[i])], *feats[int(pairs.second[i])]) for i in idx]
        c, keep = with_correspondences(model, pairs.take(idx, dev, images=False), model.pad_matches(m, dev))
        if not bool(keep.any()):
            continue
        F = model.deepf(c["pts1"], c["pts2"], c["valid"], c["image_size"], score=c["score"])["F"][:, -1].double().cpu().numpy()
        Rb, tb, okb = poses_from_fundamentals(F, c["pts1"].cpu().numpy(), c["pts2"].cpu().numpy(), c["valid"].cpu().numpy(),
                                              c["K1"].cpu().numpy(), c["K2"].cpu().numpy())
        where = idx[keep.cpu()].numpy()
        R[where], t[where], ok[where] = Rb, tb, okb
    model.train(was)
    return pose_scores(R, t, ok, pairs.R.numpy(), pairs.t.numpy(), ev)


# ----------------------------------------------------------------------------- training


def trainer_config(params: Mapping[str, Any], variant: str, run_seed: int = 0) -> dict[str, Any]:
    """``e2e.train`` plus the switches, the DeepF model and loss settings, the extraction settings
    and the variant's loss ('f' or 'pose'); run ``run_seed`` trains with ``e2e.train.seed + run_seed``."""
    e2e, pe = params["e2e"], params["pe"]
    return {**e2e["train"], "seed": int(e2e["train"]["seed"]) + int(run_seed), "train_fe": e2e["train_fe"], "train_pe": e2e["train_pe"], "softargmax": e2e["softargmax"],
            "model": pe["model"], "f_loss": pe["f_loss"], "pose_loss": pe["pose_loss"], "inlier_loss": pe["inlier_loss"],
            "keypoint_loss": e2e["keypoint_loss"],
            # With the adaptation on, the start may compete after it (deepfepe.train.adaptation.choose_publication).
            "publish": "last" if adaptation_iterations(params, variant) > 0 else "best",
            "extract": params["fe"]["extract"], "width": params["fe"]["width"], "precision": params["fe"]["precision"],
            "loss": params["variants"][variant]["loss"], **variant_f_loss_weight(params["variants"][variant])}


def optimiser_groups(model: EndToEnd, cfg: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Adam groups: DeepF at ``lr``, SuperPoint at ``fe_lr_factor * lr``.

    SuperPoint gets gradients only through the Softargmax offsets, but they reach its shared
    encoder, so every step also moves the descriptors that the (non-differentiable) matching
    depends on; a smaller rate fine-tunes the keypoints without re-drawing the matches.
    """
    return [{"params": list(model.deepf.parameters()), "lr_factor": 1.0},
            {"params": list(model.superpoint.parameters()), "lr_factor": float(cfg["fe_lr_factor"])}]


def check_gradient_path(cfg: Mapping[str, Any]) -> None:
    """Raise ValueError when no parameter can get a gradient (nothing would be trained)."""
    if not cfg["train_pe"] and not (cfg["train_fe"] and cfg["softargmax"]):
        why = "SuperPoint is frozen" if not cfg["train_fe"] else "Softargmax is off, the only gradient path into SuperPoint"
        raise ValueError(f"e2e: nothing to train: e2e.train_pe is false and {why}")


def train_end_to_end(cfg: Mapping[str, Any], train: ImagePairs, val: ImagePairs, ev: Mapping[str, Any],
                     superpoint_init: str | Path, deepf_init: str | Path, out_dir: str | Path,
                     log: MetricsLogger | None = None, progress: bool = True,
                     start_val: PairSet | None = None) -> dict[str, Any]:
    """Fine-tune SuperPoint and DeepF together (or resume); writes under ``out_dir``:
    ``best.pt`` / ``last.pt`` (both networks), and from the best step ``superpoint.pt`` and
    ``deepf.pt`` in the formats of the ``superpoint`` and ``pe_train`` stages.

    Args:
        cfg: :func:`trainer_config`.
        train, val: image pairs (:func:`read_image_pairs`).
        ev: ``evaluation`` (headline thresholds, failure error), for validation.
        superpoint_init, deepf_init: the starting checkpoints.
        start_val: the validation pairs' correspondence cache extracted with ``superpoint_init``
            and these ``extract`` settings (:func:`deepfepe.train.deepf.read_pairs`), or None.
            Given, the starting networks (``e2e.train.validate_start``) are scored on it with
            :func:`deepfepe.train.deepf.validate`, not by running SuperPoint on every validation
            frame again: at step 0 the end-to-end model's matches are the cache's (the same
            matches in the same order, coordinates within float rounding), so it is the same
            score in about a second instead of 20.
    Returns:
        summary: best validation metrics, best step, skipped (non-finite) steps, steps.
    """
    check_gradient_path(cfg)
    dev = device()
    out_dir = Path(out_dir)
    h = config_hash({**dict(cfg), "init": [str(superpoint_init), str(deepf_init)], "evaluation": dict(ev),
                     "start_validation": "cache" if start_val is not None else "images"})
    model, opt, state = start_or_resume(lambda: build_model(cfg, superpoint_init, deepf_init).to(dev), cfg, out_dir / "last.pt", h,
                                        param_groups=lambda m: optimiser_groups(m, cfg))
    start_fn = None if start_val is None else (lambda: validate(model.deepf, start_val, cfg, ev, dev))
    result = training_loop(model, opt, state, cfg, len(train), lambda idx, step: e2e_loss(model, train.take(idx, dev), cfg, step),
                           lambda: validate_e2e(model, val, ev, dev), out_dir, h, f"end-to-end ({cfg['loss']}-loss)", log, progress,
                           start_validate_fn=start_fn)
    export_parts(cfg, out_dir, h)
    return result


def export_parts(cfg: Mapping[str, Any], out_dir: str | Path, cfg_hash: str) -> None:
    """Split ``best.pt`` into ``superpoint.pt`` and ``deepf.pt`` (one network each, read by the
    cache and evaluate stages like the pre-trained checkpoints)."""
    out_dir = Path(out_dir)
    model = EndToEnd(SuperPoint(width=float(cfg["width"]), precision=str(cfg["precision"])), make_model(cfg), cfg["extract"])
    state = load_checkpoint(out_dir / "best.pt", model)
    save_checkpoint(out_dir / "superpoint.pt", model.superpoint, None, state, cfg_hash)
    save_checkpoint(out_dir / "deepf.pt", model.deepf, None, state, cfg_hash)
