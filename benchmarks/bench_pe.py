"""Print DeepF (pose estimation) throughput on this machine: cache reading, training, inference.

    python benchmarks/bench_pe.py [--configfile params.yaml ...] [--threads 1] [--cache PATH]

Reads the profile's SIFT train cache of ``pe.domain`` (build it first with
``snakemake -c2 data/default/cache/sift/synth-kitti/train.h5``) or the file given by ``--cache``.
Reports: pairs/s of the batched cache read (the trainer reads each file once into memory),
training steps/s and pairs/s with the F-loss and with the pose-loss at ``pe.train.batch_size``,
and inference pairs/s of the final estimate; then how long ``pe.train.iterations`` steps take, so
the cache is never the bottleneck (reading is orders of magnitude faster than training).
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from deepfepe import paths
from deepfepe.config import load_params
from deepfepe.memory import keep_freed_memory
from deepfepe.train.deepf import batch_loss, predict_fundamentals, read_pairs, trainer_config
from deepfepe.pose.deepf import make_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--cache", help="a correspondence cache (default: the SIFT train cache of pe.domain)")
    ap.add_argument("--steps", type=int, default=30)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as the deepfepe command does: time what the pipeline runs
    p = load_params(args.configfile)
    cache = args.cache or paths.path(p, "cache", features="sift", domain=p["pe"]["domain"], split="train")

    t0 = time.perf_counter()
    pairs = read_pairs(cache)
    read_s = time.perf_counter() - t0
    n = pairs.pts1.shape[1]
    print(f"cache {cache}: {len(pairs)} pairs x {n} matches read in {read_s:.2f} s = {len(pairs) / read_s:.0f} pairs/s")

    dev = torch.device("cpu")
    for loss in ("f", "pose"):
        cfg = {**trainer_config(p, next(iter(p["variants"]))), "loss": loss}
        torch.manual_seed(0)
        model = make_model(cfg)
        opt = torch.optim.Adam(model.parameters(), lr=float(cfg["lr"]))
        bs = min(int(cfg["batch_size"]), len(pairs))
        rng = np.random.default_rng(0)

        def step(k: int) -> None:
            b = pairs.take(rng.choice(len(pairs), bs, replace=False), dev)
            value, _ = batch_loss(model, b, cfg, k)
            opt.zero_grad()
            value.backward()
            opt.step()

        step(0)
        t0 = time.perf_counter()
        for k in range(args.steps):
            step(k + 1)
        dt = (time.perf_counter() - t0) / args.steps
        total = int(cfg["iterations"]) * dt
        print(f"train ({loss}-loss): {1 / dt:.1f} steps/s, {bs / dt:.0f} pairs/s at batch {bs}; "
              f"{cfg['iterations']} iterations = {total:.0f} s (+ validation)")
    t0 = time.perf_counter()
    predict_fundamentals(model, pairs, dev)
    dt = time.perf_counter() - t0
    print(f"inference: {len(pairs) / dt:.0f} pairs/s (final F of every pair, eval mode)")
    print(f"model: width {p['pe']['model']['width']}, {sum(q.numel() for q in model.parameters())} parameters, "
          f"{p['pe']['model']['passes']} passes; threads {args.threads}")


if __name__ == "__main__":
    main()
