"""`deepfepe keypoint-distribution`: the paper's Fig. 5: keypoints before / after end-to-end training."""
from __future__ import annotations

import argparse

from deepfepe.commands.common import check_choice, load_params, stage_run, unrecorded

SUMMARY = "the paper's Fig. 5: keypoints before / after end-to-end training"
DESCRIPTION = ("Reads: the frozen-SuperPoint and --variant's test caches of report.source_domain. Writes: --out (PNG).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--variant", required=True)
    sp.add_argument("--out", required=True)


def run(args: argparse.Namespace) -> None:
    from deepfepe.report.paper_figures import keypoint_distribution_figure

    p = load_params(args)
    check_choice(args.variant, [v for v, d in unrecorded(p)["variants"].items() if d["end_to_end"]], "end-to-end variant")
    with stage_run(p, "keypoint_distribution", args.variant, p["report"]["source_domain"], variant=args.variant) as tracked:
        counts = keypoint_distribution_figure(p, args.variant, args.out)
        tracked.log_metrics({"matches_per_pair": counts})
        tracked.log_artifact(args.out, "figures")
    print(f"wrote {args.out}: matches per pair {counts}")
