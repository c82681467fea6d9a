"""The summary's section on the diagnose stage (deepfepe/evaluate/diagnose.py): does DeepF learn?"""
from __future__ import annotations

import json
from typing import Any, Mapping

import numpy as np

from deepfepe import paths


def load_diagnostics(params: Mapping[str, Any]) -> dict[str, dict[str, Any]]:
    """{variant: diagnostic} of every diagnosed variant (:func:`deepfepe.paths.diagnosed_variants`) on
    the source domain (the diagnose stage's files), each row averaged over the variant's run seeds
    (``seeds`` lists them)."""
    d = params["report"]["source_domain"]
    out: dict[str, dict[str, Any]] = {}
    for v in paths.diagnosed_variants(params):
        runs = [json.loads(paths.path(params, "diagnose", variant=v, domain=d, seed=str(s)).read_text()) for s in paths.variant_seeds(params, v)]
        res = dict(runs[0])
        res["rows"] = [{k: (r0[k] if k == "weights" else float(np.mean([run["rows"][i][k] for run in runs]))) for k in r0}
                       for i, r0 in enumerate(runs[0]["rows"])]
        res["seeds"] = paths.variant_seeds(params, v)
        out[v] = res
    return out


def markdown(results: Mapping[str, Mapping[str, Any]], domain: str) -> list[str]:
    """Summary lines: one table per diagnosed variant ({variant: diagnose() result})."""
    lines = ["## Does DeepF learn? The weighted eight-point under reference weights and the trained network", "",
             f"On the `{domain}` test pairs, the solver DeepF uses, with: every match weighted equally (`uniform`); weight 1 on "
             "the matches within the threshold of the true epipolar geometry (`oracle`, a perfect inlier classifier); "
             "the RANSAC baseline's inlier set; and the trained network after each pass. `inlier mass`: the mean summed "
             "weight on true inliers; `eff. points`: the median effective number of matches a weighting uses, "
             "(sum w)^2 / sum w^2 (k for equal weight on k matches). The gap between `oracle` and the last pass is what "
             "training has not closed.", ""]
    for v, res in results.items():
        lines += [f"### {v}", "", f"{res['n_pairs']} pairs, {res['mean_matches']:.0f} matches per pair, "
                  f"{100 * res['true_inlier_fraction']:.1f} % of them within {res['oracle_px']:g} px of the true epipolar lines.", "",
                  "| weights | rot. median | trans. median | rot. inlier | trans. inlier | inlier mass | eff. points |",
                  "|---|---|---|---|---|---|---|"]
        for r in res["rows"]:
            lines.append(f"| {r['weights']} | {r['rot_median']:.3f} | {r['trans_median']:.2f} | {r['rot_inlier']:.3f} | "
                         f"{r['trans_inlier']:.3f} | {r['inlier_mass']:.3f} | {r['effective_points']:.0f} |")
        lines.append("")
    return lines
