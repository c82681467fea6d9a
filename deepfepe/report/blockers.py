"""The summary's section on the claims that do not hold: what the pipeline's own files say about
each trained variant a failing comparison puts first.

Two mechanisms are read from the training stages' ``metrics.json`` (best validation step, steps):

- a fine-tuning run (a variant with an ``init``) that published step 0 (``published_step``, or
  before that field the best validation step) published its start, so the variant *is* its init:
  its comparisons with the init tie (an end-to-end run with ``e2e.adapt.publish: better`` says so
  after its adaptation, ``published: start``, with the adapted networks' validation score);
- a run whose best validation is its last step was still improving when it stopped.

Each is followed by the diagnose stage's numbers for the variant's test cache (its own diagnosis,
or its init's when it published its start): the oracle weighting, RANSAC's inlier set and the
network's last pass, i.e. how much of the gap is the network's weighting rather than the solver;
and, for the comparisons the variant lost on the diagnosed domain, whether oracle weights on its own
matches would have won them (then the network's weighting blocks the claim, else the features).
"""
from __future__ import annotations

from typing import Any, Mapping, Sequence

from deepfepe import paths
from deepfepe.io import read_json


def training_metrics_path(params: Mapping[str, Any], variant: str, seed: int | str) -> str:
    """The training summary (``metrics.json``) of a DeepF variant's run ``seed``: pe_train's, or e2e_train's."""
    kind = "e2e_metrics" if paths.is_end_to_end(params, variant) else "pe_metrics"
    return str(paths.path(params, kind, variant=variant, seed=str(seed)))


def load_training(params: Mapping[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """{variant: [training summary of each run seed]} of every DeepF variant."""
    return {v: [read_json(training_metrics_path(params, v, s)) for s in paths.variant_seeds(params, v)]
            for v, d in params["variants"].items() if d["pose"] == "deepf"}


def _failing_firsts(verdicts: Sequence[Mapping[str, Any]]) -> dict[str, list[Mapping[str, Any]]]:
    """{variant: [its comparisons that it loses or ties]} over the claims that do not hold, in order."""
    out: dict[str, list[Mapping[str, Any]]] = {}
    for c in verdicts:
        if c["verdict"] in ("holds", "holds, not resolved", "not tested"):
            continue
        for r in c["comparisons"]:
            if not r["a_better"]:
                out.setdefault(r["a"], []).append(r)
    return out


def _diagnosis_line(res: Mapping[str, Any], whose: str) -> str:
    rows = {r["weights"].split(" ")[0]: r for r in res["rows"]}
    last = res["rows"][-1]
    o, ra = rows["oracle"], rows["ransac_inliers"]
    return (f"  The diagnose stage on {whose} test cache ({res['n_pairs']} pairs): the same solver reaches "
            f"{o['rot_median']:.3f} / {o['trans_median']:.2f} deg with oracle weights (matches within {res['oracle_px']:g} px) "
            f"and {ra['rot_median']:.3f} / {ra['trans_median']:.2f} with RANSAC's inlier set; the network's last pass "
            f"{last['rot_median']:.3f} / {last['trans_median']:.2f}, with {100 * (1 - last['inlier_mass']):.0f} % of its weight "
            f"on matches beyond {res['oracle_px']:g} px (the oracle's: 0 %). That weighting is what training has not closed.")


def _ceiling(res: Mapping[str, Any], comps: Sequence[Mapping[str, Any]]) -> str:
    """Whether the oracle weighting of a diagnosis would win the median comparisons its variant lost
    on the diagnosed domain: if so, the network's weighting blocks them, else the features' ceiling."""
    oracle = next(r for r in res["rows"] if r["weights"].startswith("oracle"))
    lost = [r for r in comps if r["domain"] == res["domain"] and r["metric"] in ("rot_median", "trans_median")]
    if not lost:
        return ""
    wins = [r for r in lost if oracle[r["metric"]] < r["b_value"]]
    def fmt(rs: Sequence[Mapping[str, Any]]) -> str:  # "Si-Ran (rot median 0.115, trans median 1.174), ..."
        by: dict[str, list[str]] = {}
        for r in rs:
            by.setdefault(r["b"], []).append(f"{r['metric'].replace('_', ' ')} {r['b_value']:.3f}")
        return ", ".join(f"{b} ({', '.join(ms)})" for b, ms in by.items())
    if len(wins) == len(lost):
        return (f" With oracle weights these matches would beat {fmt(lost)}: what blocks it is the network's weighting, "
                "not the features.")
    if not wins:
        return (f" Even oracle weights on these matches do not beat {fmt(lost)}: what blocks it is the features' ceiling, "
                "not only the network's weighting.")
    rest = [r for r in lost if r not in wins]
    return (f" Oracle weights on these matches would beat {fmt(wins)} but not {fmt(rest)}: the features' ceiling blocks "
            "the latter, the network's weighting the former.")


def markdown(params: Mapping[str, Any], verdicts: Sequence[Mapping[str, Any]], training: Mapping[str, Sequence[Mapping[str, Any]]],
             diagnostics: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """Summary lines (empty when every claim holds or no trained variant is first in a failing comparison)."""
    lines: list[str] = []
    for v, comps in _failing_firsts(verdicts).items():
        runs = training.get(v)
        if not runs:
            continue
        seeds = paths.variant_seeds(params, v)
        init = params["variants"][v]["init"]
        start = [s for s, r in zip(seeds, runs) if int(r.get("published_step", r["best_step"])) == 0]
        last = [s for s, r in zip(seeds, runs) if int(r["best_step"]) == int(r["steps"]) and int(r["steps"]) > 0]
        lost: dict[str, set[tuple[str, str]]] = {}
        for r in comps:
            lost.setdefault(r["b"], set()).add((r["metric"].replace("_", " "), r["domain"]))
        against = "; ".join(f"{b} ({', '.join(f'{m} on {d}' for m, d in sorted(ms))})" for b, ms in lost.items())
        text = f"- **{v}** does not beat {against}."
        if init != "none" and start:
            b = runs[seeds.index(start[0])]["best"]
            which = "every seed" if len(start) == len(seeds) else f"seed(s) {', '.join(map(str, start))} of {len(seeds)}"
            r0 = runs[seeds.index(start[0])]
            ad = r0.get("adapt") if r0.get("published") == "start" else None
            what = (f"neither its {int(r0['steps'])} image steps nor its {int(ad['steps'])} adapted DeepF steps after them "
                    f"(validation score {float(ad['published']['score']):.3f})" if ad and ad.get("published")
                    else f"none of its {int(runs[0]['steps'])} fine-tuning steps")
            text += (f" It published its start at {which}: {what} validated better "
                     f"than the `{init}` weights it starts from (validation score {b['score']:.3f}; rotation / translation medians "
                     f"{b['rot_median']:.3f} / {b['trans_median']:.2f} deg on the validation pairs), so it is scored as `{init}`"
                     + (" and ties with it." if any(r["b"] == init for r in comps) else "."))
        elif last:
            r0 = runs[seeds.index(last[0])]
            ad = r0.get("adapt") if r0.get("published") == "adapted" else None
            if ad:  # the image steps, then DeepF adapted on their features: both phases' best steps
                still = int(ad["best_step"]) == int(ad["steps"])
                text += (f" Its {int(r0['steps'])} image steps validated best at their last at seed(s) {', '.join(map(str, last))}, "
                         f"and its {int(ad['steps'])} adapted DeepF steps after them at step {int(ad['best_step'])}"
                         + (": it was still improving when training stopped." if still else "."))
            else:
                text += (f" Its best validation is its last step ({int(r0['steps'])}) at seed(s) "
                         f"{', '.join(map(str, last))}: it was still improving when training stopped.")
        else:
            best = ", ".join(f"{int(r['best_step'])}" for r in runs)
            text += f" Its best validation step (of {int(runs[0]['steps'])}): {best}."
            if all(int(r.get("published_step", r["best_step"])) == int(r["steps"]) for r in runs):
                text += (" It publishes its last step (`e2e.adapt.publish` where DeepF is adapted, `e2e.train` otherwise)."
                         if params["variants"][v]["end_to_end"] else " It publishes its last step (`pe.train.publish`).")
        lines.append(text)
        # Its own diagnosis, or its init's when every seed published the init (the same matches and network).
        res, whose = diagnostics.get(v), "its"
        if res is None and start and len(start) == len(seeds) and init in diagnostics:
            res, whose = diagnostics[init], f"`{init}`'s (which it equals)"
        if res is not None:
            lines.append(_diagnosis_line(res, whose) + _ceiling(res, comps))
    if not lines:
        return []
    return ["## What blocks the claims that do not hold", "",
            "For each trained variant that a comparison of a claim above puts first and that does not win it: what its "
            "training stage recorded and, where it is diagnosed, what the diagnose stage measured.", "", *lines, ""]
