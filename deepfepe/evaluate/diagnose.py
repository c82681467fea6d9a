"""Does DeepF learn? The weighted eight-point solver under reference weightings and the trained network.

For every test pair of a correspondence cache, the same solver DeepF uses
(:func:`deepfepe.geometry.weighted_eight_point`, then E = K2^T F K1 and cv2.recoverPose on all
valid matches, as the evaluation scores every DeepF variant) is run with:

1. ``uniform``: every valid match weighted equally (the plain normalised eight-point);
2. ``oracle``: weight 1 on the matches whose true symmetric epipolar distance (sum of both
   point-to-line distances, in pixels, against the ground-truth F) is below
   ``evaluation.diagnose.oracle_px``, 0 elsewhere; what a perfect inlier classifier would reach
   with this solver;
3. ``ransac_inliers``: weight 1 on the inlier set of the RANSAC baseline
   (``cv2.findFundamentalMat`` with ``estimators.ransac`` at the cache's features' threshold), 0 elsewhere;
4. ``pass_1`` .. ``pass_D``: the trained network's own weights after each of its D passes.

Each row gives the pose errors (medians, means, headline inlier ratios) and the weight mass on
true inliers: the mean over pairs of the summed weight of the matches under ``oracle_px`` (1 for
the oracle, the true-inlier fraction for uniform weights). The gap between the oracle and the
last pass is what training has to close; a mass that rises pass by pass shows the iterations
re-weighting towards the inliers. And the median effective number of matches each weighting
rests on, ``(sum w)^2 / sum w^2``: all valid matches for uniform weights, the true inliers for the
oracle; a network that piles its weight onto a handful of matches shows it here.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import numpy as np
import pandas as pd
import torch

from deepfepe.evaluate.pose_eval import decode_masks
from deepfepe.features.cache import CorrespondenceCache
from deepfepe.geometry import fundamental_from_pose, pose_errors, symmetric_epipolar_distance, weighted_eight_point
from deepfepe.pose.classical import MIN_MATCHES, estimator_settings, ransac_fundamental
from deepfepe.pose.deepf import length_chunks
from deepfepe.pose.deepf_pose import poses_from_fundamentals
from deepfepe.progress import progress_bar

FIELDS = ("pts1", "pts2", "score", "valid", "K1", "K2", "R", "t", "image_size")


def true_distance(pts1: np.ndarray, pts2: np.ndarray, K1: np.ndarray, K2: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Symmetric epipolar distance (pixels) of matches against the ground-truth F.

    Args:
        pts1, pts2: (P, N, 2) pixels; K1, K2, R: (P, 3, 3); t: (P, 3) (X2 = R X1 + t).
    Returns:
        (P, N) float64 distances.
    """
    f = lambda a: torch.from_numpy(np.asarray(a, np.float64))
    F = fundamental_from_pose(f(R), f(t), f(K1), f(K2))
    return symmetric_epipolar_distance(F, f(pts1), f(pts2)).numpy()


def ransac_inliers(pts1: np.ndarray, pts2: np.ndarray, valid: np.ndarray, p: Mapping[str, Any]) -> np.ndarray:
    """(P, N) bool: the inlier mask of ``cv2.findFundamentalMat(FM_RANSAC)`` on each pair's valid matches
    (``estimators.ransac`` settings; all False where it fails), as the RANSAC evaluation computes it."""
    out = np.zeros(valid.shape, bool)
    for i in range(len(valid)):
        m = np.flatnonzero(valid[i])
        if len(m) < MIN_MATCHES:
            continue
        _, mask = ransac_fundamental(pts1[i, m], pts2[i, m], p)
        if mask is not None:
            out[i, m] = mask
    return out


def solve(pts1: np.ndarray, pts2: np.ndarray, weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Weighted eight-point of every pair: pts (P, N, 2) pixels, weights (P, N) >= 0 -> F (P, 3, 3) and
    ok (P,) (False where fewer than 8 matches have a positive weight)."""
    ok = (weights > 0).sum(1) >= MIN_MATCHES
    F = np.full((len(weights), 3, 3), np.nan)
    if ok.any():
        w = torch.from_numpy(np.where(ok[:, None], weights, 1.0)[ok])
        f = lambda a: torch.from_numpy(np.ascontiguousarray(a[ok], np.float64))
        F[ok] = weighted_eight_point(f(pts1), f(pts2), w, eps=0.0, rank_tol=0.0).numpy()
    return F, ok


def _errors(F: np.ndarray, ok: np.ndarray, d: Mapping[str, np.ndarray], fail: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and translation errors (deg) of F (P, 3, 3) as the evaluation scores DeepF; ``fail`` where not ok."""
    Fs = np.where(ok[:, None, None], F, np.eye(3))
    R, t, rec = poses_from_fundamentals(Fs, d["pts1"], d["pts2"], d["valid"], d["K1"], d["K2"])
    return pose_errors(R, t, d["R"], d["t"], ok=ok & rec, failure_error_deg=fail)


def effective_points(w: np.ndarray) -> np.ndarray:
    """Effective number of matches ``(sum w)^2 / sum w^2`` of each row of weights w (P, N) >= 0: k
    for equal weight on k matches, whatever the scale (Kish's effective sample size)."""
    return w.sum(1) ** 2 / np.maximum((w * w).sum(1), 1e-300)


def row(name: str, r: np.ndarray, tr: np.ndarray, mass: np.ndarray, eff: np.ndarray, ev: Mapping[str, Any]) -> dict[str, Any]:
    """One diagnostic row: error medians / means, headline inlier ratios, mean weight mass on true
    inliers, median effective number of matches (``eff`` (P,), :func:`effective_points`)."""
    return {"weights": name, "rot_median": float(np.median(r)), "trans_median": float(np.median(tr)),
            "rot_mean": float(np.mean(r)), "trans_mean": float(np.mean(tr)),
            "rot_inlier": float(np.mean(r < float(ev["rotation_threshold_deg"]))),
            "trans_inlier": float(np.mean(tr < float(ev["translation_threshold_deg"]))),
            "inlier_mass": float(np.mean(mass)), "effective_points": float(np.median(eff))}


def diagnose(params: Mapping[str, Any], cache_path: str | Path, model_path: str | Path, progress: bool = True,
             ransac_pairs: pd.DataFrame | None = None) -> dict[str, Any]:
    """The diagnostic rows (module docstring) of one trained DeepF on one test cache.

    ``ransac_pairs``: the RANSAC evaluation's per-pair table of this same cache
    (:func:`deepfepe.evaluate.pose_eval.estimate_pairs`); its inlier masks are used instead of
    running RANSAC again (they are the same computation).

    Returns:
        {"n_pairs", "oracle_px", "true_inlier_fraction" (mean over pairs), "rows": [row, ...]} with
        rows uniform, oracle, ransac_inliers, pass_1 .. pass_D.
    """
    from deepfepe.pose.deepf import load_deepf

    ev = params["evaluation"]
    thr = float(ev["diagnose"]["oracle_px"])
    fail = float(ev["failure_error_deg"])
    with CorrespondenceCache(cache_path) as c:
        d = c.read(fields=FIELDS)
        features = str(c.attrs["features"])
    keep = d["valid"].sum(1) >= MIN_MATCHES
    given_inliers = None if ransac_pairs is None else decode_masks(ransac_pairs, d["valid"].astype(bool))[keep]
    d = {k: v[keep] for k, v in d.items()}
    if not len(d["valid"]):
        raise ValueError(f"{cache_path}: no pair has {MIN_MATCHES} or more valid matches")
    valid = d["valid"].astype(bool)
    d["valid"] = valid
    dist = true_distance(d["pts1"], d["pts2"], d["K1"], d["K2"], d["R"], d["t"])
    true_in = valid & (dist < thr)
    n_valid = valid.sum(1)
    # Padding rows may hold anything: the solver sees the image centre there, with weight 0.
    centre = (d["image_size"][:, ::-1].astype(np.float64) / 2.0)[:, None, :]
    p1 = np.where(valid[..., None], d["pts1"].astype(np.float64), centre)
    p2 = np.where(valid[..., None], d["pts2"].astype(np.float64), centre)
    d["pts1"], d["pts2"] = p1, p2

    def reference(name: str, w: np.ndarray) -> dict[str, Any]:
        F, ok = solve(p1, p2, w)
        r, tr = _errors(F, ok, d, fail)
        wn = w / np.maximum(w.sum(1, keepdims=True), 1e-300)
        return row(name, r, tr, (wn * true_in).sum(1), effective_points(w), ev)

    if given_inliers is None:
        given_inliers = ransac_inliers(p1, p2, valid, estimator_settings(params["estimators"]["ransac"], features))
    rows = [reference("uniform", valid.astype(np.float64)),
            reference(f"oracle (< {thr:g} px)", true_in.astype(np.float64)),
            reference("ransac_inliers", given_inliers.astype(np.float64))]

    model, dev = load_deepf(params, model_path)
    D = int(model.iterations)
    F_all = np.zeros((len(valid), D, 3, 3))  # (P, D, 3, 3)
    W_all = np.zeros((len(valid), D, valid.shape[1]))  # (P, D, N)
    with torch.no_grad():
        bar = progress_bar(len(valid), "diagnose", enabled=progress)
        for sl in length_chunks(n_valid):
            n = int(np.flatnonzero(valid[sl].any(0)).max()) + 1
            f = lambda a, dt=torch.float32: torch.from_numpy(np.ascontiguousarray(a[sl][:, :n])).to(dev, dt)
            out = model(f(p1), f(p2), torch.from_numpy(valid[sl][:, :n]).to(dev), torch.from_numpy(d["image_size"][sl]).to(dev, torch.float32),
                        score=f(d["score"]))
            F_all[sl] = out["F"].double().cpu().numpy()
            W_all[sl, :, :n] = out["weights"].double().cpu().numpy()
            bar.update(len(sl))
        bar.close()
    ok = np.ones(len(valid), bool)
    for k in range(F_all.shape[1]):
        r, tr = _errors(F_all[:, k], ok, d, fail)
        rows.append(row(f"pass_{k + 1}", r, tr, (W_all[:, k] * true_in).sum(1), effective_points(W_all[:, k]), ev))
    return {"n_pairs": int(len(valid)), "oracle_px": thr, "mean_matches": float(n_valid.mean()),
            "true_inlier_fraction": float(np.mean(true_in.sum(1) / np.maximum(n_valid, 1))), "rows": rows}
