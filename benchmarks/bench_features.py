"""Print feature-extraction throughput on this machine (CPU threads as given), per profile.

    python benchmarks/bench_features.py [--configfile params.yaml ...] [--threads 2]

Reports: SuperPoint inference images/s and achieved GFLOP/s at the domain's resolution next to
what a plain float32 matmul reaches (the practical ceiling); MagicPoint and SuperPoint training
steps/s at the profile's batch sizes, in float32 and in bfloat16 (``fe.precision``); homography
adaptation seconds per frame; shapes images/s.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from deepfepe.config import load_params
from deepfepe.memory import keep_freed_memory
from deepfepe.precision import native_bfloat16
from deepfepe.fe_data.homography import sample_homographies
from deepfepe.fe_data.shapes import generate_split
from deepfepe.features.adaptation import homography_adaptation
from deepfepe.features.scaling import scaled_size
from deepfepe.features.superpoint import InferenceSuperPoint, SuperPoint, flops_per_image, heatmap_from_logits
from deepfepe.train.fe_stages import trainer_config
from deepfepe.train.magicpoint import make_batch
from deepfepe.train.superpoint import make_pair_batch
from deepfepe.features.losses import detector_loss, superpoint_loss


def timed(fn, repeat: int) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat


def matmul_gflops(n: int = 1024) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    return 2 * n**3 / timed(lambda: a @ b, 10) / 1e9


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as the deepfepe command does: time what the pipeline runs
    p = load_params(args.configfile)
    fe = p["fe"]
    h, w = p["domains"][fe["adaptation"]["domain"]]["render"]["image_size"]
    print(f"profile {p['profile']}, {args.threads} thread(s), width {fe['width']}")
    print(f"matmul ceiling: {matmul_gflops():.1f} GFLOP/s")

    net = SuperPoint(width=float(fe["width"])).eval()
    for m in net.modules():  # non-trivial BatchNorm statistics, so that folding them is checked
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.5, 0.5)
            m.running_var.uniform_(0.5, 2.0)
    fast = InferenceSuperPoint(net)
    fast_bf16 = InferenceSuperPoint(net)
    fast_bf16.net.precision = "bfloat16"
    s = float(fe["extract"].get("scale", 1.0))
    for label, (hh, ww) in (("frame", (h, w)), (f"extraction x{s:g}", scaled_size(h, w, s))):
        hh, ww = hh + (-hh % 8), ww + (-ww % 8)
        x = torch.rand(1, 1, hh, ww)
        gf = flops_per_image(net, hh, ww) / 1e9
        with torch.inference_mode():
            diff = max(float((a - b).abs().max()) for a, b in zip(net(x).values(), fast(x).values()))
            diff_bf16 = max(float((a - b).abs().max()) for a, b in zip(fast(x).values(), fast_bf16(x).values()))
            for name, model in (("SuperPoint", net), ("InferenceSuperPoint (BN folded, channels-last)", fast),
                                ("InferenceSuperPoint in bfloat16", fast_bf16)):
                dt = timed(lambda: model(x), args.repeat)
                print(f"{name} inference {ww}x{hh} ({label}): {1 / dt:.1f} images/s, {dt * 1000:.1f} ms, "
                      f"{gf:.2f} GFLOP/image -> {gf / dt:.1f} GFLOP/s")
        print(f"  largest output difference of the folded copy: {diff:.2e}; of its bfloat16 run: {diff_bf16:.2e} "
              f"(bfloat16 native here: {native_bfloat16(torch.device('cpu'))})")

    t0 = time.perf_counter()
    shapes = generate_split(20, tuple(fe["shapes"]["image_size"]), 0, "train")
    print(f"shapes: {len(shapes[0]) / (time.perf_counter() - t0):.0f} images/s")

    mp_cfg = trainer_config(p, "magicpoint")
    frames = (np.random.default_rng(0).random((8, h, w)) * 255).astype(np.uint8)
    kps = [np.random.default_rng(i).random((200, 2)).astype(np.float32) * [w - 1, h - 1] for i in range(8)]
    sp_cfg = trainer_config(p, "superpoint")
    for layout, channels_last, precision in (("channels-last", True, "float32"), ("channels-last, bfloat16", True, "bfloat16"),
                                             ("channels-first", False, "float32")):
        model = SuperPoint(width=float(fe["width"]), channels_last=channels_last, precision=precision).train()
        opt = torch.optim.Adam(model.parameters(), lr=1e-3)
        step = [0]

        def descend(loss: torch.Tensor) -> None:
            opt.zero_grad()
            loss.backward()
            opt.step()
            step[0] += 1

        def mp_step():
            xb, lb, vb = make_batch(shapes[0], shapes[1], mp_cfg, step[0], torch.device("cpu"))
            descend(detector_loss(model(xb)["logits"], lb, vb))

        dt = timed(mp_step, args.repeat)
        print(f"MagicPoint training ({layout}): {1 / dt:.2f} steps/s (batch {mp_cfg['batch_size']}) -> "
              f"{mp_cfg['iterations'] * dt / 60:.1f} min for {mp_cfg['iterations']} steps")

        def sp_step():
            xa, xb, la, lb, va, vb, Hs, g = make_pair_batch(frames, kps, sp_cfg, step[0], torch.device("cpu"))
            total, _ = superpoint_loss(model(xa), model(xb), la, lb, va, vb, Hs, g, lambda_desc=1.0,
                                       **{k: sp_cfg[k] for k in ("n_pos", "n_neg", "pos_margin", "neg_margin")})
            descend(total)

        dt = timed(sp_step, args.repeat)
        print(f"SuperPoint training ({layout}): {1 / dt:.2f} steps/s (batch {sp_cfg['batch_size']} pairs at {w}x{h}) -> "
              f"{sp_cfg['iterations'] * dt / 60:.1f} min for {sp_cfg['iterations']} steps")

    ha = fe["adaptation"]
    net.eval()
    Hs = torch.from_numpy(sample_homographies(np.random.default_rng(0), int(ha["n_homographies"]), h, w, **fe["homography"])).float()
    det = lambda t: heatmap_from_logits(net(t)["logits"])
    dt = timed(lambda: homography_adaptation(det, x, Hs, batch_size=int(ha["batch_size"])), max(1, args.repeat // 2))
    n_frames = sum(p["domains"][ha["domain"]]["render"]["frames"][s] * len(p["domains"][ha["domain"]]["splits"][s]) for s in ha["splits"])
    print(f"homography adaptation (K={ha['n_homographies']}): {dt:.2f} s/frame -> {n_frames * dt / 60:.1f} min for {n_frames} frames")


if __name__ == "__main__":
    main()
