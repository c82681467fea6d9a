"""`deepfepe render`: render one sequence of a domain in KITTI layout."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import check_choice, load_params, stage_run, unrecorded

SUMMARY = "render one sequence of a domain in KITTI layout"
DESCRIPTION = ("Reads: params (domains.<domain>.render, splits).\n"
               "Writes: <root>/sequences/<seq>/{image_2/*.png,calib.txt,times.txt} and <root>/poses/<seq>.txt\n"
               "(root = domains.<domain>.root); the pose file is written last, atomically.")
NEEDS_TORCH = False  # runs no network: torch stays unimported (~2 s per job)


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--domain", required=True)
    sp.add_argument("--sequence", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.scenes.synth import render_sequence

    p = load_params(args)
    check_choice(args.domain, list(unrecorded(p)["domains"]), "domain")
    dom = unrecorded(p)["domains"][args.domain]
    all_seqs = [s for split in ("train", "val", "test") for s in dom["splits"][split]]
    check_choice(args.sequence, all_seqs, f"sequence of domain {args.domain}")
    with stage_run(p, "render", "none", args.domain, domain=args.domain, seq=args.sequence) as tracked:
        import time

        t0 = time.perf_counter()
        out = render_sequence(p, args.domain, args.sequence, progress=not args.quiet)
        n = sum(1 for line in out.read_text().splitlines() if line.strip())
        tracked.log_metrics({"frames": n, "frames_per_second": n / (time.perf_counter() - t0)})
    print(f"wrote {out.parent.parent / 'sequences' / args.sequence} and {out}")
