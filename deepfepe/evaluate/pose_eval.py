"""The `evaluate` stage: estimate the pose of every test pair and score it against ground truth.

Errors (degrees): rotation = angle of R_est R_gt^T; translation = angle between the estimated
and true translation directions (sign included, so a flipped t costs 180). A pair the estimator
fails on gets ``evaluation.failure_error_deg`` for both, and is counted in ``n_failed``.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Mapping

import numpy as np
import pandas as pd
import torch

from deepfepe.features.cache import CorrespondenceCache
from deepfepe.geometry import pose_errors
from deepfepe.pose.classical import FAILED, MIN_MATCHES, POSE_COLUMNS, PoseEstimate, estimator_settings, get_estimator
from deepfepe.progress import progress_bar



def classical_batch_estimator(params: Mapping[str, Any], variant: str) -> Callable[[Mapping[str, np.ndarray]], list[PoseEstimate]]:
    """Per-batch pose estimates of a classical variant (its estimator on each pair's valid matches)."""
    v = params["variants"][variant]
    estimator, est_params = get_estimator(v["pose"]), estimator_settings(params["estimators"][v["pose"]], v["features"])

    def run(b: Mapping[str, np.ndarray]) -> list[PoseEstimate]:
        return [estimator(b["pts1"][i][b["valid"][i]], b["pts2"][i][b["valid"][i]], b["K1"][i], b["K2"][i], est_params)
                for i in range(len(b["seq"]))]

    return run


def deepf_batch_estimator(params: Mapping[str, Any], model_path: str | Path) -> Callable[[Mapping[str, np.ndarray]], list[PoseEstimate]]:
    """Per-batch pose estimates of a trained DeepF: its final F of each pair, then E = K2^T F K1 and
    cv2.recoverPose on all valid matches. Pairs with fewer than 8 valid matches fail."""
    from deepfepe.pose.deepf import length_chunks, load_deepf, trimmed_length
    from deepfepe.pose.deepf_pose import pose_from_fundamental

    model, dev = load_deepf(params, model_path)

    @torch.no_grad()
    def run(b: Mapping[str, np.ndarray]) -> list[PoseEstimate]:
        n = b["valid"].sum(1)
        out: list[PoseEstimate] = [FAILED] * len(n)
        ok = np.flatnonzero(n >= MIN_MATCHES)
        for chunk in length_chunks(n[ok]):
            idx = ok[chunk]
            k = trimmed_length(b["valid"][idx])
            t = lambda key: torch.from_numpy(np.ascontiguousarray(b[key][idx][:, :k] if key in ("pts1", "pts2", "score", "valid") else b[key][idx])).to(dev)
            F = model(t("pts1").float(), t("pts2").float(), t("valid").bool(), t("image_size").float(), score=t("score").float())["F"][:, -1]
            for j, i in enumerate(idx):
                m = b["valid"][i]
                out[i] = pose_from_fundamental(F[j].double().cpu().numpy(), b["pts1"][i][m].astype(np.float64),
                                               b["pts2"][i][m].astype(np.float64), b["K1"][i], b["K2"][i])
        return out

    return run


def encode_mask(mask: np.ndarray | None) -> str:
    """An (M,) bool mask as hex of its packed bits (MSB first); "" for None."""
    return "" if mask is None else np.packbits(np.asarray(mask, bool)).tobytes().hex()


def decode_masks(pairs: pd.DataFrame, valid: np.ndarray) -> np.ndarray:
    """The ``inlier_mask`` column of an evaluation's per-pair table as a (P, N) bool array over the
    cache slots (``valid`` (P, N), the cache the table was computed on, pairs in the same order);
    False where a pair has no mask.

    Raises:
        ValueError: the table has another number of pairs or of valid matches than ``valid``.
    """
    n_valid = valid.sum(1)
    if len(pairs) != len(valid) or not np.array_equal(pairs["n_valid"].to_numpy(), n_valid):
        raise ValueError(f"the per-pair table ({len(pairs)} pairs) does not belong to this cache ({len(valid)} pairs)")
    out = np.zeros(valid.shape, bool)
    for i, code in enumerate(pairs["inlier_mask"].fillna("").astype(str)):
        if code:
            bits = np.unpackbits(np.frombuffer(bytes.fromhex(code), np.uint8))[: n_valid[i]].astype(bool)
            out[i, np.flatnonzero(valid[i])] = bits
    return out


def estimate_pairs(params: Mapping[str, Any], variant: str, cache_path: str | Path, progress: bool = True,
                   model: str | Path | None = None) -> pd.DataFrame:
    """Estimate the pose of every pair of a cache file with a variant's estimator.

    Classical variants (``ransac``, ``magsac``) run OpenCV; ``deepf`` variants need ``model``, the
    trained checkpoint.

    Returns:
        One row per pair: seq, frame1, frame2, n_matches, n_valid, inliers, failed, the
        estimated pose (R00..R22, t0..t2), rot_err_deg, trans_err_deg, and inlier_mask: the
        robust estimator's inlier set over the pair's valid matches (:func:`encode_mask`; empty
        for estimators without one). The diagnose stage reads RANSAC's from there.
    """
    pose = params["variants"][variant]["pose"]
    if pose == "deepf":
        if model is None:
            raise ValueError(f"variant {variant} estimates with DeepF: pass its trained checkpoint (--model)")
        estimate = deepf_batch_estimator(params, model)
    else:
        estimate = classical_batch_estimator(params, variant)
    rows = []
    with CorrespondenceCache(cache_path) as cache:
        bar = progress_bar(len(cache), f"evaluate {variant}", enabled=progress)
        for b in cache.batches(256):
            for i, e in enumerate(estimate(b)):
                rows.append({"seq": b["seq"][i], "frame1": int(b["frame1"][i]), "frame2": int(b["frame2"][i]),
                             "n_matches": int(b["n_matches"][i]), "n_valid": int(b["valid"][i].sum()), "inliers": e.inliers,
                             "failed": int(not e.ok), **dict(zip(POSE_COLUMNS, np.concatenate([e.R.ravel(), e.t]))),
                             "inlier_mask": encode_mask(e.mask), "_R_gt": b["R"][i], "_t_gt": b["t"][i]})
            bar.update(len(b["seq"]))
        bar.close()
    df = pd.DataFrame(rows)
    if df.empty:
        raise ValueError(f"{cache_path}: no pairs to evaluate")
    R_est = df[POSE_COLUMNS[:9]].to_numpy().reshape(-1, 3, 3)
    t_est = df[POSE_COLUMNS[9:]].to_numpy()
    r, t = pose_errors(R_est, t_est, np.stack(df["_R_gt"]), np.stack(df["_t_gt"]), ok=df["failed"].to_numpy() == 0,
                       failure_error_deg=float(params["evaluation"]["failure_error_deg"]))
    df["rot_err_deg"] = r
    df["trans_err_deg"] = t
    return df.drop(columns=["_R_gt", "_t_gt"])


def summarize(df: pd.DataFrame, ev: Mapping[str, Any]) -> dict[str, Any]:
    """Inlier ratios at every threshold, mean and median of both errors, plus the headline six."""
    out: dict[str, Any] = {"n_pairs": int(len(df)), "n_failed": int(df["failed"].sum())}
    for name, col in (("rotation", "rot_err_deg"), ("translation", "trans_err_deg")):
        e = df[col].to_numpy()
        out[name] = {
            "inlier_ratio": {f"{th:g}": float(np.mean(e < th)) for th in ev["thresholds_deg"]},
            "mean": float(np.mean(e)),
            "median": float(np.median(e)),
        }
    rt, tt = f"{ev['rotation_threshold_deg']:g}", f"{ev['translation_threshold_deg']:g}"
    out["headline"] = {
        f"rot_inlier_{rt}": out["rotation"]["inlier_ratio"][rt],
        "rot_mean": out["rotation"]["mean"],
        "rot_median": out["rotation"]["median"],
        f"trans_inlier_{tt}": out["translation"]["inlier_ratio"][tt],
        "trans_mean": out["translation"]["mean"],
        "trans_median": out["translation"]["median"],
    }
    return out
