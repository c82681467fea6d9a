"""The `figures` stage: error CDFs per domain and an example pair with epipolar lines (Fig. 3 style)."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import torch  # noqa: E402

from deepfepe import paths  # noqa: E402
from deepfepe.sequences.kitti import load_sequence  # noqa: E402
from deepfepe.pose.classical import POSE_COLUMNS  # noqa: E402
from deepfepe.geometry import fundamental_from_pose  # noqa: E402

COLOURS = ["tab:red", "tab:blue", "tab:orange", "tab:purple", "tab:brown", "tab:pink", "tab:olive", "tab:cyan", "tab:gray", "black"]


def fundamental(R: np.ndarray, t: np.ndarray, K1: np.ndarray, K2: np.ndarray) -> np.ndarray:
    """F (3, 3) with x2^T F x1 = 0, from the geometry module (numpy in, numpy out)."""
    as_t = lambda a: torch.from_numpy(np.array(a, np.float64))[None]
    return fundamental_from_pose(as_t(R), as_t(t), as_t(K1), as_t(K2))[0].numpy()


def cdf_points(errors: np.ndarray, floor: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Empirical CDF of errors: x sorted (clipped below at ``floor`` for a log axis), y = k / n."""
    e = np.sort(np.asarray(errors, float))
    return np.maximum(e, floor), np.arange(1, len(e) + 1) / len(e)


def load_pairs(params: Mapping[str, Any], domain: str) -> dict[str, pd.DataFrame]:
    """Per-pair estimates and errors of every variant on ``domain`` (the evaluate stage's CSVs)."""
    seed = str(params["seeds"][0])  # figures show the first run seed
    return {v: pd.read_csv(paths.path(params, "pairs", variant=v, domain=domain, seed=seed), dtype={"seq": str}) for v in params["variants"]}


CDF_ERRORS = dict(zip(paths.CDF_ERRORS, ("rot_err_deg", "trans_err_deg")))


def cdf_table(pairs: Mapping[str, pd.DataFrame], column: str, thresholds: np.ndarray | None = None) -> pd.DataFrame:
    """The error CDFs as data: ``threshold_deg`` and, per variant, the fraction of pairs whose
    ``column`` error is at most the threshold (a failed pair carries the evaluation's
    failure_error_deg). The default thresholds are 121 log-spaced values from 1e-3 to 180 deg,
    the figure's x axis."""
    if thresholds is None:
        x = np.logspace(-3, np.log10(180.0), 121)
        x[-1] = 180.0  # exactly: 10 ** log10(180) falls short, and failed pairs sit at 180
    else:
        x = np.asarray(thresholds, float)
    table = {"threshold_deg": x}
    for v, df in pairs.items():
        e = np.sort(df[column].to_numpy(float))
        table[v] = np.searchsorted(e, x, side="right") / max(len(e), 1)
    return pd.DataFrame(table)


def write_cdf_tables(pairs: Mapping[str, pd.DataFrame], outs: Mapping[str, str | Path]) -> None:
    """``outs``: error name (``rotation`` / ``translation``) -> CSV path, written atomically."""
    from deepfepe.io import write_text

    for error, out in outs.items():
        write_text(out, cdf_table(pairs, CDF_ERRORS[error]).to_csv(index=False, float_format="%.6g"))


def error_cdf_figure(pairs: Mapping[str, pd.DataFrame], domain: str, out: str | Path) -> None:
    """Two panels (rotation, translation): fraction of pairs with error below x, one curve per variant."""
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), constrained_layout=True)
    for ax, col, name in zip(axes, ("rot_err_deg", "trans_err_deg"), ("rotation", "translation")):
        for k, (v, df) in enumerate(pairs.items()):
            x, y = cdf_points(df[col].to_numpy())
            # Past the palette, the colours come round again dashed: 11 variants, 10 colours.
            ax.step(x, y, where="post", color=COLOURS[k % len(COLOURS)], ls="-" if k < len(COLOURS) else "--", label=v)
        ax.set_xscale("log")
        ax.set_xlim(1e-3, 180)
        ax.set_ylim(0, 1)
        ax.set_xlabel(f"{name} error (deg)")
        ax.set_ylabel("fraction of pairs")
        ax.grid(True, which="both", alpha=0.3)
        ax.set_title(f"{domain}: {name}")
    axes[0].legend(loc="upper left", fontsize=8)
    _save(fig, out)


def _save(fig, out: str | Path) -> None:
    from deepfepe.io import atomic_path

    with atomic_path(out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png", metadata={"Software": None})
    plt.close(fig)


def _line_segment(l: np.ndarray, w: int, h: int) -> tuple[np.ndarray, np.ndarray] | None:
    """End points of the line a x + b y + c = 0 inside a w x h image, or None."""
    a, b, c = l
    pts = []
    if abs(b) > 1e-12:
        for x in (0.0, w - 1.0):
            y = -(a * x + c) / b
            if 0 <= y <= h - 1:
                pts.append((x, y))
    if abs(a) > 1e-12:
        for y in (0.0, h - 1.0):
            x = -(b * y + c) / a
            if 0 <= x <= w - 1:
                pts.append((x, y))
    if len(pts) < 2:
        return None
    p = np.array(pts[:2])
    return p[:, 0], p[:, 1]


def example_pair_figure(params: Mapping[str, Any], domain: str, pairs: Mapping[str, pd.DataFrame], out: str | Path, n_lines: int = 8) -> dict[str, Any]:
    """The test pair with the largest ground-truth rotation: its two images, and in the second the
    epipolar lines of spread-out points of the first under the true F (green) and each variant's F.

    Returns:
        which pair was drawn: {seq, frame1, frame2, rotation_deg}.
    """
    root = paths.domain_root(params, domain)
    seqs = {s: load_sequence(root, s, check_images=False) for s in params["domains"][domain]["splits"]["test"]}
    best = None
    for s, seq in seqs.items():
        rel = np.linalg.inv(seq.poses[1:]) @ seq.poses[:-1]
        ang = np.degrees(np.arccos(np.clip((np.trace(rel[:, :3, :3], axis1=1, axis2=2) - 1) / 2, -1, 1)))
        i = int(np.argmax(ang))
        if best is None or ang[i] > best[2]:
            best = (s, i, float(ang[i]), rel[i])
    s, i, angle, rel = best
    seq = seqs[s]
    img1, img2 = seq.image(i), seq.image(i + 1)
    K = seq.K
    h, w = img1.shape[:2]
    F_gt = fundamental(rel[:3, :3], rel[:3, 3], K, K)
    # Points of image 1 spread over a grid (lines through the whole image, not only matches).
    gx, gy = np.meshgrid(np.linspace(0.1 * w, 0.9 * w, 4), np.linspace(0.25 * h, 0.75 * h, max(1, n_lines // 4)))
    pts = np.stack([gx.ravel(), gy.ravel(), np.ones(gx.size)], 1)
    fig, axes = plt.subplots(1, 2, figsize=(12, 12 * h / (2 * w) + 0.8), constrained_layout=True)
    axes[0].imshow(img1)
    axes[0].scatter(pts[:, 0], pts[:, 1], s=14, c="yellow", edgecolors="black", linewidths=0.5)
    axes[0].set_title(f"{domain} seq {s} frame {i}")
    axes[1].imshow(img2)
    axes[1].set_title(f"frame {i + 1}: rotation {angle:.2f} deg; green = ground truth")
    for l in (F_gt @ pts.T).T:
        seg = _line_segment(l, w, h)
        if seg:
            axes[1].plot(*seg, color="lime", lw=1.6)
    for k, (v, df) in enumerate(pairs.items()):
        row = df[(df["seq"] == s) & (df["frame1"] == i)]
        if row.empty:
            continue
        r = row.iloc[0]
        R = r[POSE_COLUMNS[:9]].to_numpy(float).reshape(3, 3)
        t = r[POSE_COLUMNS[9:]].to_numpy(float)
        F = fundamental(R, t, K, K)
        for j, l in enumerate((F @ pts.T).T):
            seg = _line_segment(l, w, h)
            if seg:
                axes[1].plot(*seg, color=COLOURS[k % len(COLOURS)], lw=0.9, ls="--",
                             label=f"{v} (rot err {r['rot_err_deg']:.3f}, trans err {r['trans_err_deg']:.2f} deg)" if j == 0 else None)
    axes[1].legend(loc="lower left", fontsize=7)
    for ax in axes:
        ax.set_axis_off()
    _save(fig, out)
    return {"seq": s, "frame1": i, "frame2": i + 1, "rotation_deg": angle}
