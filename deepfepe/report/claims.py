"""What the numbers say against the paper's claims: a paired bootstrap of DeepFEPE against every
other row (reports/bootstrap.tex) and reports/summary.md, both written from the pipeline's files.

Paired bootstrap: the test pairs are resampled with replacement (the same draw for both
variants, so pair difficulty cancels) and the headline metric recomputed on each resample; the 95 %
interval of the difference is the 2.5 / 97.5 percentiles over ``n_resamples`` draws (seeded).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import pandas as pd

from deepfepe import paths
from deepfepe.report.tables import _tex

OURS = "Sp-Df-fp-end"

# Headline metrics of Tables II-V: (key, column of pairs.csv, statistic, higher is better).
HEADLINE = (("rot_inlier", "rot_err_deg", "inlier_rot", True), ("rot_median", "rot_err_deg", "median", False),
            ("trans_inlier", "trans_err_deg", "inlier_trans", True), ("trans_median", "trans_err_deg", "median", False))


def _stat(err: np.ndarray, kind: str, ev: Mapping[str, Any]) -> np.ndarray:
    """Statistic over the last axis of errors (..., P)."""
    if kind == "median":
        return np.median(err, axis=-1)
    thr = float(ev["rotation_threshold_deg"] if kind == "inlier_rot" else ev["translation_threshold_deg"])
    return np.mean(err < thr, axis=-1)


Runs = pd.DataFrame | Sequence[pd.DataFrame]
KEY = ["seq", "frame1", "frame2"]


def _aligned(runs: Runs, order: pd.DataFrame, col: str) -> np.ndarray:
    """(S, P) errors ``col`` of each run (seed), rows in the pair order of ``order``."""
    runs = [runs] if isinstance(runs, pd.DataFrame) else list(runs)
    out = []
    for r in runs:
        m = order[KEY].merge(r[KEY + [col]], on=KEY, how="left", validate="one_to_one")
        if len(r) != len(order) or m[col].isna().any():
            raise ValueError(f"paired bootstrap: the variants were evaluated on different pairs ({len(order)} and {len(r)} pairs)")
        out.append(m[col].to_numpy(float))
    return np.stack(out)


def paired_bootstrap(a: Runs, b: Runs, ev: Mapping[str, Any], n_resamples: int = 1000,
                     seed: int = 0) -> dict[str, dict[str, float]]:
    """Difference a - b of each headline metric on the same test pairs, with a 95 % paired-bootstrap interval.

    Args:
        a, b: the evaluate stage's pairs.csv of two variants on one domain (same pairs, any order),
            or one per run seed: a variant's metric is then the mean over its runs, and every
            resample draws the same pairs for every run of both variants.
    Returns:
        {metric: {"diff", "low", "high"}}.
    Raises:
        ValueError: when the files do not hold the same pairs.
    """
    order = a if isinstance(a, pd.DataFrame) else a[0]
    n = len(order)
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, n, size=(n_resamples, n))
    out = {}
    for name, col, kind, _ in HEADLINE:
        ea, eb = _aligned(a, order, col), _aligned(b, order, col)  # (Sa, P), (Sb, P)
        diff = float(_stat(ea, kind, ev).mean() - _stat(eb, kind, ev).mean())
        boot = _stat(ea[:, idx], kind, ev).mean(0) - _stat(eb[:, idx], kind, ev).mean(0)  # (B,)
        lo, hi = np.percentile(boot, [2.5, 97.5])
        out[name] = {"diff": diff, "low": float(lo), "high": float(hi)}
    return out


def load_pairs(params: Mapping[str, Any], variants: Sequence[str], domain: str) -> dict[str, list[pd.DataFrame]]:
    """pairs.csv of each run (seed) of each variant on ``domain``."""
    read = lambda v, s: pd.read_csv(paths.path(params, "pairs", variant=v, domain=domain, seed=str(s)), dtype={"seq": str})
    return {v: [read(v, s) for s in paths.variant_seeds(params, v)] for v in variants}


def bootstrap_all(params: Mapping[str, Any], all_pairs: Mapping[str, Mapping[str, Runs]]) -> dict[str, dict[str, Any]]:
    """{domain: {other variant: paired_bootstrap(OURS, other)}} on both report domains (empty without
    OURS), with ``report.bootstrap`` resamples and seed; ``all_pairs`` as :func:`claim_pairs`."""
    variants = list(params["variants"])
    if OURS not in variants:
        return {}
    out: dict[str, dict[str, Any]] = {}
    for d in (params["report"]["source_domain"], params["report"]["target_domain"]):
        pairs = all_pairs[d]
        b = params["report"]["bootstrap"]
        out[d] = {v: paired_bootstrap(pairs[OURS], pairs[v], params["evaluation"], int(b["resamples"]), int(b["seed"]))
                  for v in variants if v != OURS}
    return out


def _ci(c: Mapping[str, float], digits: int = 3) -> str:
    return f"{c['diff']:+.{digits}f} [{c['low']:+.{digits}f}, {c['high']:+.{digits}f}]"


def bootstrap_table(params: Mapping[str, Any], boot: Mapping[str, Mapping[str, Any]], n_pairs: Mapping[str, int]) -> str:
    """A standalone LaTeX document: per domain, OURS minus each other variant with 95 % intervals
    (``n_pairs``: test pairs per domain, for the captions)."""
    ev = params["evaluation"]
    rt, tt = ev["rotation_threshold_deg"], ev["translation_threshold_deg"]
    lines = ["% Generated by `deepfepe summary` from the per-pair files; do not edit.",
             "\\documentclass{article}\n\\usepackage{booktabs}\n\\begin{document}"]
    for d, rows in boot.items():
        lines += [r"\begin{table}[h]", r"    \scriptsize", r"    \centering", r"    \begin{tabular}{lllll}", r"        \toprule",
                  rf"        {_tex(OURS)} minus & rot. $<{rt:g}^\circ$ & rot. median & trans. $<{tt:g}^\circ$ & trans. median \\",
                  r"        \midrule"]
        for v, c in rows.items():
            lines.append(f"        {_tex(v)} & " + " & ".join(_ci(c[k]) for k, *_ in HEADLINE) + r" \\")
        n = n_pairs[d]
        lines += [r"        \bottomrule", r"    \end{tabular}",
                  rf"\caption{{\textbf{{Paired bootstrap, {_tex(d)}.}} Difference of each headline metric between {_tex(OURS)} and the row's "
                  rf"variant on the same {n} test pairs, with the 95\% interval of {params['report']['bootstrap']['resamples']} paired resamples; inlier ratios: higher is "
                  rf"better, medians (deg.): lower is better. Profile \texttt{{{_tex(params['profile'])}}}, seed(s) "
                  rf"{', '.join(map(str, params['seeds']))}.}}", r"\end{table}"]
    lines.append(r"\end{document}")
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- claims


@dataclass(frozen=True)
class Comparison:
    """``a`` should beat ``b`` on ``metric`` ('rot_median', 'trans_median', ...) on ``domain`` ('source' / 'target')."""

    a: str
    b: str
    metric: str
    domain: str


# The claims the paper's tables support, as comparisons of headline metrics; the last is its headline
# (Table II: DeepFEPE 0.048 / 0.504 deg against SIFT + RANSAC's 0.056 / 0.639 on KITTI).
CLAIMS: tuple[tuple[str, tuple[Comparison, ...]], ...] = (
    ("DeepF beats RANSAC on the same features.",
     (Comparison("Si-Df-fp", "Si-Ran", "rot_median", "source"), Comparison("Si-Df-fp", "Si-Ran", "trans_median", "source"),
      Comparison("Sp-Df-f", "Sp-Ran", "rot_median", "source"), Comparison("Sp-Df-f", "Sp-Ran", "trans_median", "source"))),
    ("End-to-end training beats frozen features by a wide margin.",
     (Comparison("Sp-Df-fp-end", "Sp-Df-f", "rot_median", "source"), Comparison("Sp-Df-fp-end", "Sp-Df-f", "trans_median", "source"),
      Comparison("Sp-Df-f-end", "Sp-Df-f", "trans_median", "source"), Comparison("Sp-Df-p-end", "Sp-Df-p", "trans_median", "source"),
      # The frozen-feature control of the same loss schedule: what the image steps add.
      Comparison("Sp-Df-fp-end", "Sp-Df-fp", "trans_median", "source"))),
    ("The pose-loss helps translation.",
     (Comparison("Si-Df-fp", "Si-Df-f", "trans_median", "source"), Comparison("Si-Df-p", "Si-Df-f", "trans_median", "source"),
      Comparison("Sp-Df-p", "Sp-Df-f", "trans_median", "source"), Comparison("Sp-Df-fp", "Sp-Df-f", "trans_median", "source"))),
    ("The end-to-end model generalises better across datasets than the frozen ones.",
     (Comparison("Sp-Df-fp-end", "Sp-Df-f", "rot_median", "target"), Comparison("Sp-Df-fp-end", "Sp-Df-f", "trans_median", "target"),
      Comparison("Sp-Df-fp-end", "Sp-Df-p", "trans_median", "target"))),
    ("SIFT + RANSAC stays strongest cross-dataset.",
     tuple(Comparison("Si-Ran", v, m, "target") for v in ("Si-Df-fp", "Sp-Df-fp-end", "Sp-Ran") for m in ("rot_median", "trans_median"))),
    ("End-to-end DeepFEPE beats SIFT + RANSAC on the source domain (the paper's headline).",
     (Comparison(OURS, "Si-Ran", "rot_median", "source"), Comparison(OURS, "Si-Ran", "trans_median", "source"))),
)

_LOWER_BETTER = {"rot_median", "trans_median", "rot_mean", "trans_mean"}


def _headline(metrics: Mapping[str, Any], ev: Mapping[str, Any], metric: str) -> float:
    h = metrics["headline"]
    name = {"rot_inlier": f"rot_inlier_{ev['rotation_threshold_deg']:g}", "trans_inlier": f"trans_inlier_{ev['translation_threshold_deg']:g}"}
    return float(h[name.get(metric, metric)])


def claim_verdicts(params: Mapping[str, Any], pose: Mapping[str, Mapping[str, Any]],
                   pairs: Mapping[str, Mapping[str, Runs]] | None = None) -> list[dict[str, Any]]:
    """Each claim with its comparisons and a verdict.

    A comparison has both values, whether ``a`` is better, and (given the per-pair files ``pairs``
    {domain: {variant: pairs.csv}}) the 95 % paired-bootstrap interval of the difference and
    whether it excludes 0 (``resolved``). Verdict: 'holds' (a better in every comparison, each
    resolved), 'holds, not resolved' (a better everywhere, some difference within the noise),
    'does not hold' (a better nowhere), 'partly' (otherwise), 'not tested' (a variant is missing).
    """
    dom = {"source": params["report"]["source_domain"], "target": params["report"]["target_domain"]}
    ev, b = params["evaluation"], params["report"]["bootstrap"]
    out = []
    for text, comps in CLAIMS:
        rows = []
        for c in comps:
            if c.a not in pose or c.b not in pose:
                continue
            d = dom[c.domain]
            va, vb = _headline(pose[c.a][d], ev, c.metric), _headline(pose[c.b][d], ev, c.metric)
            better = va < vb if c.metric in _LOWER_BETTER else va > vb
            row = {"a": c.a, "b": c.b, "metric": c.metric, "domain": d, "a_value": va, "b_value": vb, "a_better": better}
            if pairs is not None:
                ci = paired_bootstrap(pairs[d][c.a], pairs[d][c.b], ev, int(b["resamples"]), int(b["seed"]))[c.metric]
                row.update(low=ci["low"], high=ci["high"], resolved=bool(ci["low"] > 0 or ci["high"] < 0))
            rows.append(row)
        if len(rows) < len(comps):
            verdict = "not tested"
        else:
            wins = sum(r["a_better"] for r in rows)
            verdict = "does not hold" if wins == 0 else "partly" if wins < len(rows) else \
                "holds" if all(r.get("resolved", True) for r in rows) else "holds, not resolved"
        out.append({"claim": text, "verdict": verdict, "comparisons": rows})
    return out


def claim_pairs(params: Mapping[str, Any]) -> dict[str, dict[str, list[pd.DataFrame]]]:
    """{domain: {variant: [pairs.csv of each run seed]}} of every defined variant on the two report domains."""
    doms = {params["report"]["source_domain"], params["report"]["target_domain"]}
    return {d: load_pairs(params, list(params["variants"]), d) for d in doms}


def summary_markdown(params: Mapping[str, Any], pose: Mapping[str, Mapping[str, Any]], boot: Mapping[str, Mapping[str, Any]],
                     pairs: Mapping[str, Mapping[str, Runs]] | None = None,
                     diagnostics: Mapping[str, Mapping[str, Any]] | None = None,
                     training: Mapping[str, Sequence[Mapping[str, Any]]] | None = None) -> str:
    """reports/summary.md: the verdict on each claim with the numbers behind it, given ``training``
    (:func:`deepfepe.report.blockers.load_training`) what blocks the claims that do not hold,
    DeepFEPE's bootstrap intervals and, given ``diagnostics`` (:func:`load_diagnostics`), what each
    DeepF learned."""
    src, tgt = params["report"]["source_domain"], params["report"]["target_domain"]
    lines = ["# What the numbers say against the paper's claims", "",
             f"Generated by `deepfepe summary` from the pipeline's metrics (profile `{params['profile']}`, seed(s) "
             f"{', '.join(map(str, params['seeds']))}; source domain `{src}`, target domain `{tgt}`). "
             "Errors are medians in degrees over the test pairs; a comparison counts for the claim when the first variant "
             "has the lower median, and it is resolved when the 95 % paired-bootstrap interval of the difference "
             "(first minus second, over the same test pairs) excludes 0. Do not edit: rerun the pipeline.", ""]
    verdicts = claim_verdicts(params, pose, pairs)
    for c in verdicts:
        lines += [f"## {c['claim']} — **{c['verdict']}**", ""]
        if not c["comparisons"]:
            lines += ["The variants this claim compares are not all defined in params.yaml.", ""]
            continue
        lines += ["| comparison | domain | metric | first | second | first better | 95 % interval of the difference |",
                  "|---|---|---|---|---|---|---|"]
        for r in c["comparisons"]:
            ci = f"[{r['low']:+.3f}, {r['high']:+.3f}]" + (" resolved" if r["resolved"] else "") if "low" in r else "-"
            lines.append(f"| {r['a']} vs {r['b']} | {r['domain']} | {r['metric']} | {r['a_value']:.3f} | {r['b_value']:.3f} | "
                         f"{'yes' if r['a_better'] else 'no'} | {ci} |")
        lines.append("")
    if training is not None:
        from deepfepe.report.blockers import markdown as blockers

        lines += blockers(params, verdicts, training, diagnostics or {})
    if boot:
        lines += [f"## {OURS} against every other variant (paired bootstrap, 95 % interval)", "",
                  f"Difference {OURS} minus the row; an interval that excludes 0 is a difference the test pairs resolve. "
                  "Medians: negative is better for "
                  f"{OURS}; inlier ratios: positive is better.", ""]
        for d, rows in boot.items():
            lines += [f"### {d}", "", "| variant | rot. median | trans. median | rot. inlier | trans. inlier |", "|---|---|---|---|---|"]
            for v, c in rows.items():
                lines.append(f"| {v} | {_ci(c['rot_median'])} | {_ci(c['trans_median'])} | {_ci(c['rot_inlier'])} | {_ci(c['trans_inlier'])} |")
            lines.append("")
    if diagnostics:
        from deepfepe.report.diagnostics import markdown

        lines += markdown(diagnostics, src)
    return "\n".join(lines)
