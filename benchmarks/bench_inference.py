"""Print image-pair-to-pose throughput of Si-MAGSAC and Sp-Df-fp-end on the same test pairs.

    python benchmarks/bench_inference.py [--configfile params.yaml ...] [--threads 1]
                                         [--domain synth-apollo] [--seed 0]

Needs the profile's rendered test frames and the trained Sp-Df-fp-end (run the pipeline first).
Each variant is timed in two parts, as the pipeline runs them: feature extraction + matching of
every consecutive pair (each frame described once, written to an HDF5 cache in a temporary
folder), then pose estimation of every cached pair (OpenCV MAGSAC++ / DeepF + recoverPose).
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from deepfepe import paths
from deepfepe.config import load_params
from deepfepe.memory import keep_freed_memory
from deepfepe.evaluate.pose_eval import estimate_pairs
from deepfepe.features.correspondences import build_cache


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--domain", default="synth-apollo")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as the deepfepe command does: time what the pipeline runs
    p = load_params(args.configfile)
    runs = [("Si-MAGSAC", "sift", None, None),
            ("Sp-Df-fp-end", "superpoint", paths.path(p, "e2e_superpoint", variant="Sp-Df-fp-end", seed=args.seed),
             paths.path(p, "e2e_deepf", variant="Sp-Df-fp-end", seed=args.seed))]
    print(f"profile {p['profile']}, {args.domain} test split, {args.threads} thread(s)")
    with tempfile.TemporaryDirectory() as tmp:
        for variant, features, fe_model, pe_model in runs:
            for f in (fe_model, pe_model):
                if f is not None and not Path(f).is_file():
                    raise SystemExit(f"{f} not found: run the pipeline first (snakemake -c2 reports/tables.tex)")
            cache = Path(tmp) / f"{features}.h5"
            t0 = time.perf_counter()
            build_cache(p, features, args.domain, "test", cache, progress=False, model=fe_model)
            t1 = time.perf_counter()
            df = estimate_pairs(p, variant, cache, progress=False, model=pe_model)
            t2 = time.perf_counter()
            n = len(df)
            print(f"{variant:13s} {n} pairs: extraction + matching {n / (t1 - t0):6.1f} pairs/s, "
                  f"pose estimation {n / (t2 - t1):7.1f} pairs/s, together {n / (t2 - t0):6.1f} pairs/s "
                  f"(median rot {df['rot_err_deg'].median():.3f} deg)")


if __name__ == "__main__":
    main()
