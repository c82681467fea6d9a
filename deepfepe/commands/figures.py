"""`deepfepe figures`: error CDFs and an example pair with epipolar lines, for one domain."""
from __future__ import annotations

import argparse
from pathlib import Path

from deepfepe.commands.common import check_choice, load_params, stage_run, unrecorded

SUMMARY = "error CDFs and an example pair with epipolar lines, for one domain"
DESCRIPTION = ("Reads: every variant's per-pair CSV on --domain and the domain's test images and poses.\n"
               "Writes: --cdf (PNG: rotation / translation error CDF per variant) and --pair (PNG: the test pair\n"
               "with the largest rotation, ground-truth and estimated epipolar lines), and the CDFs as data\n"
               "(--plots-dir/cdf_{rotation,translation}_<domain>.csv: threshold_deg and one column per variant).\n"
               "Logged to MLflow.")


def add_arguments(sp: argparse.ArgumentParser) -> None:
    sp.add_argument("--domain", required=True)
    sp.add_argument("--cdf", required=True)
    sp.add_argument("--pair", required=True)
    sp.add_argument("--plots-dir", default="reports/plots", help="where the CDFs' CSV files go (default: %(default)s)")


def run(args: argparse.Namespace) -> None:
    from deepfepe.paths import PATTERNS
    from deepfepe.report.figures import CDF_ERRORS, error_cdf_figure, example_pair_figure, load_pairs, write_cdf_tables

    p = load_params(args)
    check_choice(args.domain, list(unrecorded(p)["evaluation"]["domains"]), "evaluation domain")
    with stage_run(p, "figures", "all", args.domain, domain=args.domain) as tracked:
        pairs = load_pairs(p, args.domain)
        error_cdf_figure(pairs, args.domain, args.cdf)
        data = {e: Path(args.plots_dir) / Path(PATTERNS["plot_cdf"].format(error=e, domain=args.domain)).name for e in CDF_ERRORS}
        write_cdf_tables(pairs, data)
        shown = example_pair_figure(p, args.domain, pairs, args.pair)
        tracked.log_artifact(args.cdf, "figures")
        tracked.log_artifact(args.pair, "figures")
        for f in data.values():
            tracked.log_artifact(f, "plots")
    print(f"wrote {args.cdf} and {args.pair} (pair {shown})")
