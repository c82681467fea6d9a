"""DeepF adapted to an end-to-end run's fine-tuned SuperPoint (``e2e.adapt``).

The image steps move SuperPoint's keypoints (with ``e2e.keypoint_loss``, towards their true
epipolar lines), but a hundred steps of two image pairs barely move DeepF, which still weighs the
matches as it learned to on the pre-trained SuperPoint's cache. This phase extracts ``pe.domain``'s
train and val splits with the fine-tuned SuperPoint, with the cache stage's extractor, and continues
DeepF on them with the variant's loss for ``e2e.adapt.iterations`` steps, times the variant's
``adapt_steps_fraction`` (:func:`deepfepe.paths.adaptation_iterations`; ``pe.train``'s other
settings, its publish rule included). Where the phase draws stereo pairs
(:func:`deepfepe.paths.draws_stereo_pairs`), its train cache holds every one of the train split's
stereo pairs (``domains.<d>.stereo.frame_step``), of which the cache stage's train caches keep a
sparser share (``cache_frame_step``) or none. A run that published
its start holds the pre-trained SuperPoint, whose matches DeepF was trained on: there is nothing
to adapt to, and it is skipped.

With the adaptation on, the image steps publish their last step (:func:`deepfepe.train.end_to_end.trainer_config`):
they alone leave DeepF weighing matches it was not trained on, so their validation score says
little about what the adapted pair of networks scores. ``e2e.adapt.publish`` then decides
(:func:`choose_publication`): ``last`` publishes the adapted networks; ``better`` lets the start
compete, scored by the same validation function on the val split extracted by the cache stage's
extractor, each pair of networks with its own SuperPoint.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

from deepfepe.features.correspondences import build_cache, same_superpoint
from deepfepe.io import copy_file, file_digest
from deepfepe.paths import adaptation_iterations
from deepfepe.train.deepf import MetricsLogger, read_pairs, train_deepf, uses_stereo_pairs
from deepfepe.train.deepf import trainer_config as deepf_trainer_config


def adaptation_config(params: Mapping[str, Any], variant: str, run_seed: int, features_sha: str) -> dict[str, Any]:
    """``pe.train`` for the variant's loss with :func:`deepfepe.paths.adaptation_iterations` steps;
    ``features_sha`` (the fine-tuned SuperPoint's file digest) joins the configuration, so a
    checkpoint of an adaptation to other features is never resumed."""
    return {**deepf_trainer_config(params, variant, run_seed, adaptation=True), "iterations": adaptation_iterations(params, variant),
            "features_sha256": features_sha}


def _prefixed(log: MetricsLogger | None, prefix: str) -> MetricsLogger | None:
    """``log`` with every metric renamed ``prefix + name`` (the adaptation's steps restart at 0)."""
    if log is None:
        return None
    return lambda metrics, step: log({prefix + k: v for k, v in metrics.items()}, step)


def adapt_deepf(params: Mapping[str, Any], variant: str, run_seed: int, e2e_dir: str | Path, base_superpoint: str | Path,
                log: MetricsLogger | None = None, progress: bool = True) -> dict[str, Any] | None:
    """Adapt the end-to-end run's DeepF in ``e2e_dir`` to its SuperPoint; ``deepf.pt`` then holds the adapted network.

    Args:
        params: the run's parameters (``e2e.adapt``, ``pe``, ``fe.extract``, the domain).
        variant, run_seed: the end-to-end variant and its run seed.
        e2e_dir: the ``e2e-train`` output folder: ``superpoint.pt`` and ``deepf.pt`` of the image
            steps' published step. Writes ``adapt/train.h5``, ``adapt/val.h5`` (pe.domain's splits
            extracted with that SuperPoint), ``adapt/init.pt``, ``adapt/best.pt`` / ``last.pt``
            (``last.pt`` resumes), then replaces ``deepf.pt`` with ``adapt/best.pt``.
        base_superpoint: the ``superpoint`` stage's checkpoint the run started from.
        log: per-step metrics logger; names get the prefix ``adapt_``.
    Returns:
        the DeepF trainer's summary, or None when skipped (its adaptation steps are 0, or the
        run published its start, so that its SuperPoint is ``base_superpoint``).
    """
    if adaptation_iterations(params, variant) == 0:
        return None
    e2e_dir = Path(e2e_dir)
    sp = e2e_dir / "superpoint.pt"
    if same_superpoint(sp, base_superpoint, float(params["fe"]["width"])):
        return None
    out = e2e_dir / "adapt"
    out.mkdir(parents=True, exist_ok=True)
    dom = params["pe"]["domain"]
    cfg = adaptation_config(params, variant, run_seed, file_digest(sp))
    stereo = uses_stereo_pairs(cfg, adaptation=True)
    # The train split's stereo pairs are extracted only where this phase draws them, and then all
    # of them (every frame_step-th frame's); the val cache holds the pairs of the cache stage's.
    caches = {s: build_cache(params, "superpoint", dom, s, out / f"{s}.h5", progress=progress, model=sp,
                              with_stereo=stereo or s != "train", all_stereo=s == "train")
              for s in ("train", "val")}
    # The image steps' DeepF: deepf.pt is replaced below, and a rerun exports it again before coming here.
    copy_file(e2e_dir / "deepf.pt", out / "init.pt")
    summary = train_deepf(cfg, read_pairs(caches["train"], stereo=stereo), read_pairs(caches["val"]), params["evaluation"], out / "init.pt", out,
                          _prefixed(log, "adapt_"), progress=progress)
    copy_file(out / "best.pt", e2e_dir / "deepf.pt")
    return summary


def choose_publication(summary: dict[str, Any], adapted: Mapping[str, Any] | None, e2e_dir: str | Path,
                       superpoint_init: str | Path, deepf_init: str | Path, rule: str) -> dict[str, Any]:
    """Keep the adapted networks in ``e2e_dir`` (``rule`` 'last', or 'better' where they validated
    better than the start) or publish the start.

    Args:
        summary: the image steps' summary (:func:`deepfepe.train.end_to_end.train_end_to_end`);
            ``summary['start']`` holds the starting networks' validation metrics (None when the
            start was not validated).
        adapted: :func:`adapt_deepf`'s summary, or None when it was skipped.
        e2e_dir: the ``e2e-train`` output folder; with the start published, its ``superpoint.pt``
            and ``deepf.pt`` become copies of ``superpoint_init`` and ``deepf_init``.
        rule: ``e2e.adapt.publish``, 'last' or 'better'.
    Returns:
        the run's summary: ``adapt`` (the adaptation's best / published steps and metrics, or None)
        and ``published``: 'adapted', 'start', or 'image steps' (no adaptation). With the start
        published, ``published_step`` and ``best_step`` are 0 and ``best`` is the start's metrics,
        as when the image steps publish it themselves.
    """
    if rule not in ("last", "better"):
        raise ValueError(f"e2e.adapt.publish must be last or better, got {rule!r}")
    out = {**summary, "adapt": None, "published": "image steps"}
    if adapted is None:
        return out
    out["adapt"] = {k: adapted[k] for k in ("best", "best_step", "published_step", "published", "steps", "skipped_steps")}
    start, mine = summary.get("start"), adapted.get("published")
    # The adapted networks must beat the start, as every fine-tuning step must (ties keep the start).
    if rule == "better" and start is not None and mine is not None and float(start["score"]) >= float(mine["score"]):
        copy_file(superpoint_init, Path(e2e_dir) / "superpoint.pt")
        copy_file(deepf_init, Path(e2e_dir) / "deepf.pt")
        out.update(published="start", published_step=0, best_step=0, best=start)
    else:
        out["published"] = "adapted"
    return out
