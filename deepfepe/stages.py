"""Which parameters each pipeline stage reads: one table for Snakemake and DVC.

The Snakefile passes ``stage_values(...)`` as each rule's ``params`` (so Snakemake reruns a job
exactly when one of them changes) and the dvc.yaml generator lists ``stage_keys(...)`` as each
stage's ``params`` (so ``dvc repro`` agrees). A stage command must read nothing else.
"""
from __future__ import annotations

from typing import Any, Callable, Mapping

Wildcards = Mapping[str, str]


# What builds a SuperPoint network: every stage that runs one reads both.
SUPERPOINT_NETWORK = ("fe.width", "fe.precision")


def _stereo(p: Mapping[str, Any], domain: str, keys: tuple[str, ...] = ()) -> list[str]:
    """A domain's stereo settings (only ``keys`` of them where given), where it has them (absent:
    no stereo pairs)."""
    if "stereo" not in p["domains"][domain]:
        return []
    return [f"domains.{domain}.stereo.{k}" for k in keys] if keys else [f"domains.{domain}.stereo"]


def _render(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    # One sequence reads the render settings but only its own split's frame count and list, so
    # resizing the val split does not re-render the train and test sequences.
    d = f"domains.{w['domain']}"
    dom = p["domains"][w["domain"]]
    split = next((s for s in ("train", "val", "test") if w["seq"] in dom["splits"][s]), None)
    if split is None or "render" not in dom:
        return [f"{d}.source", f"{d}.splits", f"{d}.trajectory_files"] + ([f"{d}.render"] if "render" in dom else [])
    settings = [f"{d}.render.{k}" for k in dom["render"] if k != "frames"]
    # The right camera is rendered for every frame_step-th frame; cache_frame_step is the caches'.
    return [f"{d}.source", *settings, f"{d}.render.frames.{split}", f"{d}.splits.{split}", f"{d}.trajectory_files",
            *_stereo(p, w["domain"], ("splits", "frame_step"))]


def _cache(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    d = f"domains.{w['domain']}"
    feat = [f"features.{w['features']}"] if w["features"] == "sift" else ["fe.extract", *SUPERPOINT_NETWORK]
    keys = feat + [f"{d}.source", f"{d}.splits.{w['split']}", *_stereo(p, w["domain"], ("splits", f"cache_frame_step.{w['features']}"))]
    if w["split"] == "train" and "stereo" in p["domains"][w["domain"]]:
        keys.append("pe.train.stereo_pairs")  # whether a train cache holds its stereo pairs (deepfepe.paths.cache_stage_stereo)
    if p["domains"][w["domain"]]["source"] == "disk":
        keys.append(f"{d}.root")
    return keys


def _evaluate(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    pose = p["variants"][w["variant"]]["pose"]
    method = "pe.model" if pose == "deepf" else f"estimators.{pose}"
    return [f"variants.{w['variant']}", method, "evaluation.thresholds_deg",
            "evaluation.rotation_threshold_deg", "evaluation.translation_threshold_deg", "evaluation.failure_error_deg"]


def _diagnose(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    return [f"variants.{w['variant']}", "pe.model", "evaluation.diagnose.oracle_px", "estimators.ransac", "evaluation.rotation_threshold_deg",
            "evaluation.translation_threshold_deg", "evaluation.failure_error_deg"]


def _vo(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    dom = p["evaluation"]["vo"]["domain"]
    keys = ["evaluation.vo", f"domains.{dom}.splits.test", f"domains.{dom}.source"]
    if p["domains"][dom]["source"] == "disk":
        keys.append(f"domains.{dom}.root")
    return keys


def _correspondences(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    return ["evaluation.epipolar_thresholds_px"]


def _figures(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    d = f"domains.{w['domain']}"
    keys = ["seeds", "variants", f"{d}.splits.test", f"{d}.source"]  # the first seed's per-pair files
    if p["domains"][w["domain"]]["source"] == "disk":
        keys.append(f"{d}.root")
    return keys


def _keypoint_figure(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    src = p["report"]["source_domain"]
    keys = ["report.source_domain", "features.sift", "fe.extract", *SUPERPOINT_NETWORK, "fe.magicpoint",
            f"domains.{src}.splits.test", f"domains.{src}.source"]
    if p["domains"][src]["source"] == "disk":
        keys.append(f"domains.{src}.root")
    return keys


def _shapes(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    return ["fe.shapes"]


def _magicpoint(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    return [*SUPERPOINT_NETWORK, "fe.homography", "fe.photometric", "fe.magicpoint"]


def _domain_location(p: Mapping[str, Any], domain: str) -> list[str]:
    """Where a domain's frames are: its source, and its root for a disk domain."""
    d = f"domains.{domain}"
    return [f"{d}.source"] + ([f"{d}.root"] if p["domains"][domain]["source"] == "disk" else [])


def _ha_labels(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    d = f"domains.{w['domain']}"
    return [*SUPERPOINT_NETWORK, "fe.homography", "fe.adaptation", "fe.magicpoint.seed", f"{d}.splits.{w['split']}",
            *_domain_location(p, w["domain"])]


def _superpoint(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    # The frames come from the adaptation domain (the labels files name their sequences).
    dom = p["fe"]["adaptation"]["domain"]
    return [*SUPERPOINT_NETWORK, "fe.homography", "fe.photometric", "fe.superpoint", "fe.adaptation.domain", *_domain_location(p, dom)]


def _pe_train(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    # The domain's stereo settings say whether its train cache has stereo pairs to draw.
    return ["pe", f"variants.{w['variant']}", *_stereo(p, p["pe"]["domain"]), "evaluation.rotation_threshold_deg",
            "evaluation.translation_threshold_deg", "evaluation.failure_error_deg"]


def _e2e_train(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    d = f"domains.{p['pe']['domain']}"
    keys = ["e2e", "fe.extract", *SUPERPOINT_NETWORK, "pe.domain", "pe.model", "pe.train", "pe.f_loss", "pe.pose_loss", "pe.inlier_loss",
            f"variants.{w['variant']}",
            f"{d}.source", f"{d}.splits.train", f"{d}.splits.val", *_stereo(p, p["pe"]["domain"]), "evaluation.rotation_threshold_deg",
            "evaluation.translation_threshold_deg", "evaluation.failure_error_deg"]
    if p["domains"][p["pe"]["domain"]]["source"] == "disk":
        keys.append(f"{d}.root")
    return keys


def _e2e_cache(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    return _cache(p, {**w, "features": "superpoint"})


def _none(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    return []


def _tables(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    # The captions say how each learned variant was trained.
    return ["profile", "seeds", "variants", "report", "evaluation", "domains", "pe.domain", "pe.train.iterations",
            "pe.train.batch_size", "e2e.train.iterations", "e2e.train.batch_size", "e2e.adapt", "fe.adaptation.domain", "fe.adaptation.splits"]


def _summary(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    return ["profile", "seeds", "variants", "report", "evaluation"]


def _paper_figures(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    src, vo = p["report"]["source_domain"], p["evaluation"]["vo"]["domain"]
    keys = ["profile", "seeds", "variants", "report.source_domain", "report.tables.vo", "evaluation.vo", "pe.model",
            f"domains.{src}.splits.test", f"domains.{src}.source", f"domains.{vo}.splits.test", f"domains.{vo}.source"]
    return keys + [f"domains.{d}.root" for d in {src, vo} if p["domains"][d]["source"] == "disk"]


def _keypoint_distribution(p: Mapping[str, Any], w: Wildcards) -> list[str]:
    src = p["report"]["source_domain"]
    # The figure shows the first seed's caches.
    keys = ["seeds", "report.source_domain", f"variants.{w['variant']}", f"domains.{src}.splits.test", f"domains.{src}.source"]
    return keys + ([f"domains.{src}.root"] if p["domains"][src]["source"] == "disk" else [])


STAGES: dict[str, Callable[[Mapping[str, Any], Wildcards], list[str]]] = {
    "summary": _summary,
    "paper_figures": _paper_figures,
    "keypoint_distribution": _keypoint_distribution,
    "mlflow_init": _none,
    "shapes": _shapes,
    "magicpoint": _magicpoint,
    "ha_labels": _ha_labels,
    "superpoint": _superpoint,
    "pe_train": _pe_train,
    "e2e_train": _e2e_train,
    "e2e_cache": _e2e_cache,
    "e2e_correspondences": _correspondences,
    "figures": _figures,
    "keypoint_figure": _keypoint_figure,
    "render": _render,
    "cache": _cache,
    "evaluate": _evaluate,
    "vo": _vo,
    "diagnose": _diagnose,
    "correspondences": _correspondences,
    "tables": _tables,
}


def stage_keys(params: Mapping[str, Any], stage: str, wildcards: Wildcards) -> list[str]:
    """Dotted parameter keys stage ``stage`` reads for one job (its wildcards)."""
    if stage not in STAGES:
        raise KeyError(f"unknown stage {stage!r}; known: {sorted(STAGES)}")
    return STAGES[stage](params, dict(wildcards))


def lookup(params: Mapping[str, Any], key: str) -> Any:
    """Value of a dotted key ('domains.synth-kitti.render')."""
    node: Any = params
    for part in key.split("."):
        node = node[part]
    return node


def stage_values(params: Mapping[str, Any], stage: str, wildcards: Wildcards) -> dict[str, Any]:
    """{dotted key: value} of everything a job reads (a rule's ``params``).

    Which keys are declared may depend on other parameters (the split that lists a sequence):
    that lookup is the declaration's, not the job's, so it reads a plain copy and only the
    declared values are read from ``params`` (a RecordingDict records just those).
    """
    from deepfepe.param_reads import plain

    return {k: lookup(params, k) for k in stage_keys(plain(params), stage, wildcards)}
