"""`deepfepe paper-figures`: the paper's Fig. 3 comparison, VO trajectories and training curves."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import load_params, stage_run

SUMMARY = "the paper's Fig. 3 comparison, VO trajectories and training curves"
DESCRIPTION = ("Reads: per-pair files, caches and DeepF checkpoints of Si-Ran / Si-Df-fp / Sp-Df-fp-end, the VO\n"
               "trajectories, the MLflow training runs. Writes: the three PNGs, and the training curves as data\n"
               "(--plots-dir/training_{loss,validation}_{pe,e2e}.csv: step and one column per variant).")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--comparison", required=True)
    sp.add_argument("--vo", required=True)
    sp.add_argument("--curves", required=True)
    sp.add_argument("--plots-dir", default="reports/plots", help="where the curves' CSV files go (default: %(default)s)")


def run(args: argparse.Namespace) -> None:
    from deepfepe.paths import PATTERNS
    from deepfepe.report.paper_figures import (TRAINING_CURVES, comparison_figure, training_curves_figure,
                                               vo_trajectories_figure, write_training_curve_tables)

    from deepfepe.tracking import wait_for_spool

    p = load_params(args)
    with stage_run(p, "paper_figures", "all", p["report"]["source_domain"]) as tracked:
        wait_for_spool()  # the training curves come from the training runs' metric histories in the store
        picks = comparison_figure(p, args.comparison)
        vo_trajectories_figure(p, args.vo)
        drawn = training_curves_figure(p, args.curves)
        data = {c: Path(args.plots_dir) / Path(PATTERNS["plot_training"].format(curve=c)).name for c in TRAINING_CURVES}
        write_training_curve_tables(p, data)
        for f in (args.comparison, args.vo, args.curves):
            tracked.log_artifact(f, "figures")
        for f in data.values():
            tracked.log_artifact(f, "plots")
    print(f"wrote {args.comparison} (pairs {picks}), {args.vo}, {args.curves} (variants {', '.join(drawn)})")
