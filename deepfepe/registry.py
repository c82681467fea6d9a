"""Trained networks as MLflow models in the local model registry (inside the project's own store).

Every training job logs what it trained as an MLflow model (deepfepe/mlflow_model.py, with a
signature) under its run's ``models/<name>`` artifact folder and registers it as a new version:

- ``deepfepe``: the pose models, one version per DeepF / end-to-end training run (version tags
  ``variant``, ``seed``, ``profile``; alias ``<profile>-<variant>-seed<s>``, e.g.
  ``default-Sp-Df-fp-end-seed0``). The summary stage moves the aliases ``best`` and
  ``<profile>-best`` onto the variant with the best test score (the mean of the headline inlier
  ratios on the source domain, the score checkpoints are chosen by);
- ``deepfepe-magicpoint`` and ``deepfepe-superpoint``: the detectors (alias ``<profile>``).

``deepfepe estimate --model models:/deepfepe@best`` runs one, and so does
``mlflow.pyfunc.load_model("models:/deepfepe@best").predict(pairs)``. This module imports only
MLflow: every stage's runs go through the tracking code, and its source files must not pull in
the networks (deepfepe/code_deps.py); what a loaded model runs is in deepfepe/mlflow_model.py.
"""
from __future__ import annotations

import json
import shutil
import tempfile
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from deepfepe import package_version

POSE_MODEL = "deepfepe"
DETECTOR_MODELS = {"magicpoint": "deepfepe-magicpoint", "superpoint": "deepfepe-superpoint"}
MODEL_CODE = Path(__file__).with_name("mlflow_model.py")
POSE_OUTPUTS = ["ok", "rotation_angle_deg", *[f"R_{i}{j}" for i in range(3) for j in range(3)], "t_0", "t_1", "t_2",
                "matches", "inliers"]


class ModelError(ValueError):
    """A registered model that cannot be found or is not a deepfepe model."""


def _signature(kind: str):
    from mlflow.models import ModelSignature
    from mlflow.types import ColSpec, Schema

    if kind == "pose":
        inputs = Schema([ColSpec("string", "image1"), ColSpec("string", "image2"),
                         *[ColSpec("double", k) for k in ("fx", "fy", "cx", "cy")]])
        outputs = Schema([ColSpec("boolean", "ok"), *[ColSpec("double", k) for k in POSE_OUTPUTS[1:-2]],
                          ColSpec("long", "matches"), ColSpec("long", "inliers")])
    else:
        inputs = Schema([ColSpec("string", "image")])
        outputs = Schema([ColSpec("long", "image_index"), ColSpec("double", "x"), ColSpec("double", "y")])
    return ModelSignature(inputs=inputs, outputs=outputs)




def log_and_register(client, run_id: str, name: str, spec: Mapping[str, Any], params: Mapping[str, Any],
                     checkpoints: Mapping[str, str | Path], aliases: list[str]) -> str:
    """Log the model of run ``run_id`` (``spec``: kind, variant, seed, ...; ``checkpoints``: role ->
    state-dict file) as its ``models/<name>`` artifact folder, register it as a new version of ``name``
    tagged with ``spec``, point ``aliases`` at it, and return the version."""
    import mlflow
    from mlflow.exceptions import MlflowException

    from deepfepe.tracking import _retry

    with tempfile.TemporaryDirectory() as tmp:
        d = Path(tmp)
        (d / "model.json").write_text(json.dumps(dict(spec), sort_keys=True))
        (d / "params.json").write_text(json.dumps(params, sort_keys=True, default=str))
        artifacts = {"model": str(d / "model.json"), "params": str(d / "params.json")}
        for role, f in checkpoints.items():
            shutil.copy2(f, d / f"{role}.pt")  # one name per role: two checkpoints may both be best.pt
            artifacts[f"{role}_checkpoint"] = str(d / f"{role}.pt")
        mlflow.pyfunc.save_model(str(d / "model"), python_model=str(MODEL_CODE), artifacts=artifacts,
                                 signature=_signature(spec["kind"]), pip_requirements=[f"deepfepe=={package_version()}"])
        _retry(lambda: client.log_artifacts(run_id, str(d / "model"), f"models/{name}"))
    try:
        _retry(lambda: client.create_registered_model(name, description="deepfepe: trained networks (deepfepe/registry.py)"))
    except MlflowException as exc:  # another job registered it first
        if "already exists" not in str(exc).lower():
            raise
    source = f"{_retry(lambda: client.get_run(run_id)).info.artifact_uri}/models/{name}"
    tags = {k: str(v) for k, v in spec.items()}
    mv = _retry(lambda: client.create_model_version(name, source, run_id=run_id, tags=tags))
    for alias in aliases:
        _retry(lambda: client.set_registered_model_alias(name, alias, mv.version))
    return str(mv.version)


def pose_alias(profile: str, variant: str, seed: int | str) -> str:
    return f"{profile}-{variant}-seed{seed}"


def set_best(client, profile: str, variant: str, seed: int | str) -> str:
    """Point ``best`` and ``<profile>-best`` at the pose model of (variant, seed); its version."""
    from deepfepe.tracking import _retry

    mv = _retry(lambda: client.get_model_version_by_alias(POSE_MODEL, pose_alias(profile, variant, seed)))
    for alias in ("best", f"{profile}-best"):
        _retry(lambda: client.set_registered_model_alias(POSE_MODEL, alias, mv.version))
    return str(mv.version)


def best_variant(metrics: Mapping[str, Mapping[str, Any]], variants: Mapping[str, Any]) -> str | None:
    """The DeepF / end-to-end variant with the highest headline score (the mean of its headline
    inlier ratios) among ``metrics`` (variant -> metrics.json of the source domain)."""
    scores = {v: float(np.mean(list(m["headline"].values()))) for v, m in metrics.items()
              if variants[v]["pose"] == "deepf" and m.get("headline")}
    return max(sorted(scores), key=lambda v: scores[v]) if scores else None


def model_files(uri: str) -> tuple[dict[str, Any], dict[str, Any], dict[str, Path]]:
    """A registered deepfepe model (``models:/<name>@<alias>`` or ``models:/<name>/<version>``):
    its spec, the parameters it was trained with, and its checkpoint files by role."""
    import mlflow
    from mlflow.exceptions import MlflowException

    from deepfepe.tracking import _client

    _client()  # the project's store (and registry)
    try:
        root = Path(mlflow.artifacts.download_artifacts(artifact_uri=uri))
    except MlflowException as exc:
        raise ModelError(f"model {uri}: {str(exc).splitlines()[0]}") from None
    art = root / "artifacts"
    if not (art / "model.json").is_file():
        raise ModelError(f"model {uri} is not a deepfepe model (no artifacts/model.json in {root})")
    spec = json.loads((art / "model.json").read_text())
    params = json.loads((art / "params.json").read_text())
    files = {p.stem: p for p in art.glob("*.pt")}
    return spec, params, files
