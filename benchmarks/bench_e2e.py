"""Print end-to-end training steps/s on this machine and where one step's time goes.

    python benchmarks/bench_e2e.py [--configfile params.yaml ...] [--threads 1] [--steps 10]

Reads the rendered train frames of ``pe.domain`` (render them first, e.g. with
``snakemake -c2 reports/tables.tex`` or the render rules) and random SuperPoint / DeepF weights at
the profile's widths. One step is timed part by part, in the order training runs them (the steps
of ``EndToEnd.keypoints`` and ``e2e_loss``, at the extraction scale): data loading, SuperPoint
forward, heatmap + NMS + keypoint extraction, Softargmax refinement, descriptor sampling + mutual-NN matching, DeepF forward and the loss (the variant's plus the
keypoint loss; the weighted eight-point SVDs are reported separately, from the torch profiler),
backward, and the optimiser step.
The non-network share (data, NMS, Softargmax, matching, SVD) should stay under a quarter.
"""
from __future__ import annotations

import argparse
import time
from collections import defaultdict

import numpy as np
import torch

from deepfepe.config import load_params
from deepfepe.memory import keep_freed_memory
from deepfepe.features.keypoints import extract_keypoints, sample_descriptors, softargmax_refine
from deepfepe.features.matching import shift_averaged_heatmap
from deepfepe.features.scaling import resize_images, scaled_pixels, scaled_size, to_frame
from deepfepe.features.superpoint import CELL, SuperPoint
from deepfepe.train.deepf import batch_loss
from deepfepe.pose.deepf import make_model
from deepfepe.pose.losses import keypoint_epipolar_loss
from deepfepe.train.end_to_end import EndToEnd, read_image_pairs, trainer_config, with_correspondences


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configfile", nargs="+", default=["params.yaml"])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--variant", default="Sp-Df-fp-end")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    keep_freed_memory()  # as the deepfepe command does: time what the pipeline runs
    p = load_params(args.configfile)
    cfg = trainer_config(p, args.variant)
    t0 = time.perf_counter()
    pairs = read_image_pairs(p, p["pe"]["domain"], "train")
    print(f"{len(pairs)} train pairs of {p['pe']['domain']} ({tuple(pairs.images.shape[1:])} px) read in {time.perf_counter() - t0:.1f} s")
    torch.manual_seed(0)
    model = EndToEnd(SuperPoint(width=float(cfg["width"])), make_model(cfg), cfg["extract"], bool(cfg["softargmax"]))
    model.train()
    opt = torch.optim.Adam(model.parameters(), lr=float(cfg["lr"]))
    dev = torch.device("cpu")
    rng = np.random.default_rng(0)
    bs = int(cfg["batch_size"])
    parts: dict[str, float] = defaultdict(float)

    def tick(name: str, t: float) -> float:
        now = time.perf_counter()
        parts[name] += now - t
        return now

    def step(record: bool) -> None:
        t = time.perf_counter()
        b = pairs.take(torch.as_tensor(rng.choice(len(pairs), bs, replace=False)), dev)
        imgs = torch.cat([b["img1"], b["img2"]])
        frame_hw = tuple(imgs.shape[-2:])
        hw = scaled_size(*frame_hw, model.scale)
        t = tick("data loading", t)
        # The steps of EndToEnd.keypoints, timed one by one: SuperPoint at the extraction scale
        # (its heatmap averaged over the shifted copies, if any), NMS in scaled pixels, ...
        heat, out = shift_averaged_heatmap(model.superpoint, resize_images(imgs, hw), model.shifts)
        t = tick("SuperPoint forward", t)
        kps, _ = extract_keypoints(heat, scaled_pixels(model.nms_radius, model.scale), model.threshold,
                                   scaled_pixels(model.border, model.scale), model.top_k)
        t = tick("heatmap + NMS + extraction", t)
        if model.softargmax:
            kps = softargmax_refine(heat, kps, patch=5)
        t = tick("Softargmax", t)
        with torch.no_grad():
            desc = sample_descriptors(out["desc_coarse"], [k.detach() for k in kps], stride=CELL)
        kps = [to_frame(k, frame_hw, hw) for k in kps]
        m = [model.match(kps[i], desc[i], kps[bs + i], desc[bs + i]) for i in range(bs)]
        c, keep = with_correspondences(model, b, model.pad_matches(m, dev))
        t = tick("descriptors + matching", t)
        if not bool(keep.any()):
            return
        # ... and the loss of e2e_loss: the variant's, plus the keypoint loss.
        loss, _ = batch_loss(model.deepf, c, cfg, 0)
        kl = cfg["keypoint_loss"]
        if float(kl["weight"]) > 0:
            loss = loss + float(kl["weight"]) * keypoint_epipolar_loss(c["pts1"], c["pts2"], c["valid"], c["K1"], c["K2"], c["R"],
                                                                       c["t"], float(kl["threshold_px"]))
        t = tick("DeepF forward + loss", t)
        opt.zero_grad()
        loss.backward()
        t = tick("backward", t)
        opt.step()
        tick("optimiser step", t)
        if not record:
            parts.clear()

    step(False)
    t0 = time.perf_counter()
    for _ in range(args.steps):
        step(True)
    total = time.perf_counter() - t0
    measured = dict(parts)
    with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
        step(False)
    ops = prof.key_averages()
    svd = sum(e.self_cpu_time_total for e in ops if "svd" in e.key.lower()) / 1e6
    step_total = sum(e.self_cpu_time_total for e in ops) / 1e6
    svd_share = svd / step_total if step_total else 0.0

    dt = total / args.steps
    print(f"end-to-end training ({args.variant}, batch {bs} pairs, {args.threads} thread(s)): {1 / dt:.2f} steps/s, {dt:.3f} s/step")
    for name, s in measured.items():
        print(f"  {name:28s} {s / args.steps * 1e3:8.1f} ms  {s / total:6.1%}")
    print(f"  {'of which SVD (profiler)':28s} {svd_share * dt * 1e3:8.1f} ms  {svd_share:6.1%}")
    non_network = (measured["data loading"] + measured["heatmap + NMS + extraction"] + measured["Softargmax"]
                   + measured["descriptors + matching"]) / total + svd_share
    print(f"non-network share (data, NMS, Softargmax, matching, SVD): {non_network:.1%} (target < 25%)")
    print(f"{cfg['iterations']} iterations = {int(cfg['iterations']) * dt:.0f} s (+ validation)")


if __name__ == "__main__":
    main()
