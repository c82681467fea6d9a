"""What the training commands record when a run finishes: metrics.json, the MLflow artifacts and
the registered model versions (deepfepe.registry)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence


def _register(run, name: str, spec: dict[str, Any], p: dict[str, Any], checkpoints: dict[str, Path], aliases: list[str]) -> str | None:
    """Register the run's model: in the store now (the version), or through the pipeline's spool
    (None: its process registers it, deepfepe.mlflow_spool)."""
    from deepfepe.registry import log_and_register
    from deepfepe.tracking import SpooledRun

    if isinstance(run, SpooledRun):
        run.register_model(name, spec, p, checkpoints, aliases)
        return None
    return log_and_register(run.client, run.run_id, name, spec, p, checkpoints, aliases)


def register_pose_model(run, p: dict[str, Any], variant: str, seed: int, checkpoints: dict[str, Path]) -> None:
    """The trained DeepF (with its SuperPoint for Sp-* variants) as a version of the registered
    pose model, aliased ``<profile>-<variant>-seed<s>`` (deepfepe.registry)."""
    from deepfepe.registry import POSE_MODEL, pose_alias

    spec = {"kind": "pose", "variant": variant, "seed": str(seed), "profile": str(p["profile"])}
    alias = pose_alias(str(p["profile"]), variant, seed)
    _report(POSE_MODEL, _register(run, POSE_MODEL, spec, p, checkpoints, [alias]), alias)


def register_detector(run, p: dict[str, Any], network: str, checkpoint: Path) -> None:
    """A trained MagicPoint / SuperPoint as a version of its registered detector model, aliased ``<profile>``."""
    from deepfepe.registry import DETECTOR_MODELS

    spec = {"kind": "detector", "network": network, "profile": str(p["profile"])}
    name = DETECTOR_MODELS[network]
    _report(name, _register(run, name, spec, p, {"detector": checkpoint}, [str(p["profile"])]), str(p["profile"]))


def _report(name: str, version: str | None, alias: str) -> None:
    if version is None:  # a spooled run: the pipeline's process registers it
        print(f"models:/{name}@{alias}: queued for registration by the pipeline's MLflow logger")
    else:
        print(f"registered models:/{name}/{version} (alias {alias})")


def record_detector_training(run, p: dict[str, Any], network: str, out_dir: Path, summary: dict[str, Any]) -> None:
    """A finished MagicPoint / SuperPoint training: its summary metrics, best.pt and metrics.json
    in MLflow, and best.pt registered (:func:`register_detector`)."""
    run.log_metrics({"best": summary["best"], "skipped_steps": summary["skipped_steps"]})
    run.log_artifact(out_dir / "best.pt", "checkpoints")
    register_detector(run, p, network, out_dir / "best.pt")
    run.log_artifact(out_dir / "metrics.json")


def record_training(run, out_dir: Path, summary: dict[str, Any], n_train: int, n_val: int, checkpoints: Sequence[str]) -> None:
    """A finished DeepF / end-to-end training: out_dir/metrics.json, the summary metrics and the artifacts in MLflow."""
    from deepfepe.io import write_json

    write_json(out_dir / "metrics.json", json.loads(json.dumps(summary, default=float)))
    run.log_metrics({"best": summary["best"], "skipped_steps": summary["skipped_steps"], "train_pairs": n_train, "val_pairs": n_val})
    for f in checkpoints:
        run.log_artifact(out_dir / f, "checkpoints")
    run.log_artifact(out_dir / "metrics.json")
