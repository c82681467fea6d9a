"""The `tables` stage: the paper's Tables II-VII as LaTeX, built only from metrics files.

Table layouts follow the paper: II/IV learned-feature models, III/V SIFT-based models (source
and target domain), VI visual odometry per test sequence, VII correspondence quality. Which
variants each table lists is ``report.tables``; rows appear for the variants that are defined
(and evaluated). The best value of each column is bold (highest inlier ratio, lowest error).
"""
from __future__ import annotations

import math
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from deepfepe import paths
from deepfepe.io import read_json

Row = tuple[str, list[float]]  # label, values (means over the run seeds)
Std = list[float | None] | None  # per-value std over the run seeds (None: one seed)


def row_label(params: Mapping[str, Any], variant: str) -> str:
    """Paper-style label: Base(X) for classical baselines, Ours(X) for end-to-end models."""
    v = params["variants"][variant]
    if v["pose"] in ("ransac", "magsac"):
        return f"Base({variant})"
    if v["end_to_end"]:
        return f"Ours({variant})"
    return variant


def _fmt(x: float, digits: int = 3) -> str:
    return "--" if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:.{digits}f}"


def _tex(s: str) -> str:
    return s.replace("_", r"\_").replace("%", r"\%")


def _bold_best(rows: Sequence[Row], better: Sequence[str], digits: int = 3, stds: Sequence[Std] | None = None) -> list[list[str]]:
    r"""Format a table body; ``better[k]`` is 'max' or 'min' for column k (ties all bold, on the means);
    a value with a std (several seeds) prints as mean $\pm$ std."""
    cells = [[_fmt(v, digits) for v in vals] for _, vals in rows]
    for i, sd in enumerate(stds or []):
        for k, e in enumerate(sd or []):
            if e is not None:
                cells[i][k] += rf" $\pm$ {_fmt(e, digits)}"
    if len(rows) < 2:
        return cells
    for k, how in enumerate(better):
        col = [vals[k] for _, vals in rows if vals[k] is not None and not math.isnan(vals[k])]
        if not col:
            continue
        # Compare the printed values so a bold cell never looks equal to a plain one.
        best = max(col) if how == "max" else min(col)
        for i, (_, vals) in enumerate(rows):
            if vals[k] is not None and _fmt(vals[k], digits) == _fmt(best, digits):
                cells[i][k] = rf"\textbf{{{cells[i][k]}}}"
    return cells


def _body(rows: Sequence[Row], better: Sequence[str], ncols: int, empty_note: str, digits: int = 3,
          stds: Sequence[Std] | None = None) -> str:
    if not rows:
        return rf"\multicolumn{{{ncols}}}{{l}}{{\emph{{{empty_note}}}}} \\" + "\n"
    cells = _bold_best(rows, better, digits, stds)
    return "".join(f"{_tex(label)} & " + " & ".join(c) + r" \\ \hline" + "\n" for (label, _), c in zip(rows, cells))


def _domain_words(params: Mapping[str, Any], domain: str) -> str:
    d = params["domains"][domain]
    return f"rendered {domain}" if d["source"] == "render" else f"{domain} (real data from {d['root']})"


def _n_pairs(metrics: Mapping[str, Any], domain: str) -> int | None:
    counts = {m[domain]["n_pairs"] for m in metrics.values() if domain in m}
    return counts.pop() if len(counts) == 1 else None


def _by_steps(variants: Sequence[str], steps_of: Callable[[str], int]) -> dict[int, list[str]]:
    """The variants grouped by their step count, in first-seen order."""
    groups: dict[int, list[str]] = {}
    for v in variants:
        groups.setdefault(steps_of(v), []).append(v)
    return groups


def _steps_list(groups: Mapping[int, Sequence[str]]) -> str:
    """``N steps (a, b), M steps (c)`` for the caption."""
    return ", ".join(f"{n} steps ({', '.join(vs)})" for n, vs in groups.items())


def _adaptation_words(params: Mapping[str, Any], e2e: list[str]) -> str:
    """The caption's words for the end-to-end variants' DeepF adaptation ("" when none adapts)."""
    if int(params["e2e"]["adapt"]["iterations"]) == 0:
        return ""
    groups = _by_steps(e2e, lambda v: paths.adaptation_iterations(params, v))
    steps = f"{next(iter(groups))} steps" if len(groups) == 1 else _steps_list(groups)
    kept = " (kept only where it validated better than the start)" if params["e2e"]["adapt"]["publish"] == "better" else ""
    return f", then DeepF adapted {steps} on that split's matches of the fine-tuned SuperPoint{kept}"


def _training_words(params: Mapping[str, Any], variants: Sequence[str]) -> str:
    parts = []
    var = params["variants"]
    classical = [v for v in variants if var[v]["pose"] in ("ransac", "magsac")]
    if classical:
        parts.append(", ".join(classical) + (" train" if len(classical) > 1 else " trains") + " nothing (classical estimators)")
    frozen = [v for v in variants if var[v]["pose"] == "deepf" and not var[v]["end_to_end"]]
    if frozen:
        t = params["pe"]["train"]
        groups = _by_steps(frozen, lambda v: paths.variant_iterations(params, v))
        if len(groups) == 1:
            words = f"DeepF ({', '.join(frozen)}) trained {next(iter(groups))} steps"
        else:
            words = "DeepF trained " + _steps_list(groups)
        parts.append(f"{words} of batch {t['batch_size']} on the {params['pe']['domain']} train split, "
                     f"checkpoint chosen on its val split")
    e2e = [v for v in variants if var[v]["end_to_end"]]
    if e2e:
        t = params["e2e"]["train"]
        parts.append(f"{', '.join(e2e)} fine-tuned end to end {t['iterations']} steps of {t['batch_size']} image pairs from their "
                     f"init variant on the {params['pe']['domain']} train split"
                     + _adaptation_words(params, e2e))
    if any(var[v]["features"] == "superpoint" for v in variants):
        ha = params["fe"]["adaptation"]
        parts.append(f"SuperPoint trained on homography-adaptation labels of the {ha['domain']} {' and '.join(ha['splits'])} frames")
    return "; ".join(parts) + "." if parts else ""


def trained_on(params: Mapping[str, Any]) -> str:
    """The domain(s) the learned models trained on, for a table's 'models' heading: pe.domain, and
    fe.adaptation.domain where SuperPoint's differs."""
    pe, fe = params["pe"]["domain"], params["fe"]["adaptation"]["domain"]
    return pe if pe == fe else f"{pe} / {fe}"


def _caption(params: Mapping[str, Any], title: str, domain: str, variants: Sequence[str], n_pairs: int | None, extra: str = "") -> str:
    seeds = ", ".join(map(str, params["seeds"]))
    pairs = f"{n_pairs} test pairs" if n_pairs is not None else "test pairs"
    spread = (r" Trained variants: mean $\pm$ std over their runs with these seeds; the others do not depend on the seed."
              if len(params["seeds"]) > 1 else "")
    text = (rf"\textbf{{{title}}} Data: {_domain_words(params, domain)}, {pairs}; profile \texttt{{{params['profile']}}}; "
            rf"seed(s) {seeds}.{spread} {_training_words(params, variants)} {extra}")
    return _tex(text).strip()


POSE_HEADER = r"""    \begin{{tabular}}{{lllllll}}
        \toprule
        \multirow{{2}}{{*}}{{{models}}} & \multicolumn{{6}}{{c}}{{{dataset} - error (deg.): inlier ratio$\uparrow$, mean$\downarrow$, median$\downarrow$}} \\
        \cmidrule(r){{2-7}}
        {{}} & \multicolumn{{3}}{{c}}{{Rotation (deg.)}} & \multicolumn{{3}}{{c}}{{Translation (deg.)}} \\
        {{}} & {rt}$\uparrow$ & Mean.$\downarrow$ & Med.$\downarrow$ & {tt}$\uparrow$ & Mean.$\downarrow$ & Med.$\downarrow$ \\
        \midrule
"""


def pose_table(params: Mapping[str, Any], metrics: Mapping[str, Mapping[str, Any]], table: str, domain: str, title: str, label: str) -> str:
    """Tables II-V: one row per listed variant evaluated on ``domain``."""
    ev = params["evaluation"]
    rt, tt = f"{ev['rotation_threshold_deg']:g}", f"{ev['translation_threshold_deg']:g}"
    names = [v for v in params["report"]["tables"][table] if v in params["variants"] and domain in metrics.get(v, {})]
    rows: list[Row] = []
    stds: list[Std] = []
    keys = [f"rot_inlier_{rt}", "rot_mean", "rot_median", f"trans_inlier_{tt}", "trans_mean", "trans_median"]
    for v in names:
        m = metrics[v][domain]
        rows.append((row_label(params, v), [m["headline"][k] for k in keys]))
        stds.append([m["std"]["headline"][k] for k in keys] if "std" in m else None)
    better = ["max", "min", "min", "max", "min", "min"]
    out = [r"\begin{table}[ht]", r"    \scriptsize", r"    \centering",
           POSE_HEADER.format(models=_tex(f"{trained_on(params)} models"), dataset=_tex(domain), rt=rt, tt=tt).rstrip("\n")]
    out.append(_body(rows, better, 7, "no variant of this table is defined in params.yaml yet", stds=stds).rstrip("\n"))
    out += [r"        \bottomrule", r"    \end{tabular}",
            rf"\caption{{\label{{{label}}} {_caption(params, title, domain, names, _n_pairs({v: metrics[v] for v in names}, domain))}}}",
            r"\end{table}"]
    return "\n".join(out) + "\n"


def vo_table(params: Mapping[str, Any], vo: Mapping[str, Mapping[str, Any]]) -> str:
    """Table VI: t_err (%) and r_err (deg/100 m) per test sequence of the VO domain."""
    dom = params["evaluation"]["vo"]["domain"]
    seqs = list(params["domains"][dom]["splits"]["test"])
    names = [v for v in params["report"]["tables"]["vo"] if v in params["variants"] and v in vo]
    rows: list[Row] = []
    stds: list[Std] = []
    for v in names:
        vals: list[float] = []
        sd: list[float | None] = []
        for s in seqs:
            vals += [vo[v][s]["t_err_percent"], vo[v][s]["r_err_deg_per_100m"]]
            e = vo[v].get("std", {}).get(s)
            sd += [e["t_err_percent"], e["r_err_deg_per_100m"]] if e else [None, None]
        rows.append((row_label(params, v), vals))
        stds.append(sd)
    n = 1 + 2 * len(seqs)
    head_seq = " & ".join(rf"\multicolumn{{2}}{{c}}{{Seq. {_tex(s)}}}" for s in seqs)
    head_cols = " & ".join([r"$t_{err}(\%)$ & $r_{err}(^\circ / 100m)$"] * len(seqs))
    lengths = ", ".join(f"{x:g}" for x in params["evaluation"]["vo"]["lengths_m"])
    path_len = ""
    if names:
        path_len = "Ground-truth path lengths: " + ", ".join(f"{s}: {vo[names[0]][s]['path_length_m']:.0f} m" for s in seqs) + "."
    extra = (f"Unit-norm translation per step, Sim(3) Umeyama alignment, KITTI metric over segments of {lengths} m "
             f"starting every {params['evaluation']['vo']['step_frames']} frames. {path_len}")
    out = [r"\begin{table}[h]", r"    \scriptsize", r"    \centering", rf"    \begin{{tabular}}{{{'l' * n}}}", r"        \toprule",
           rf"        \multirow{{2}}{{*}}{{Methods}} & {head_seq} \\", rf"        {{}} & {head_cols} \\", r"        \midrule",
           _body(rows, ["min"] * (n - 1), n, "no variant of this table is defined in params.yaml yet", stds=stds).rstrip("\n"),
           r"        \bottomrule", r"    \end{tabular}",
           rf"\caption{{\label{{tab:exp_kitti_metric}} {_caption(params, 'Visual odometry.', dom, names, None, extra)}}}",
           r"\end{table}"]
    return "\n".join(out) + "\n"


def correspondence_table(params: Mapping[str, Any], corr: Mapping[str, Mapping[str, Any]]) -> str:
    """Table VII: epipolar-distance inlier ratios and match counts on the source domain."""
    dom = params["report"]["source_domain"]
    ths = [f"{t:g}" for t in params["evaluation"]["epipolar_thresholds_px"]]
    src = lambda v: paths.correspondence_source(params, v)
    names = [v for v in params["report"]["tables"]["correspondences"] if v in params["variants"] and src(v) in corr]
    rows: list[Row] = []
    stds: list[Std] = []
    for v in names:
        c = corr[src(v)]
        rows.append((v, [c["inlier_ratio"][t] for t in ths] + [c["matches_mean"], c["matches_median"]]))
        e = c.get("std")
        stds.append([e["inlier_ratio"][t] for t in ths] + [e["matches_mean"], e["matches_median"]] if e else None)
    n = 3 + len(ths)
    extra = ("Fraction of matches whose symmetric epipolar distance (sum of both directions, pixels) to the ground-truth "
             "fundamental matrix is below each threshold, averaged over pairs; mean and median number of matches per pair.")
    n_pairs = {int(c["n_pairs"]) for c in corr.values()}
    out = [r"\begin{table}[h]", r"    \scriptsize", r"    \centering", rf"    \begin{{tabular}}{{{'l' * n}}}", r"        \toprule",
           rf"        \multirow{{2}}{{*}}{{}} & \multicolumn{{{n - 1}}}{{c}}{{{_tex(dom)} - epipolar distance (pixels), number of matches: mean / med.}} \\",
           rf"        {_tex(dom)} models & " + " & ".join(ths) + r" & Mean & Med. \\", r"        \midrule",
           _body(rows, ["max"] * len(ths) + ["max", "max"], n, "no variant of this table is defined in params.yaml yet", stds=stds).rstrip("\n"),
           r"        \bottomrule", r"    \end{tabular}",
           rf"\caption{{\label{{tab:exp_sp_epiDist}} {_caption(params, 'Correspondence quality.', dom, names, n_pairs.pop() if len(n_pairs) == 1 else None, extra)}}}",
           r"\end{table}"]
    return "\n".join(out) + "\n"


def collect(params: Mapping[str, Any]) -> tuple[dict, dict, dict]:
    """Read every evaluated variant's metrics: pose {variant: {domain: m}}, vo {variant: {seq: m}}, corr {source: m}
    (source: the features, or the variant itself when end to end; :func:`deepfepe.paths.correspondence_source`)."""
    pose: dict[str, dict[str, Any]] = {}
    vo: dict[str, dict[str, Any]] = {}
    corr: dict[str, Any] = {}
    listed = set().union(*map(set, params["report"]["tables"].values()))
    for v in params["variants"]:
        if v not in listed:
            continue
        seeds = paths.variant_seeds(params, v)
        pose[v] = {d: over_seeds([read_json(paths.path(params, "metrics", variant=v, domain=d, seed=str(s))) for s in seeds])
                   for d in params["evaluation"]["domains"]}
        if v in params["report"]["tables"]["vo"]:
            vo[v] = over_seeds([read_json(paths.path(params, "vo", variant=v, seed=str(s))) for s in seeds])
        if v in params["report"]["tables"]["correspondences"]:
            files = paths.correspondence_files(params, v, params["report"]["source_domain"])
            corr[paths.correspondence_source(params, v)] = over_seeds([read_json(f) for f in files])
    return pose, vo, corr


def over_seeds(runs: Sequence[Mapping[str, Any]]) -> dict[str, Any]:
    """One metrics tree from the runs of several seeds: every number is the mean over the runs, and
    with two runs or more a ``std`` tree (sample std, same keys, numbers only) sits beside, and
    ``n_seeds``. Non-numeric leaves are taken from the first run. One run is returned unchanged."""
    if len(runs) == 1:
        return dict(runs[0])

    def mean(nodes: Sequence[Any]) -> Any:
        if isinstance(nodes[0], Mapping):
            return {k: mean([n[k] for n in nodes]) for k in nodes[0]}
        if isinstance(nodes[0], (int, float)) and not isinstance(nodes[0], bool):
            m = float(np.mean(nodes))
            return int(m) if all(isinstance(n, int) for n in nodes) and m == int(m) else m
        return nodes[0]

    def std(nodes: Sequence[Any]) -> Any:
        if isinstance(nodes[0], Mapping):
            out = {k: std([n[k] for n in nodes]) for k in nodes[0]}
            return {k: v for k, v in out.items() if v is not None}
        if isinstance(nodes[0], (int, float)) and not isinstance(nodes[0], bool):
            return float(np.std(nodes, ddof=1))
        return None

    return {**mean(runs), "std": std(runs), "n_seeds": len(runs)}


def headline_metrics(params: Mapping[str, Any], pose: Mapping, vo: Mapping, corr: Mapping) -> dict[str, Any]:
    """reports/metrics.json: headline numbers per variant and domain (for `dvc metrics show`)."""
    out: dict[str, Any] = {}
    for v, doms in pose.items():
        out[v] = {d: dict(m["headline"], n_pairs=m["n_pairs"], n_failed=m["n_failed"]) for d, m in doms.items()}
        for d, m in doms.items():
            if "std" in m:
                out[v][d].update(std=m["std"]["headline"], n_seeds=m["n_seeds"])
        if v in vo:
            out[v]["vo"] = {s: {"t_err_percent": m["t_err_percent"], "r_err_deg_per_100m": m["r_err_deg_per_100m"]}
                            for s, m in vo[v].items() if s not in ("std", "n_seeds")}
    out["correspondences"] = {f: {"inlier_ratio": m["inlier_ratio"], "matches_mean": m["matches_mean"]} for f, m in corr.items()}
    return out


def render_tables(params: Mapping[str, Any], pose: Mapping, vo: Mapping, corr: Mapping) -> str:
    """The whole reports/tables.tex document body (Tables II-VII)."""
    src, tgt = params["report"]["source_domain"], params["report"]["target_domain"]
    parts = [
        "% Generated by `deepfepe tables` from the pipeline's metrics files; do not edit.\n"
        "\\documentclass{article}\n\\usepackage{booktabs}\n\\usepackage{multirow}\n\\begin{document}\n",
        pose_table(params, pose, "learned", src, "Pose estimation, learned-feature models, source domain.", "tab:exp_ablation_kitti-kit-ours"),
        pose_table(params, pose, "sift", src, "Pose estimation, SIFT-based models, source domain.", "tab:exp_ablation_kitti-kit-base"),
        pose_table(params, pose, "learned", tgt, "Pose estimation, learned-feature models, target domain (cross-dataset).", "tab:exp_ablation_kitti-apo-ours"),
        pose_table(params, pose, "sift", tgt, "Pose estimation, SIFT-based models, target domain (cross-dataset).", "tab:exp_ablation_kitti-apo-base"),
        vo_table(params, vo),
        correspondence_table(params, corr),
        "\\end{document}\n",
    ]
    return "\n".join(parts)
