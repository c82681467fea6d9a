"""The paper's figures from the pipeline's outputs (reports/figures/, also logged to MLflow).

* :func:`comparison_figure` (paper Fig. 3): Si-Ran, Si-Df-fp and Sp-Df-fp-end on the most
  rotation-dominated and the most translation-dominated test pair of the source domain: ground-truth
  (green) and estimated (red) epipolar lines in image 2, the variant's matches, its highest-weighted
  DeepF correspondences ringed.
* :func:`keypoint_distribution_figure` (paper Fig. 5): where the matched keypoints lie over the
  test set before (frozen SuperPoint) and after end-to-end training, as 2D histograms, and one
  example frame with both sets.
* :func:`vo_trajectories_figure`: top view of each test sequence, ground truth and every VO
  variant's trajectory (Sim(3)-aligned, as the KITTI metric is computed).
* :func:`training_curves_figure`: training loss and validation score per step of every trained
  variant, read back from MLflow.
"""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from deepfepe import paths
from deepfepe.features.cache import CorrespondenceCache
from deepfepe.sequences.kitti import load_sequence
from deepfepe.report.figures import _line_segment, _save, fundamental

COMPARED = ("Si-Ran", "Si-Df-fp", "Sp-Df-fp-end")


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _grey(img: np.ndarray) -> np.ndarray:
    return img if img.ndim == 2 else (img[..., :3] @ np.array([0.299, 0.587, 0.114])).astype(np.uint8)


def pick_pairs(seqs: Mapping[str, Any]) -> dict[str, tuple[str, int]]:
    """The most rotation-dominated test pair (largest rotation) and the most translation-dominated one
    (smallest rotation among the pairs moving faster than the median): {kind: (seq, frame1)}."""
    rows = []
    for s, seq in seqs.items():
        rel = np.linalg.inv(seq.poses[1:]) @ seq.poses[:-1]
        ang = np.degrees(np.arccos(np.clip((np.trace(rel[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
        speed = np.linalg.norm(rel[:, :3, 3], axis=1)
        rows += [(s, i, float(a), float(v)) for i, (a, v) in enumerate(zip(ang, speed))]
    df = pd.DataFrame(rows, columns=["seq", "frame1", "rot", "speed"])
    rot = df.loc[df["rot"].idxmax()]
    fast = df[df["speed"] >= df["speed"].median()]
    trans = fast.loc[fast["rot"].idxmin()]
    return {"rotation-dominated": (str(rot["seq"]), int(rot["frame1"])), "translation-dominated": (str(trans["seq"]), int(trans["frame1"]))}


def _cache_row(path: str | Path, seq: str, frame1: int) -> dict[str, np.ndarray]:
    with CorrespondenceCache(path) as c:
        d = c.read(fields=("seq", "frame1", "pts1", "pts2", "score", "valid", "image_size"))
    seqs = np.array([s.decode() if isinstance(s, bytes) else str(s) for s in d["seq"]])
    (i,) = np.flatnonzero((seqs == seq) & (d["frame1"] == frame1))[:1]
    v = d["valid"][i].astype(bool)
    return {"pts1": d["pts1"][i][v], "pts2": d["pts2"][i][v], "score": d["score"][i][v], "image_size": d["image_size"][i]}


def _deepf_weights(params: Mapping[str, Any], model: str | Path, row: Mapping[str, np.ndarray]) -> np.ndarray:
    """Final-pass DeepF weights (M,) of one pair's matches."""
    import torch

    from deepfepe.pose.deepf import load_deepf

    net, dev = load_deepf(params, model)
    t = lambda a, dt: torch.as_tensor(np.ascontiguousarray(a), dtype=dt, device=dev)[None]
    with torch.no_grad():
        out = net(t(row["pts1"], torch.float32), t(row["pts2"], torch.float32), torch.ones(1, len(row["pts1"]), dtype=torch.bool, device=dev),
                  t(row["image_size"], torch.float32), score=t(row["score"], torch.float32))
    return out["weights"][0, -1].double().cpu().numpy()


def _first_seed(params: Mapping[str, Any]) -> str:
    """Figures show the first run seed."""
    return str(params["seeds"][0])


def _model_of(params: Mapping[str, Any], variant: str) -> Path | None:
    if params["variants"][variant]["pose"] != "deepf":
        return None
    return paths.deepf_model(params, variant, _first_seed(params))


def comparison_figure(params: Mapping[str, Any], out: str | Path, variants: Sequence[str] = COMPARED, n_lines: int = 8) -> dict[str, Any]:
    """Paper Fig. 3 on the source domain. Returns the pairs drawn ({kind: (seq, frame1)})."""
    plt = _plt()
    domain = params["report"]["source_domain"]
    variants = [v for v in variants if v in params["variants"]]
    root = paths.domain_root(params, domain)
    seqs = {s: load_sequence(root, s, check_images=False) for s in params["domains"][domain]["splits"]["test"]}
    picks = pick_pairs(seqs)
    fig, axes = plt.subplots(len(variants), 2, figsize=(13, 2.3 * len(variants) + 0.6), squeeze=False)
    for col, (kind, (s, i)) in enumerate(picks.items()):
        seq = seqs[s]
        img2 = _grey(seq.image(i + 1))
        h, w = img2.shape
        rel = np.linalg.inv(seq.poses[i + 1]) @ seq.poses[i]
        F_gt = fundamental(rel[:3, :3], rel[:3, 3], seq.K, seq.K)
        gx, gy = np.meshgrid(np.linspace(0.1 * w, 0.9 * w, 4), np.linspace(0.3 * h, 0.7 * h, max(1, n_lines // 4)))
        grid = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)], 1)
        for row, v in enumerate(variants):
            ax = axes[row, col]
            ax.imshow(img2, cmap="gray", vmin=0, vmax=255)
            est = pd.read_csv(paths.path(params, "pairs", variant=v, domain=domain, seed=_first_seed(params)), dtype={"seq": str})
            e = est[(est["seq"] == s) & (est["frame1"] == i)].iloc[0]
            R = e[[f"R{a}{b}" for a in range(3) for b in range(3)]].to_numpy(float).reshape(3, 3)
            t = e[["t0", "t1", "t2"]].to_numpy(float)
            F_est = fundamental(R, t, seq.K, seq.K) if np.linalg.norm(t) > 0 and not e["failed"] else None
            for p in grid:
                for F, colour in ((F_gt, "lime"), (F_est, "red")):
                    seg = _line_segment(F @ p, w, h) if F is not None else None
                    if seg is not None:
                        ax.plot(*seg, color=colour, lw=0.9)
            match = _cache_row(paths.variant_cache(params, v, domain, _first_seed(params)), s, i)
            ax.scatter(match["pts2"][:, 0], match["pts2"][:, 1], s=3, c="yellow", lw=0)
            model = _model_of(params, v)
            if model is not None and len(match["pts1"]) >= 8:
                wts = _deepf_weights(params, model, match)
                top = np.argsort(-wts)[: max(1, len(wts) // 10)]
                ax.scatter(match["pts2"][top, 0], match["pts2"][top, 1], s=22, facecolors="none", edgecolors="cyan", lw=0.8)
            ax.set_title(f"{v}, {kind} ({s}/{i}): rot {e['rot_err_deg']:.2f} deg, trans {e['trans_err_deg']:.2f} deg", fontsize=8)
            ax.set_axis_off()
    fig.suptitle("Image 2: ground-truth (green) and estimated (red) epipolar lines; matches (yellow), top 10 % DeepF weights (cyan)", fontsize=9)
    fig.tight_layout()
    _save(fig, out)
    return {k: list(v) for k, v in picks.items()}


def keypoint_distribution_figure(params: Mapping[str, Any], variant: str, out: str | Path, bins: tuple[int, int] = (16, 52)) -> dict[str, float]:
    """Paper Fig. 5: matched keypoints of the test split in image 1, frozen SuperPoint vs ``variant``
    after end-to-end training. Returns mean matches per pair {'frozen', 'end_to_end'}."""
    plt = _plt()
    domain = params["report"]["source_domain"]
    sets = {"frozen SuperPoint": paths.path(params, "cache", features="superpoint", domain=domain, split="test"),
            f"{variant} (end-to-end)": paths.variant_cache(params, variant, domain, _first_seed(params))}
    pts, counts = {}, {}
    keys = dict(zip(sets, ("frozen", "end_to_end")))
    for name, f in sets.items():
        with CorrespondenceCache(f) as c:
            d = c.read(fields=("pts1", "valid", "image_size", "seq", "frame1"))
        v = d["valid"].astype(bool)
        pts[name] = d["pts1"][v]
        counts[name] = float(v.sum(1).mean())
        h, w = (int(x) for x in d["image_size"][0])
        first = (d["seq"][0], int(d["frame1"][0]))
    seq_id = first[0].decode() if isinstance(first[0], bytes) else str(first[0])
    seq = load_sequence(paths.domain_root(params, domain), seq_id, check_images=False)
    img = _grey(seq.image(first[1]))
    fig, axes = plt.subplots(3, 1, figsize=(10, 8))
    vmax = max(np.histogram2d(p[:, 1], p[:, 0], bins=bins, range=[[0, h], [0, w]])[0].max() for p in pts.values())
    for ax, (name, p) in zip(axes[:2], pts.items()):
        H, _, _ = np.histogram2d(p[:, 1], p[:, 0], bins=bins, range=[[0, h], [0, w]])
        im = ax.imshow(H, extent=[0, w, h, 0], cmap="magma", vmin=0, vmax=vmax, aspect="auto")
        ax.set_title(f"{name}: matched keypoints over the test set ({counts[name]:.1f} per pair)", fontsize=9)
        fig.colorbar(im, ax=ax, fraction=0.02)
    ax = axes[2]
    ax.imshow(img, cmap="gray", vmin=0, vmax=255)
    (frozen, f0), (tuned, f1) = sets.items()
    r0, r1 = _cache_row(f0, seq_id, first[1]), _cache_row(f1, seq_id, first[1])
    ax.scatter(r0["pts1"][:, 0], r0["pts1"][:, 1], s=16, facecolors="none", edgecolors="cyan", lw=0.8, label=frozen)
    ax.scatter(r1["pts1"][:, 0], r1["pts1"][:, 1], s=14, marker="+", color="red", lw=0.8, label=tuned)
    ax.legend(loc="lower right", fontsize=7)
    ax.set_title(f"example frame {seq_id}/{first[1]}", fontsize=9)
    ax.set_axis_off()
    fig.tight_layout()
    _save(fig, out)
    return {keys[k]: v for k, v in counts.items()}


def vo_trajectories_figure(params: Mapping[str, Any], out: str | Path) -> None:
    """Top view (x, z) of every test sequence of the VO domain: ground truth and each VO variant."""
    from deepfepe.geometry.alignment import align_trajectory
    from deepfepe.sequences.kitti_poses import read_kitti_poses

    plt = _plt()
    vo = params["evaluation"]["vo"]
    variants = [v for v in params["report"]["tables"]["vo"] if v in params["variants"]]
    test = params["domains"][vo["domain"]]["splits"]["test"]
    fig, axes = plt.subplots(1, len(test), figsize=(6 * len(test), 5.5), squeeze=False)
    for ax, s in zip(axes[0], test):
        gt = load_sequence(paths.domain_root(params, vo["domain"]), s, check_images=False).poses
        ax.plot(gt[:, 0, 3], gt[:, 2, 3], color="black", lw=2.0, label="ground truth")
        for v in variants:
            est = read_kitti_poses(paths.path(params, "vo", variant=v, seed=_first_seed(params)).parent / f"{s}.txt")
            al = align_trajectory(est, gt, with_scale=bool(vo["align"])) if vo["align"] else est
            ax.plot(al[:, 0, 3], al[:, 2, 3], lw=1.0, label=v)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("z (m)")
        ax.set_title(f"sequence {s} (top view)", fontsize=10)
        ax.legend(fontsize=7)
    fig.tight_layout()
    _save(fig, out)


TRAINING_CURVES = paths.TRAINING_CURVES


def training_curve_tables(params: Mapping[str, Any]) -> dict[str, pd.DataFrame]:
    """The training curves as data, one table per curve kind (``TRAINING_CURVES``): the training
    loss per step and the validation score per validation of every trained variant of the first
    seed (newest finished MLflow run), DeepF pre-training (``pe``) and end-to-end (``e2e``) apart,
    since their step counts differ. Columns: ``step`` and one per variant (the steps of one kind
    are shared: every variant of a kind trains the same iterations and validates on the same
    schedule)."""
    from deepfepe.tracking import metric_history

    tables: dict[str, dict[str, dict[int, float]]] = {k: {} for k in TRAINING_CURVES}
    for v, d in params["variants"].items():
        if d["pose"] != "deepf":
            continue
        kind = "e2e" if d["end_to_end"] else "pe"
        stage = f"{kind}_train"
        for curve, key in (("loss", "loss"), ("validation", "val_score")):
            hist = metric_history(stage, v, key, str(params["profile"]), _first_seed(params))
            if hist:
                tables[f"{curve}_{kind}"][v] = dict(hist)
    out = {}
    for name, cols in tables.items():
        steps = sorted({s for c in cols.values() for s in c})
        out[name] = pd.DataFrame({"step": steps, **{v: [c.get(s, float("nan")) for s in steps] for v, c in cols.items()}})
    return out


def write_training_curve_tables(params: Mapping[str, Any], outs: Mapping[str, str | Path]) -> None:
    """``outs``: curve kind (``TRAINING_CURVES``) -> CSV path, written atomically."""
    from deepfepe.io import write_text

    tables = training_curve_tables(params)
    for name, out in outs.items():
        write_text(out, tables[name].to_csv(index=False, float_format="%.6g"))


def training_curves_figure(params: Mapping[str, Any], out: str | Path) -> list[str]:
    """Loss and validation score per step of every trained (pe_train / e2e_train) variant, from the
    newest finished MLflow run of each. Returns the variants drawn."""
    from deepfepe.tracking import metric_history

    plt = _plt()
    fig, (a, b) = plt.subplots(1, 2, figsize=(13, 4.5))
    drawn = []
    for v, d in params["variants"].items():
        if d["pose"] != "deepf":
            continue
        stage = "e2e_train" if d["end_to_end"] else "pe_train"
        loss = metric_history(stage, v, "loss", str(params["profile"]), _first_seed(params))
        score = metric_history(stage, v, "val_score", str(params["profile"]), _first_seed(params))
        if not loss:
            continue
        steps, values = zip(*loss)
        k = max(1, len(values) // 50)  # a running mean keeps the curves readable
        smooth = np.convolve(values, np.ones(k) / k, mode="valid")
        line = a.plot(steps[k - 1:], smooth, lw=1.0, label=v)[0]
        if score:
            b.plot(*zip(*score), marker="o", ms=3, lw=1.0, color=line.get_color(), label=v)
        drawn.append(v)
    a.set_xlabel("step")
    a.set_ylabel("training loss (running mean)")
    a.set_yscale("log")
    b.set_xlabel("step")
    b.set_ylabel("validation score (mean of the headline inlier ratios)")
    for ax in (a, b):
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    _save(fig, out)
    return drawn
