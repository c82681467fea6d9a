"""Where each stage writes, as patterns shared by the Snakefile and the stage commands.

Everything generated for a profile lives under ``data/<profile>/`` (the rendered scenes' roots
are parameters), so profiles never overwrite each other; reports go to ``reports/``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

PATTERNS = {
    "scene_poses": "{data}/scenes/{domain}/poses/{seq}.txt",
    "scene_seq": "{data}/scenes/{domain}/sequences/{seq}",
    "cache": "{data}/cache/{features}/{domain}/{split}.h5",
    "pairs": "{data}/eval/{variant}/{domain}/seed{seed}/pairs.csv",
    "metrics": "{data}/eval/{variant}/{domain}/seed{seed}/metrics.json",
    "vo": "{data}/eval/{variant}/vo/seed{seed}/vo.json",
    "diagnose": "{data}/eval/{variant}/{domain}/seed{seed}/diagnose.json",
    "correspondences": "{data}/eval/correspondences/{features}/{domain}.json",
    "tables": "reports/tables.tex",
    "report_metrics": "reports/metrics.json",
    "figure_cdf": "reports/figures/cdf_{domain}.png",
    "figure_pair": "reports/figures/pair_{domain}.png",
    "figure_keypoints": "reports/figures/keypoints.png",
    "figure_comparison": "reports/figures/comparison.png",
    "figure_vo": "reports/figures/vo_trajectories.png",
    "figure_curves": "reports/figures/training_curves.png",
    "figure_keypoint_distribution": "reports/figures/keypoint_distribution_{variant}.png",
    # The data behind the figures, for `dvc plots show / diff` (plot definitions in dvc.yaml).
    "plot_cdf": "reports/plots/cdf_{error}_{domain}.csv",
    "plot_training": "reports/plots/training_{curve}.csv",
    "summary": "reports/summary.md",
    "bootstrap": "reports/bootstrap.tex",
    "benchmarks_report": "reports/benchmarks.md",
    "mlflow_init": "{data}/mlflow/init.json",
    "shapes": "{data}/fe/shapes/{split}.h5",
    "magicpoint": "{data}/fe/magicpoint/best.pt",
    "magicpoint_metrics": "{data}/fe/magicpoint/metrics.json",
    "ha_labels": "{data}/fe/labels/{domain}/{split}.h5",
    "superpoint": "{data}/fe/superpoint/best.pt",
    "superpoint_metrics": "{data}/fe/superpoint/metrics.json",
    "pe_model": "{data}/pe/{variant}/seed{seed}/best.pt",
    "pe_metrics": "{data}/pe/{variant}/seed{seed}/metrics.json",
    "e2e_superpoint": "{data}/e2e/{variant}/seed{seed}/superpoint.pt",
    "e2e_deepf": "{data}/e2e/{variant}/seed{seed}/deepf.pt",
    "e2e_metrics": "{data}/e2e/{variant}/seed{seed}/metrics.json",
    "e2e_cache": "{data}/e2e/{variant}/seed{seed}/cache/{domain}/{split}.h5",
    "e2e_correspondences": "{data}/e2e/{variant}/seed{seed}/correspondences/{domain}.json",
}

# The figures' data files: one CDF table per error and domain, one training-curve table per kind
# (DeepF pre-training and end-to-end apart: their step counts differ).
CDF_ERRORS = ("rotation", "translation")
TRAINING_CURVES = ("loss_pe", "loss_e2e", "validation_pe", "validation_e2e")

# Per-rule log files; the dvc.yaml generator reads a job's wildcards back from its log path.
LOGS = {
    "mlflow_init": "{data}/logs/mlflow_init.log",
    "render": "{data}/logs/render/{domain}/{seq}.log",
    "cache": "{data}/logs/cache/{features}/{domain}/{split}.log",
    "correspondences": "{data}/logs/correspondences/{features}/{domain}.log",
    "evaluate": "{data}/logs/evaluate/{variant}/{domain}/seed{seed}.log",
    "vo": "{data}/logs/vo/{variant}/seed{seed}.log",
    "diagnose": "{data}/logs/diagnose/{variant}/{domain}/seed{seed}.log",
    "figures": "{data}/logs/figures/{domain}.log",
    "keypoint_figure": "{data}/logs/keypoint_figure.log",
    "tables": "{data}/logs/tables.log",
    "summary": "{data}/logs/summary.log",
    "paper_figures": "{data}/logs/paper_figures.log",
    "keypoint_distribution": "{data}/logs/keypoint_distribution/{variant}.log",
    "shapes": "{data}/logs/shapes/{split}.log",
    "magicpoint": "{data}/logs/magicpoint.log",
    "ha_labels": "{data}/logs/ha_labels/{domain}/{split}.log",
    "superpoint": "{data}/logs/superpoint.log",
    "pe_train": "{data}/logs/pe_train/{variant}/seed{seed}.log",
    "e2e_train": "{data}/logs/e2e_train/{variant}/seed{seed}.log",
    "e2e_cache": "{data}/logs/e2e_cache/{variant}/seed{seed}/{domain}/{split}.log",
    "e2e_correspondences": "{data}/logs/e2e_correspondences/{variant}/seed{seed}/{domain}.log",
}


def data_dir(params: Mapping[str, Any]) -> str:
    """``data/<profile>``."""
    return f"data/{params['profile']}"


def path(params: Mapping[str, Any], kind: str, **fields: str) -> Path:
    """One concrete path, e.g. ``path(p, 'metrics', variant='Si-Ran', domain='synth-kitti')``."""
    return Path(PATTERNS[kind].format(data=data_dir(params), **fields))


def features_of(params: Mapping[str, Any], variant: str) -> str:
    """The correspondence cache a variant reads (its features)."""
    return str(params["variants"][variant]["features"])


def variant_seeds(params: Mapping[str, Any], variant: str) -> list[int]:
    """The run seeds a variant is trained and evaluated with: every one of ``seeds`` for a trained
    (deepf) variant; only the first for the others, whose results do not depend on it (the data,
    SIFT, RANSAC and the frozen SuperPoint are the same for every seed)."""
    seeds = [int(s) for s in params["seeds"]]
    return seeds if params["variants"][variant]["pose"] == "deepf" else seeds[:1]


def _share(steps: int, fraction: float) -> int:
    """``fraction`` of ``steps``, rounded, at least 1."""
    return max(1, int(round(steps * fraction)))


def variant_iterations(params: Mapping[str, Any], variant: str) -> int:
    """The DeepF steps a variant trains on the cache: ``pe.train.iterations`` times its
    ``steps_fraction`` (default 1), rounded, at least 1."""
    return _share(int(params["pe"]["train"]["iterations"]), float(params["variants"][variant].get("steps_fraction", 1.0)))


def adaptation_iterations(params: Mapping[str, Any], variant: str) -> int:
    """The DeepF steps an end-to-end variant adapts to its fine-tuned SuperPoint's matches
    (:mod:`deepfepe.train.adaptation`): ``e2e.adapt.iterations`` times its ``adapt_steps_fraction``
    (default 1), rounded; 0 when ``e2e.adapt.iterations`` is 0, else at least 1."""
    base = int(params["e2e"]["adapt"]["iterations"])
    if base == 0:
        return 0
    return _share(base, float(params["variants"][variant].get("adapt_steps_fraction", 1.0)))


def diagnosed_variants(params: Mapping[str, Any]) -> list[str]:
    """The variants the diagnose stage runs for: those of ``evaluation.diagnose.variants`` that are
    configured and estimate with DeepF, in that order."""
    variants = params["variants"]
    return [v for v in params["evaluation"]["diagnose"]["variants"] if v in variants and variants[v]["pose"] == "deepf"]


def reusable_source(params: Mapping[str, Any], variant: str) -> str | None:
    """The variant whose evaluation and diagnosis ``variant``'s may copy: its ``init`` (None when
    it has none, or when the two cannot score the same cache).

    A fine-tuning run whose validation never beat its start publishes the start: exactly the
    init's DeepF weights. A frozen-feature variant then scores the init's own cache (Si-Df-fp and
    Si-Df-f both read the SIFT cache), and an end-to-end variant a byte-for-byte copy of the frozen
    SuperPoint cache (the ``e2e_cache`` stage's reuse), when its init is a frozen SuperPoint
    variant. Scoring them again would repeat the init's evaluation; the evaluate and diagnose
    stages copy it instead when both inputs are identical (:mod:`deepfepe.evaluate.reuse`), and
    compute otherwise.
    """
    v = params["variants"][variant]
    init = v["init"]
    if v["pose"] != "deepf" or init not in params["variants"]:
        return None
    src = params["variants"][init]
    if src["pose"] != "deepf" or src["end_to_end"]:
        return None
    same_cache = src["features"] == ("superpoint" if v["end_to_end"] else v["features"])
    return init if same_cache else None


def ransac_baseline(params: Mapping[str, Any], variant: str) -> str | None:
    """The RANSAC variant on the same features as ``variant`` (e.g. Sp-Ran for Sp-Df-f and
    Sp-Df-fp-end), whose evaluation holds the RANSAC inlier sets the diagnose stage reports; None
    when no such variant is configured."""
    feats = features_of(params, variant)
    return next((v for v, d in params["variants"].items() if d["pose"] == "ransac" and d["features"] == feats), None)


def is_end_to_end(params: Mapping[str, Any], variant: str) -> bool:
    """Whether a variant fine-tunes SuperPoint end to end (its own cache and DeepF checkpoint)."""
    return bool(params["variants"][variant]["end_to_end"])


def variant_cache(params: Mapping[str, Any], variant: str, domain: str, seed: int | str, split: str = "test") -> Path:
    """The correspondence cache a variant is evaluated on: its features' cache, or for an
    end-to-end variant the one re-extracted with its fine-tuned SuperPoint (of run ``seed``)."""
    if is_end_to_end(params, variant):
        return path(params, "e2e_cache", variant=variant, domain=domain, split=split, seed=str(seed))
    return path(params, "cache", features=features_of(params, variant), domain=domain, split=split)


def correspondence_source(params: Mapping[str, Any], variant: str) -> str:
    """Whose correspondences a variant uses: its features ('sift', 'superpoint'), or itself when end to end."""
    return variant if is_end_to_end(params, variant) else features_of(params, variant)


def correspondence_files(params: Mapping[str, Any], variant: str, domain: str) -> list[Path]:
    """Table VII's correspondence-quality files of a variant on one domain (one per seed when end to end)."""
    if is_end_to_end(params, variant):
        return [path(params, "e2e_correspondences", variant=variant, domain=domain, seed=str(s)) for s in variant_seeds(params, variant)]
    return [path(params, "correspondences", features=features_of(params, variant), domain=domain)]


def deepf_model(params: Mapping[str, Any], variant: str, seed: int | str) -> Path:
    """The DeepF checkpoint a deepf variant's run ``seed`` is evaluated with."""
    kind = "e2e_deepf" if is_end_to_end(params, variant) else "pe_model"
    return path(params, kind, variant=variant, seed=str(seed))


def uses_superpoint(params: Mapping[str, Any]) -> bool:
    """Whether any variant reads SuperPoint features (the FE stages and the keypoint figure are then built)."""
    return any(v["features"] == "superpoint" for v in params["variants"].values())


def domain_root(params: Mapping[str, Any], domain: str) -> Path:
    """Root of a domain's KITTI layout: ``data/<profile>/scenes/<domain>`` when rendered, else ``root``."""
    dom = params["domains"][domain]
    if dom["source"] == "render":
        return Path(data_dir(params)) / "scenes" / domain
    return Path(dom["root"])


def has_stereo_pairs(stereo: Mapping[str, Any] | None, split: str) -> bool:
    """Whether a domain's ``stereo`` settings (``domains.<d>.stereo``, None where absent) give
    ``split``'s correspondence cache stereo pairs."""
    return stereo is not None and split in list(stereo["splits"])


def cache_frame_step(stereo: Mapping[str, Any], features: str) -> int:
    """Every how many frames the cache stage's caches of ``features`` keep a stereo pair
    (``domains.<d>.stereo.cache_frame_step``; 0: none). The end-to-end adaptations' own train
    caches keep every ``frame_step``-th instead."""
    return int(stereo["cache_frame_step"][features])


STEREO_PAIRS = ("none", "adaptation", "pose_loss", "all")


def draws_stereo_pairs(choice: str, loss: str, adaptation: bool = False) -> bool:
    """Whether a training phase draws the cache's stereo pairs under ``pe.train.stereo_pairs``
    (``choice``): ``all`` every phase; ``pose_loss`` the phases trained with the pose-loss;
    ``adaptation`` only the end-to-end adaptations (:mod:`deepfepe.train.adaptation`) trained with
    the pose-loss; ``none`` no phase. ``loss`` is the phase's ('f' or 'pose')."""
    if choice not in STEREO_PAIRS:
        raise ValueError(f"pe.train.stereo_pairs must be one of {STEREO_PAIRS}, got {choice!r}")
    if choice == "all":
        return True
    return loss == "pose" and (choice == "pose_loss" or (choice == "adaptation" and adaptation))


def cache_stage_stereo(params: Mapping[str, Any], split: str) -> bool:
    """Whether the cache stage writes the stereo pairs that ``domains.<d>.stereo`` gives ``split``.

    A train split's cache feeds the ``pe_train`` phases alone, so its stereo pairs are written only
    where one of them can draw them (:func:`draws_stereo_pairs` for a pose-loss phase that is not
    an adaptation; the adaptations extract caches of their own). The val and test caches keep
    them: validation and evaluation score every pair of their cache.
    """
    return split != "train" or draws_stereo_pairs(str(params["pe"]["train"]["stereo_pairs"]), "pose")
