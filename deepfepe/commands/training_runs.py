"""What the training commands record when a run finishes: metrics.json, the MLflow artifacts and
the registered model versions (deepfepe.registry)."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Sequence


def register_pose_model(run, p: dict[str, Any], variant: str, seed: int, checkpoints: dict[str, Path]) -> None:
    """The trained DeepF (with its SuperPoint for Sp-* variants) as a version of the registered
    pose model, aliased ``<profile>-<variant>-seed<s>`` (deepfepe.registry)."""
    from deepfepe.registry import POSE_MODEL, log_and_register, pose_alias

    spec = {"kind": "pose", "variant": variant, "seed": str(seed), "profile": str(p["profile"])}
    version = log_and_register(run.client, run.run_id, POSE_MODEL, spec, p, checkpoints, [pose_alias(str(p["profile"]), variant, seed)])
    print(f"registered models:/{POSE_MODEL}/{version} (alias {pose_alias(str(p['profile']), variant, seed)})")


def register_detector(run, p: dict[str, Any], network: str, checkpoint: Path) -> None:
    """A trained MagicPoint / SuperPoint as a version of its registered detector model, aliased ``<profile>``."""
    from deepfepe.registry import DETECTOR_MODELS, log_and_register

    spec = {"kind": "detector", "network": network, "profile": str(p["profile"])}
    version = log_and_register(run.client, run.run_id, DETECTOR_MODELS[network], spec, p, {"detector": checkpoint}, [str(p["profile"])])
    print(f"registered models:/{DETECTOR_MODELS[network]}/{version} (alias {p['profile']})")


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
