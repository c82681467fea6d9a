"""The MLflow model ("models from code") that every trained network is logged as.

MLflow copies this file into each logged model and runs it when the model is loaded
(``mlflow.pyfunc.load_model("models:/deepfepe@best")``); the weights, the parameters they were
trained with and what the model is travel as the model's artifacts (deepfepe/registry.py writes
them). Two kinds, by ``artifacts/model.json``:

- ``pose`` (each DeepF and end-to-end variant): input rows ``image1, image2, fx, fy, cx, cy``
  (paths and pixel intrinsics of both images), output rows ``ok, rotation_angle_deg, R_00..R_22,
  t_0..t_2, matches, inliers`` (``X2 = R X1 + t``), as ``deepfepe estimate`` computes them;
- ``detector`` (MagicPoint, SuperPoint): input rows ``image``, output one row per keypoint
  ``image_index, x, y, score`` (pixels of the image as given).
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Mapping

import mlflow
import numpy as np
import pandas as pd

from deepfepe.registry import POSE_OUTPUTS


class DeepfepeModel(mlflow.pyfunc.PythonModel):
    def load_context(self, context) -> None:
        self.spec = json.loads(Path(context.artifacts["model"]).read_text())
        self.params = json.loads(Path(context.artifacts["params"]).read_text())
        self.files = {k: v for k, v in context.artifacts.items() if k.endswith("_checkpoint")}

    def predict(self, context, model_input: pd.DataFrame, params: dict[str, Any] | None = None) -> pd.DataFrame:
        if self.spec["kind"] == "pose":
            return predict_pose(self.params, self.spec, self.files, model_input)
        return predict_detector(self.params, self.spec, self.files, model_input)


def predict_pose(params: Mapping[str, Any], spec: Mapping[str, Any], files: Mapping[str, str], rows: pd.DataFrame) -> pd.DataFrame:
    """The pose model's predict: one output row per input pair (see deepfepe/mlflow_model.py)."""
    from deepfepe.sequences.kitti import read_image
    from deepfepe.estimate import estimate_pair

    out = []
    for r in rows.itertuples(index=False):
        K = np.array([[r.fx, 0.0, r.cx], [0.0, r.fy, r.cy], [0.0, 0.0, 1.0]])
        res = estimate_pair(params, spec["variant"], read_image(Path(r.image1)), read_image(Path(r.image2)), K,
                            superpoint=files.get("superpoint_checkpoint"), deepf=files.get("deepf_checkpoint"))
        R = np.full((3, 3), np.nan) if res["R"] is None else np.array(res["R"])
        t = np.full(3, np.nan) if res["t"] is None else np.array(res["t"])
        angle = res.get("rotation_angle_deg")
        out.append({"ok": bool(res["ok"]), "rotation_angle_deg": float("nan") if angle is None else float(angle),
                    **{f"R_{i}{j}": float(R[i, j]) for i in range(3) for j in range(3)},
                    **{f"t_{i}": float(t[i]) for i in range(3)},
                    "matches": int(res["matches"]), "inliers": int(res.get("inliers") or 0)})
    return pd.DataFrame(out, columns=POSE_OUTPUTS)


def predict_detector(params: Mapping[str, Any], spec: Mapping[str, Any], files: Mapping[str, str], rows: pd.DataFrame) -> pd.DataFrame:
    """The detector model's predict: the keypoints of every input image, one row each."""
    from deepfepe.sequences.kitti import read_image
    from deepfepe.features.correspondences import make_extractor

    ex = make_extractor(params, "superpoint", files["detector_checkpoint"])
    out = []
    for i, r in enumerate(rows.itertuples(index=False)):
        xy = ex.detect(read_image(Path(r.image))).xy
        out += [{"image_index": i, "x": float(x), "y": float(y)} for x, y in xy]
    return pd.DataFrame(out, columns=["image_index", "x", "y"])


mlflow.models.set_model(DeepfepeModel())
