"""DeepF training from the HDF5 correspondence cache with the F-loss or the pose-loss.

The cache is read once, in slices, into memory (a default-profile train split is about 13 MB),
so steps never wait on disk or decode images. Each step draws ``batch_size`` pairs from
(seed, step) generators, so a job resumed from ``last.pt`` makes the same draws as an
uninterrupted run (see :mod:`deepfepe.train.checkpoint`). Validation every ``val_every`` steps
scores the final estimate of every validation pair exactly as the evaluation stage does
(E = K2^T F K1, cv2.recoverPose on all valid matches) and keeps the checkpoint with the best
mean of the rotation and translation inlier ratios.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import torch

from deepfepe.features.cache import CorrespondenceCache
from deepfepe.geometry import GeometryError
from deepfepe.pose.deepf import DeepF, length_chunks, make_model, trimmed_length
from deepfepe.pose.deepf_pose import poses_from_fundamentals
from deepfepe.pose.losses import clamp_schedule, f_loss, inlier_labels, inlier_loss, make_virtual_correspondences, pose_loss
from deepfepe.train.motion_augment import augment_motion, motion_augment_on
from deepfepe.train.checkpoint import config_hash, end_of_step, finite_step, learning_rate, validate_start, start_or_resume, step_generators, summary
from deepfepe.checkpoint_files import device, save_checkpoint
from deepfepe.geometry import pose_errors
from deepfepe.paths import cache_frame_step, draws_stereo_pairs, has_stereo_pairs, variant_iterations
from deepfepe.progress import progress_bar

MetricsLogger = Callable[[Mapping[str, float], int], None]
FIELDS = ("pts1", "pts2", "score", "valid", "K1", "K2", "R", "t", "image_size")


@dataclass
class PairSet:
    """All pairs of one cache file as tensors: pts1, pts2 (P, N, 2) float32 pixels; score (P, N)
    float32 match scores (higher is better); valid (P, N) bool; K1, K2 (P, 3, 3), R (P, 3, 3),
    t (P, 3) float64; image_size (P, 2) float32 (h, w)."""

    pts1: torch.Tensor
    pts2: torch.Tensor
    score: torch.Tensor
    valid: torch.Tensor
    K1: torch.Tensor
    K2: torch.Tensor
    R: torch.Tensor
    t: torch.Tensor
    image_size: torch.Tensor

    def __len__(self) -> int:
        return int(self.pts1.shape[0])

    def take(self, idx: torch.Tensor | np.ndarray, dev: torch.device, max_matches: int | None = None,
             rng: np.random.Generator | None = None) -> dict[str, torch.Tensor]:
        """The pairs ``idx`` (B,) as a dict of tensors on ``dev``, trailing all-padding columns cut
        (DeepF is invariant to padding, and caches put the valid matches first: about 2x less work).

        With ``max_matches`` M, each pair keeps a random M of its valid matches (drawn from ``rng``,
        all of them where it has fewer), so the batch is at most M columns wide.
        """
        idx = torch.as_tensor(idx, dtype=torch.long)
        b = {k: getattr(self, k)[idx] for k in FIELDS}
        if max_matches is not None and b["valid"].shape[1] > max_matches:
            if rng is None:
                raise ValueError("take(max_matches=...) needs the step's rng")
            # Random keys, padding last: the first M columns of the sort are a uniform sample of
            # each row's valid matches.
            keys = torch.from_numpy(rng.random(tuple(b["valid"].shape)))
            keys[~b["valid"]] = 2.0
            cols = torch.argsort(keys, dim=1)[:, :max_matches]
            for k in ("pts1", "pts2"):
                b[k] = torch.gather(b[k], 1, cols[..., None].expand(-1, -1, 2))
            for k in ("score", "valid"):
                b[k] = torch.gather(b[k], 1, cols)
        n = trimmed_length(b["valid"])
        for k in ("pts1", "pts2", "score", "valid"):
            b[k] = b[k][:, :n]
        return {k: v.to(dev) for k, v in b.items()}


def read_pairs(path: str | Path, batch_size: int = 512, min_valid: int = 8, stereo: bool = True) -> PairSet:
    """Read every pair of a cache with at least ``min_valid`` valid matches (the 8-point needs 8);
    with ``stereo`` False, its consecutive-frame pairs only (a stereo pair has ``frame1 == frame2``,
    :mod:`deepfepe.features.cache`)."""
    parts: dict[str, list[np.ndarray]] = {k: [] for k in FIELDS}
    with CorrespondenceCache(path) as cache:
        # The frame indices are read only to drop the stereo pairs.
        for b in cache.batches(batch_size, FIELDS if stereo else (*FIELDS, "frame1", "frame2")):
            keep = b["valid"].sum(1) >= min_valid
            if not stereo:
                keep &= b["frame1"] != b["frame2"]
            for k in FIELDS:
                parts[k].append(b[k][keep])
    arrays = {k: np.concatenate(v) for k, v in parts.items()}
    if len(arrays["pts1"]) == 0:
        raise ValueError(f"{path}: no pair has {min_valid} or more valid matches to train on")
    f32 = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float32))
    f64 = lambda a: torch.from_numpy(np.ascontiguousarray(a, np.float64))
    return PairSet(f32(arrays["pts1"]), f32(arrays["pts2"]), f32(arrays["score"]), torch.from_numpy(arrays["valid"].astype(bool)),
                   f64(arrays["K1"]), f64(arrays["K2"]), f64(arrays["R"]), f64(arrays["t"]), f32(arrays["image_size"]))


def batch_loss(model: DeepF, b: Mapping[str, torch.Tensor], cfg: Mapping[str, Any], step: int) -> tuple[torch.Tensor, dict[str, float]]:
    """Loss of one batch: the F-loss on virtual correspondences or the pose-loss, by ``cfg['loss']``,
    plus ``inlier_loss.weight`` times the inlier loss (:func:`deepfepe.pose.losses.inlier_loss`); a
    pose-loss with ``cfg['f_loss_weight']`` w > 0 adds w times the F-loss."""
    out = model(b["pts1"], b["pts2"], b["valid"], b["image_size"], score=b["score"])
    F = out["F"]  # (B, D, 3, 3)
    def f_part() -> torch.Tensor:
        fl = cfg["f_loss"]
        v1, v2, vv = make_virtual_correspondences(b["K1"], b["K2"], b["R"], b["t"], b["image_size"], fl)
        return f_loss(F, v1, v2, vv, b["image_size"], clamp=float(fl["clamp"]), coords=str(fl["coords"]))

    if cfg["loss"] == "f":
        loss = f_part()
        parts = {"f_loss": float(loss.detach())}
    else:
        pl = cfg["pose_loss"]
        c_r, c_t = clamp_schedule(step, [{"from_step": 0, "c_r": pl["c_r"], "c_t": pl["c_t"]}, *pl["schedule"]])
        loss, stats = pose_loss(F, b["K1"], b["K2"], b["R"], b["t"], c_r=c_r, c_t=c_t, lambda_rt=float(pl["lambda_rt"]),
                                rule=str(pl["selection"]), pts1=b["pts1"], pts2=b["pts2"], valid=b["valid"])
        parts = {"pose_loss": float(loss.detach()), "c_r": c_r, "c_t": c_t, **{k: float(v) for k, v in stats.items()}}
        fw = float(cfg.get("f_loss_weight", 0.0))
        if fw > 0:
            fpart = f_part()
            loss = loss + fw * fpart
            parts["f_loss"] = float(fpart.detach())
    il = cfg["inlier_loss"]
    if float(il["weight"]) > 0:
        labels = inlier_labels(b["pts1"], b["pts2"], b["valid"], b["K1"], b["K2"], b["R"], b["t"], float(il["threshold_px"]))
        aux = inlier_loss(out["logits"], labels, b["valid"])
        loss = loss + float(il["weight"]) * aux
        parts["inlier_loss"] = float(aux.detach())
    return loss, parts


@torch.no_grad()
def predict_fundamentals(model: DeepF, pairs: PairSet, dev: torch.device) -> np.ndarray:
    """Final-pass F (P, 3, 3) float64 of every pair, in eval mode (length-sorted chunks,
    :func:`deepfepe.pose.deepf.length_chunks`)."""
    was = model.training
    model.eval()
    out = np.zeros((len(pairs), 3, 3))
    for idx in length_chunks(pairs.valid.sum(1).numpy()):
        b = pairs.take(torch.from_numpy(idx), dev)
        out[idx] = model(b["pts1"], b["pts2"], b["valid"], b["image_size"], score=b["score"])["F"][:, -1].double().cpu().numpy()
    model.train(was)
    return out


def validate(model: DeepF, pairs: PairSet, cfg: Mapping[str, Any], ev: Mapping[str, Any], dev: torch.device) -> dict[str, float]:
    """Inlier ratios at the headline thresholds, mean / median errors and their score on ``pairs``."""
    F = predict_fundamentals(model, pairs, dev)
    R, t, ok = poses_from_fundamentals(F, pairs.pts1.numpy(), pairs.pts2.numpy(), pairs.valid.numpy(), pairs.K1.numpy(), pairs.K2.numpy())
    return pose_scores(R, t, ok, pairs.R.numpy(), pairs.t.numpy(), ev)


def pose_scores(R: np.ndarray, t: np.ndarray, ok: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray,
                ev: Mapping[str, Any]) -> dict[str, float]:
    """Validation metrics of estimated poses R (P, 3, 3), t (P, 3), ok (P,) against R_gt, t_gt: the
    headline inlier ratios, their mean (``score``), mean / median errors; failed pairs get
    ``ev['failure_error_deg']``, as in the evaluation stage."""
    r, tr = pose_errors(R, t, R_gt, t_gt, ok=ok, failure_error_deg=float(ev["failure_error_deg"]))
    rot_in = float(np.mean(r < float(ev["rotation_threshold_deg"])))
    trans_in = float(np.mean(tr < float(ev["translation_threshold_deg"])))
    return {"rot_inlier": rot_in, "trans_inlier": trans_in, "score": 0.5 * (rot_in + trans_in),
            "rot_mean": float(r.mean()), "rot_median": float(np.median(r)), "trans_mean": float(tr.mean()),
            "trans_median": float(np.median(tr)), "failed": float((~ok).sum())}


def published_choice(publish: str, from_init: bool) -> str:
    """What ``best.pt`` holds, 'best' or 'last', for ``pe.train.publish`` and whether the run starts
    from an init: ``last_if_init`` is 'last' for a fine-tuning phase (Si-Df-fp from Si-Df-f) and
    'best' for a run from scratch."""
    if publish == "last_if_init":
        return "last" if from_init else "best"
    if publish not in ("best", "last"):
        raise ValueError(f"pe.train.publish must be best, last or last_if_init, got {publish!r}")
    return publish


def train_deepf(cfg: Mapping[str, Any], train: PairSet, val: PairSet, ev: Mapping[str, Any], init: str | Path | None,
                out_dir: str | Path, log: MetricsLogger | None = None, progress: bool = True) -> dict[str, Any]:
    """Train (or resume) DeepF; writes ``best.pt`` and ``last.pt`` under ``out_dir``.

    Args:
        cfg: ``pe.train`` settings (iterations, batch_size, lr, seed, val_every, checkpoint_every,
            max_grad_norm) plus ``model``, ``f_loss``, ``pose_loss`` and ``loss`` ('f' or 'pose').
        train, val: the pairs (:func:`read_pairs`).
        ev: ``evaluation`` (headline thresholds, failure error) for validation.
        init: checkpoint to start from (the ``-fp`` variants start from ``-f``), or None; with
            ``publish: last_if_init`` it decides what ``best.pt`` holds (:func:`published_choice`).
    Returns:
        summary: best validation metrics, best step, skipped (non-finite) steps, steps.
    """
    dev = device()
    out_dir = Path(out_dir)
    cfg = {**dict(cfg), "publish": published_choice(str(cfg.get("publish", "best")), init is not None)}
    # The evaluation thresholds pick the best checkpoint, so they belong to the configuration too.
    h = config_hash({**dict(cfg), "init": str(init) if init else None, "evaluation": dict(ev)})

    model, opt, state = start_or_resume(lambda: make_model(cfg).to(dev), cfg, out_dir / "last.pt", h, init)
    m = cfg.get("max_matches")

    aug = cfg.get("motion_augment")
    augmenting = motion_augment_on(aug)

    def step_loss(idx: np.ndarray, step: int) -> tuple[torch.Tensor, dict[str, float]]:
        # Own streams (seed, step, 1) and (seed, step, 2): the pair draw of training_loop stays as it was.
        rng = np.random.default_rng([int(cfg["seed"]), step, 1]) if m else None
        b = train.take(idx, dev, int(m) if m else None, rng)
        if augmenting:
            b = augment_motion(b, aug, np.random.default_rng([int(cfg["seed"]), step, 2]))
        return batch_loss(model, b, cfg, step)

    return training_loop(model, opt, state, cfg, len(train), step_loss,
                         lambda: validate(model, val, cfg, ev, dev), out_dir, h, f"deepf ({cfg['loss']}-loss)", log, progress)


def training_loop(model: torch.nn.Module, opt: torch.optim.Optimizer, state: Any, cfg: Mapping[str, Any], n_train: int,
                  step_loss: Callable[[np.ndarray, int], tuple[torch.Tensor, dict[str, float]]],
                  validate_fn: Callable[[], dict[str, float]], out_dir: Path, cfg_hash: str, desc: str,
                  log: MetricsLogger | None = None, progress: bool = True,
                  start_validate_fn: Callable[[], dict[str, float]] | None = None) -> dict[str, Any]:
    """The step loop of the DeepF and end-to-end trainers, from ``state.step`` to ``cfg['iterations']``.

    Step k draws ``batch_size`` of the ``n_train`` training items from the (seed, k) generator,
    ``step_loss(idx, k)`` gives (loss, logged parts), the step is taken only when loss and gradients
    are finite (a degenerate weighted design counts as non-finite), then validation and checkpoints
    (:func:`deepfepe.train.checkpoint.end_of_step`, best by ``score``). With ``cfg['validate_start']``
    the starting weights are validated first and compete for the best checkpoint
    (:func:`deepfepe.train.checkpoint.validate_start`); with ``cfg['publish'] == 'last'`` the last
    step's weights are ``best.pt`` whatever validated best. ``start_validate_fn`` (default
    ``validate_fn``) scores the starting weights: the end-to-end trainer reads them off the frozen
    validation cache. Returns :func:`summary`, ``published_step`` (the step whose weights
    ``best.pt`` holds), and the validation metrics of the start (``start``, None when not
    validated) and of the published step (``published``, None when it was not validated).
    """
    if cfg.get("validate_start"):
        validate_start(state, model, out_dir, cfg_hash, start_validate_fn or validate_fn, "score", log)
    model.train()
    bs = min(int(cfg["batch_size"]), n_train)
    bar = progress_bar(int(cfg["iterations"]), desc, enabled=progress, initial=state.step)
    while state.step < int(cfg["iterations"]):
        rng, _ = step_generators(int(cfg["seed"]), state.step)
        idx = rng.choice(n_train, size=bs, replace=False)
        lr = learning_rate(cfg, state.step)
        for group in opt.param_groups:
            group["lr"] = lr * float(group.get("lr_factor", 1.0))
        try:
            loss, parts = step_loss(idx, state.step)
            ok, gnorm = finite_step(loss, model, opt, cfg.get("max_grad_norm"))
        except GeometryError:  # a degenerate weighted design: skipped like a non-finite step
            loss, parts, ok, gnorm = torch.tensor(float("nan")), {}, False, float("nan")
        state.skipped_steps += int(not ok)
        state.step += 1
        bar.set_loss(float(loss.detach()))
        bar.update(1)
        if log:
            log({"loss": float(loss.detach()), "grad_norm": gnorm, "lr": lr, "skipped_steps": float(state.skipped_steps),
                 **parts}, state.step)
        end_of_step(state, cfg, model, opt, out_dir, cfg_hash, validate_fn, "score", log)
    bar.close()
    publish = cfg.get("publish", "best")
    if publish == "last":  # end_of_step published the best validated step; the last one replaces it
        save_checkpoint(out_dir / "best.pt", model, None, state, cfg_hash)
    published = state.step if publish == "last" else state.best_step
    scored = {e["step"]: e for e in state.history}
    return {**summary(state), "published_step": published, "start": scored.get(0.0), "published": scored.get(float(published))}


def uses_stereo_pairs(cfg: Mapping[str, Any], adaptation: bool = False) -> bool:
    """Whether a training phase (:func:`trainer_config`; ``adaptation``: an end-to-end adaptation)
    draws the cache's stereo pairs (a configuration without ``stereo_pairs``, whose train split has
    none or which draws none, draws none)."""
    return draws_stereo_pairs(str(cfg.get("stereo_pairs", "none")), str(cfg["loss"]), adaptation)


def trainer_config(params: Mapping[str, Any], variant: str, run_seed: int = 0, adaptation: bool = False) -> dict[str, Any]:
    """``pe.train`` plus the model and loss settings, and the variant's loss ('f' or 'pose'); run
    ``run_seed`` (one of ``seeds``) trains with seed ``pe.train.seed + run_seed``. A variant's
    ``steps_fraction`` scales ``pe.train.iterations`` (:func:`deepfepe.paths.variant_iterations`;
    the schedules stretch with it). ``adaptation``: the configuration of the variant's end-to-end
    adaptation (it decides whether ``pe.train.stereo_pairs: adaptation`` draws stereo pairs, and an
    adaptation extracts its own, so it does not depend on the cache stage's ``cache_frame_step``)."""
    pe = params["pe"]
    v = params["variants"][variant]
    train = dict(pe["train"])
    if not motion_augment_on(train.get("motion_augment")):  # off: hashes as before, so checkpoints still resume
        train.pop("motion_augment", None)
    # A phase that draws no stereo pairs trains on the consecutive pairs alone, the same pairs in the
    # same order as from a cache without them: it hashes as a run without stereo pairs. So does a
    # phase on a cache stage's train cache that keeps none of its features' (cache_frame_step 0).
    stereo = params["domains"][pe["domain"]].get("stereo")
    if not (has_stereo_pairs(stereo, "train")
            and (adaptation or cache_frame_step(stereo, v["features"]) > 0)
            and draws_stereo_pairs(str(train.get("stereo_pairs", "none")), str(v["loss"]), adaptation)):
        train.pop("stereo_pairs", None)
    return {**train, "iterations": variant_iterations(params, variant), "seed": int(pe["train"]["seed"]) + int(run_seed),
            "model": pe["model"], "f_loss": pe["f_loss"], "pose_loss": pe["pose_loss"], "inlier_loss": pe["inlier_loss"], "loss": v["loss"],
            **variant_f_loss_weight(v)}


def variant_f_loss_weight(v: Mapping[str, Any]) -> dict[str, float]:
    """``{"f_loss_weight": w}`` for a variant that sets it (a pose-loss variant keeping the F-loss),
    else ``{}``: configurations without it hash as before, so their checkpoints still resume."""
    return {"f_loss_weight": float(v["f_loss_weight"])} if float(v.get("f_loss_weight", 0.0)) > 0 else {}


