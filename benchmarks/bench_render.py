"""Print rendering throughput (frames/s) per domain at the profile's resolution, one thread.

    python benchmarks/bench_render.py [--configfile params.yaml ...] [--frames 40]
"""
from __future__ import annotations

import argparse
import time

import cv2
import numpy as np

from deepfepe.config import load_params
from deepfepe.scenes.synth import make_renderer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--frames", type=int, default=40)
    args = ap.parse_args()
    cv2.setNumThreads(1)
    p = load_params(args.configfile)
    total_frames = 0
    for name, dom in p["domains"].items():
        if dom["source"] != "render":
            continue
        seq = next(s for split in ("test", "train", "val") for s in dom["splits"][split])
        t0 = time.perf_counter()
        renderer, poses, _ = make_renderer(dom, seq)
        setup = time.perf_counter() - t0
        n = min(args.frames, len(poses))
        t0 = time.perf_counter()
        for i in range(n):
            renderer.render(poses[i], np.random.default_rng(i))
        dt = time.perf_counter() - t0
        r = dom["render"]
        frames = sum(r["frames"][s] * len(dom["splits"][s]) for s in ("train", "val", "test"))
        total_frames += frames
        h, w = r["image_size"]
        print(f"{name}: {w}x{h}, supersample {r['supersample']}: {n / dt:.2f} frames/s (scene set-up {setup:.2f} s); "
              f"{frames} frames in the profile -> {frames / (n / dt) / 60:.1f} min on one core")
    print(f"profile {p['profile']}: {total_frames} frames to render")


if __name__ == "__main__":
    main()
