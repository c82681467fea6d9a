"""Print every variant's pose error on a real, calibrated photograph pair with known pose.

    python benchmarks/bench_real_pair.py [--configfile params.yaml ...] [--variants Sp-Ran Sp-Df-f ...] [--threads 1]

The pair is scikit-image's ``stereo_motorcycle`` (Middlebury 2014, rectified, 500x741, shipped
inside the package): the right view is the left one moved sideways by the baseline, with no
rotation, so the true pose is R = I, t = (-1, 0, 0) (X2 = R X1 + t). Its calibration (focal
length 994.978 px, principal point (311.193, 254.877), the right view's shifted by 31.086 px in x)
is the one scikit-image documents for these down-sampled images. Every variant runs as
``deepfepe estimate`` runs it, with the pipeline's checkpoints of the profile (run the pipeline
first): learned variants at about the training frames' pixel count with the photograph's aspect
ratio. Sideways motion is one the training never shows (it is forward driving only), so this
measures how far each variant's learning carries off the training motion, on one pair.

With ``--crops``, each variant also runs on 9 crops of the pair (75 % of each side, on a 3x3 grid of
offsets, each with its principal points moved by the offset): the same pose on other image
contents and extents, so one lucky or unlucky estimate does not decide a row. It prints the median
errors over the full pair and the crops and how many of the 10 are within 10 deg in translation.
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from deepfepe.config import load_params
from deepfepe.estimate import EstimateError, estimate_pair
from deepfepe.geometry import pose_errors

FOCAL_PX = 994.978
PRINCIPAL = (311.193, 254.877)
RIGHT_DX_PX = 31.086
R_TRUE = np.eye(3)
T_TRUE = np.array([-1.0, 0.0, 0.0])


CROP_FRACTION = 0.75


def intrinsics(dx: float = 0.0, x0: int = 0, y0: int = 0) -> np.ndarray:
    """(3, 3) intrinsics of the left view, or of the right one with ``dx`` = its principal point
    shift, for the image cropped at column ``x0``, row ``y0``."""
    return np.array([[FOCAL_PX, 0.0, PRINCIPAL[0] + dx - x0], [0.0, FOCAL_PX, PRINCIPAL[1] - y0], [0.0, 0.0, 1.0]])


def crop_windows(h: int, w: int, fraction: float = CROP_FRACTION) -> list[tuple[int, int, int, int]]:
    """The full image and 9 crops of ``fraction`` of each side on a 3x3 grid: (x0, y0, width, height)."""
    ch, cw = int(h * fraction), int(w * fraction)
    return [(0, 0, w, h)] + [(x0, y0, cw, ch) for y0 in (0, (h - ch) // 2, h - ch) for x0 in (0, (w - cw) // 2, w - cw)]


def errors(r: dict) -> tuple[float, float]:
    """(rotation, translation) error in degrees of one estimate (180, 180 when it failed)."""
    if not r["ok"]:
        return 180.0, 180.0
    rot, tr = pose_errors(np.array(r["R"])[None], np.array(r["t"])[None], R_TRUE[None], T_TRUE[None])
    return float(rot[0]), float(tr[0])


def crop_errors(p: dict, variant: str, left: np.ndarray, right: np.ndarray,
                windows: list[tuple[int, int, int, int]] | None = None) -> np.ndarray:
    """(K, 2) rotation / translation errors (deg) of ``variant`` on ``windows`` (x0, y0, width,
    height; default :func:`crop_windows`: the full pair and its 9 crops, K = 10)."""
    out = []
    for x0, y0, cw, ch in crop_windows(*left.shape[:2]) if windows is None else windows:
        r = estimate_pair(p, variant, left[y0:y0 + ch, x0:x0 + cw], right[y0:y0 + ch, x0:x0 + cw], intrinsics(0.0, x0, y0),
                          K2=intrinsics(RIGHT_DX_PX, x0, y0))
        out.append(errors(r))
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--variants", nargs="*", help="default: every variant of the profile")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--crops", action="store_true", help="also run each variant on 9 crops of the pair (75 %% of each side)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import skimage.data

    left, right, _ = skimage.data.stereo_motorcycle()
    p = load_params(args.configfile)
    variants = args.variants or list(p["variants"])
    unknown = [v for v in variants if v not in p["variants"]]
    if unknown:
        raise SystemExit(f"--variants: unknown variant(s) {', '.join(unknown)}; the profile has {', '.join(p['variants'])}")
    print(f"stereo_motorcycle {left.shape[1]}x{left.shape[0]}, true pose R = I, t = (-1, 0, 0); profile {p['profile']}, "
          f"seed {p['seeds'][0]}")
    print("| variant | rotation error (deg) | translation error (deg) | resolution used | correspondences | DeepF effective points |")
    print("|---|---|---|---|---|---|")
    full: dict[str, tuple[float, float]] = {}  # the full pair's errors, reused by --crops
    for v in variants:
        try:
            r = estimate_pair(p, v, left, right, intrinsics(), K2=intrinsics(RIGHT_DX_PX))
        except EstimateError as e:
            print(f"| {v} | not run: {e} | | | | |")
            continue
        full[v] = errors(r)
        if not r["ok"]:
            print(f"| {v} | failed | failed | | {r['correspondences']} | |")
            continue
        rot, tr = full[v]
        h, w = r["resolution"]["used"]
        eff = r["deepf_weights"]["effective_points"] if r["deepf_weights"] else None
        print(f"| {v} | {rot:.2f} | {tr:.1f} | {w}x{h} | {r['correspondences']} | {'' if eff is None else f'{eff:.0f}'} |")
    if args.crops:
        print(f"\nThe full pair and 9 crops ({CROP_FRACTION:.0%} of each side): median errors (deg), and how many of the 10 "
              "are within 10 deg in translation")
        print("| variant | rotation median | translation median | translation < 10 deg |")
        print("|---|---|---|---|")
        crops = crop_windows(*left.shape[:2])[1:]
        for v in variants:
            if v not in full:  # not run above: its error is printed there
                continue
            e = np.vstack([full[v], crop_errors(p, v, left, right, crops)])
            print(f"| {v} | {np.median(e[:, 0]):.2f} | {np.median(e[:, 1]):.1f} | {int((e[:, 1] < 10).sum())} / {len(e)} |")


if __name__ == "__main__":
    main()
