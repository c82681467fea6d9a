"""The paired bootstrap (against scipy.stats.bootstrap), the claim verdicts, the summary and bootstrap
documents, the benchmarks report and the optional PDF build."""
from __future__ import annotations

import copy
import os
import re

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from deepfepe.report import latex
from deepfepe.report.benchmarks import benchmarks_markdown, job_table, markdown_table, span_s, stage_table
from deepfepe.report.claims import CLAIMS, OURS, bootstrap_table, claim_verdicts, paired_bootstrap, summary_markdown
from deepfepe.report.paper_figures import pick_pairs
from tests.report.test_tables import pose_metrics

EV = {"rotation_threshold_deg": 0.1, "translation_threshold_deg": 2.0}


def _pairs(rot: np.ndarray, trans: np.ndarray, order: np.ndarray | None = None) -> pd.DataFrame:
    n = len(rot)
    df = pd.DataFrame({"seq": ["09"] * n, "frame1": np.arange(n), "frame2": np.arange(n) + 1, "rot_err_deg": rot, "trans_err_deg": trans})
    return df.iloc[order].reset_index(drop=True) if order is not None else df


@pytest.fixture
def errors():
    rng = np.random.default_rng(3)
    rot = rng.gamma(2.0, 0.08, 600)
    trans = rng.gamma(2.0, 1.5, 600)
    return rot, trans


def test_identical_variants_differ_by_exactly_zero(errors):
    a = _pairs(*errors)
    b = _pairs(*errors, order=np.random.default_rng(0).permutation(600))  # same pairs, other row order
    for c in paired_bootstrap(a, b, EV, 500).values():
        assert c == {"diff": 0.0, "low": 0.0, "high": 0.0}


def test_a_constant_shift_moves_every_resampled_median_by_it(errors):
    rot, trans = errors
    c = paired_bootstrap(_pairs(rot + 0.25, trans + 1.0), _pairs(rot, trans), EV, 500)
    assert c["rot_median"]["diff"] == pytest.approx(0.25) and c["rot_median"]["low"] == pytest.approx(0.25)
    assert c["rot_median"]["high"] == pytest.approx(0.25)
    assert c["trans_median"]["diff"] == pytest.approx(1.0)
    assert c["trans_inlier"]["diff"] == pytest.approx(np.mean(trans + 1.0 < 2.0) - np.mean(trans < 2.0))
    assert c["trans_inlier"]["high"] < 0  # fewer pairs under 2 deg, resolved


def test_interval_agrees_with_scipy_paired_percentile_bootstrap(errors):
    rng = np.random.default_rng(5)
    rot, trans = errors
    rot_b = rot * rng.uniform(0.8, 1.3, len(rot))
    ours = paired_bootstrap(_pairs(rot, trans), _pairs(rot_b, trans), EV, 4000, seed=1)["rot_median"]
    ref = stats.bootstrap((rot, rot_b), lambda x, y, axis=-1: np.median(x, axis=axis) - np.median(y, axis=axis), paired=True,
                          vectorized=True, n_resamples=4000, method="percentile", rng=np.random.default_rng(2)).confidence_interval
    width = ref.high - ref.low
    assert ours["low"] == pytest.approx(ref.low, abs=0.1 * width) and ours["high"] == pytest.approx(ref.high, abs=0.1 * width)
    assert ours["low"] < ours["diff"] < ours["high"]


def test_different_pairs_are_refused(errors):
    a = _pairs(*errors)
    with pytest.raises(ValueError, match="different pairs"):
        paired_bootstrap(a, a.iloc[:-5], EV, 100)


# --- claims -----------------------------------------------------------------------------------
def _pose(default_params, better: set[str]) -> dict:
    """Headline metrics where the variants in ``better`` have small errors and the others large."""
    out = {}
    for k, v in enumerate(default_params["variants"]):
        good = v in better
        m = pose_metrics(0.5, 0.2, 0.1 if good else 1.0 + 0.01 * k, 0.5, 2.0, 1.0 if good else 10.0 + 0.01 * k)
        out[v] = {d: m for d in default_params["evaluation"]["domains"]}
    return out


def test_verdicts_follow_the_comparisons(default_params):
    p = default_params
    # Every claim's first variants good, its second variants bad: only where a variant is both does it fail.
    firsts = {c.a for _, comps in CLAIMS for c in comps}
    v = {c["claim"]: c for c in claim_verdicts(p, _pose(p, {"Si-Ran"}))}
    assert v["SIFT + RANSAC stays strongest cross-dataset."]["verdict"] == "holds"
    assert v["DeepF beats RANSAC on the same features."]["verdict"] == "does not hold"
    mixed = _pose(p, {"Sp-Df-fp-end"})  # the other end-to-end variants are bad (and listed after their frozen ones)
    e2e = {c["claim"]: c for c in claim_verdicts(p, mixed)}["End-to-end training beats frozen features by a wide margin."]
    assert e2e["verdict"] == "partly" and [r["a_better"] for r in e2e["comparisons"]] == [True, True, False, False, True]
    tie = {c["claim"]: c for c in claim_verdicts(p, _pose(p, {"Sp-Df-fp-end", "Sp-Df-f"}))}  # equal errors are no win
    assert [r["a_better"] for r in tie["End-to-end training beats frozen features by a wide margin."]["comparisons"]][:2] == [False, False]
    assert firsts  # every claim names its variants
    p2 = copy.deepcopy(p)
    del p2["variants"]["Sp-Df-p-end"]
    pose = _pose(p2, set())
    assert {c["claim"]: c for c in claim_verdicts(p2, pose)}["End-to-end training beats frozen features by a wide margin."]["verdict"] == "not tested"


def test_verdict_needs_resolved_differences(default_params, errors):
    p = default_params
    rot, trans = errors
    base = _pairs(rot, trans)
    tiny = _pairs(rot, trans * 0.999)  # a tiny gain, but on every pair: resolved
    noisy = _pairs(rot, np.random.default_rng(9).permutation(trans) * 0.999)  # the same gain, shuffled over pairs: noise
    pairs = {d: {v: base for v in p["variants"]} for d in ("synth-kitti", "synth-apollo")}
    for d in pairs:
        pairs[d]["Si-Df-p"] = noisy
        pairs[d]["Si-Df-fp"] = tiny
        pairs[d]["Sp-Df-p"] = tiny
        pairs[d]["Sp-Df-fp"] = tiny
    pose = _pose(p, set())
    pose["Si-Df-f"] = {d: pose_metrics(0.5, 0.2, 1.0, 0.5, 2.0, 10.0) for d in pose["Si-Df-f"]}
    for v in ("Si-Df-p", "Si-Df-fp", "Sp-Df-p", "Sp-Df-fp"):
        pose[v] = {d: pose_metrics(0.5, 0.2, 1.0, 0.5, 2.0, 9.0) for d in pose[v]}
    c = {c["claim"]: c for c in claim_verdicts(p, pose, pairs)}["The pose-loss helps translation."]
    assert [r["a_better"] for r in c["comparisons"]] == [True, True, True, True]
    assert [r["resolved"] for r in c["comparisons"]] == [True, False, True, True]
    assert c["verdict"] == "holds, not resolved"


def test_summary_and_bootstrap_documents(default_params, errors):
    p = default_params
    rot, trans = errors
    boot = {"synth-kitti": {"Si-Ran": paired_bootstrap(_pairs(rot, trans), _pairs(rot * 2, trans * 2), EV, 200)}}
    md = summary_markdown(p, _pose(p, {"Si-Ran"}), boot)
    assert md.startswith("# What the numbers say") and len(re.findall(r"^## ", md, re.M)) == len(CLAIMS) + 1
    assert "**holds**" in md and "| Si-Ran |" in md and "Do not edit" in md
    tex = bootstrap_table(p, boot, {"synth-kitti": 600})
    assert tex.count(r"\begin{table}") == 1 and "600 test pairs" in tex and "1000 paired resamples" in tex
    c = boot["synth-kitti"]["Si-Ran"]["rot_median"]
    assert f"{c['diff']:+.3f} [{c['low']:+.3f}, {c['high']:+.3f}]" in tex and r"Sp-Df-fp-end minus" in tex
    assert OURS == "Sp-Df-fp-end"


# --- benchmarks ---------------------------------------------------------------------------
def _tsv(path, s, rss, cpu, end):
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("s\th:m:s\tmax_rss\tmax_vms\tmax_uss\tmax_pss\tio_in\tio_out\tmean_load\tcpu_time\n"
                    f"99\t0:01:39\t1\t1\t1\t1\t0\t0\t0\t1\n{s}\t0:00:00\t{rss}\t1\t1\t1\t0\t0\t50\t{cpu}\n")
    os.utime(path, (end, end))


def test_benchmarks_report_uses_each_jobs_last_run(tmp_path):
    _tsv(tmp_path / "render" / "synth-kitti" / "00.tsv", 10.0, 300.0, 9.0, 1000.0)
    _tsv(tmp_path / "render" / "synth-kitti" / "01.tsv", 12.0, 310.0, 11.0, 1005.0)
    _tsv(tmp_path / "pe_train" / "Si-Df-f.tsv", 100.0, 900.0, 95.0, 1200.0)
    jobs = job_table(tmp_path)
    assert sorted(jobs["job"]) == ["pe_train/Si-Df-f", "render/synth-kitti/00", "render/synth-kitti/01"]
    st = stage_table(jobs)
    assert list(st.index) == ["pe_train", "render"]
    assert st.loc["render", "wall_total_s"] == 22.0 and st.loc["render", "peak_rss_mb"] == 310.0 and st.loc["render", "jobs"] == 2
    assert span_s(jobs) == pytest.approx(1200.0 - 990.0)  # first start: 1000 - 10
    md = benchmarks_markdown({"profile": "default"}, tmp_path)
    assert "Jobs: 3; job time 122 s" in md and "210 s (3.5 min" in md and "900 MB (pe_train/Si-Df-f" in md
    assert "| pe_train | 1 | 100.0 | 100.0 | 95.0 | 900.0 |" in md
    assert "Micro-benchmarks" not in md and "Host:" not in md
    with_host = benchmarks_markdown({"profile": "default"}, tmp_path, host_gflops=71.26)
    assert "- Host: one-thread float32 matrix products at 71.3 GFLOP/s, read after the run" in with_host
    host_line = next(line for line in with_host.splitlines() if line.startswith("- Host:"))
    assert with_host.replace(host_line + "\n", "", 1) == md  # one line more, nothing else
    with_dtype = benchmarks_markdown({"profile": "default", "fe": {"precision": "auto"}}, tmp_path, fe_dtype="bfloat16")
    dtype_line = next(line for line in with_dtype.splitlines() if line.startswith("- SuperPoint's convolutions"))
    assert "run in bfloat16 on this host (`fe.precision: auto`" in dtype_line
    assert with_dtype.replace(dtype_line + "\n", "", 1) == md
    micro = tmp_path / "micro.md"
    micro.write_text("## Micro-benchmarks\n\nSuperPoint inference: 12.0 images/s\n")
    md2 = benchmarks_markdown({"profile": "default"}, tmp_path, micro)
    assert md2.startswith(md.rstrip("\n")) and md2.rstrip().endswith("SuperPoint inference: 12.0 images/s")


def test_markdown_table():
    df = pd.DataFrame({"a": [1.25, 2.0], "b": ["x", "y"]}, index=pd.Index(["r1", "r2"], name="k"))
    assert markdown_table(df) == "| k | a | b |\n|---|---|---|\n| r1 | 1.2 | x |\n| r2 | 2.0 | y |"


def test_benchmarks_report_without_files_names_the_folder(tmp_path):
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        benchmarks_markdown({"profile": "default"}, tmp_path)


# --- pdf --------------------------------------------------------------------------------------
def test_pdf_is_skipped_with_a_message_without_latex(tmp_path, monkeypatch):
    monkeypatch.setattr(latex.shutil, "which", lambda name: None)
    (tmp_path / "t.tex").write_text("\\documentclass{article}\\begin{document}x\\end{document}\n")
    msg = latex.build_pdf(tmp_path / "t.tex", tmp_path / "t.pdf")
    assert "no LaTeX engine" in msg and not (tmp_path / "t.pdf").exists()


@pytest.mark.skipif(latex.latex_engine() is None, reason="no LaTeX engine installed")
def test_pdf_is_built_with_latex(tmp_path):
    (tmp_path / "t.tex").write_text("\\documentclass{article}\\begin{document}x\\end{document}\n")
    assert "wrote" in latex.build_pdf(tmp_path / "t.tex", tmp_path / "t.pdf")
    assert (tmp_path / "t.pdf").read_bytes()[:4] == b"%PDF"


# --- figure pair choice -----------------------------------------------------------------------
def test_pick_pairs_rotation_and_translation_dominated():
    class Seq:
        def __init__(self, yaw_deg, step):
            poses = [np.eye(4)]
            for a, s in zip(yaw_deg, step):
                T = np.eye(4)
                c, si = np.cos(np.radians(a)), np.sin(np.radians(a))
                T[:3, :3] = [[c, 0, si], [0, 1, 0], [-si, 0, c]]
                T[2, 3] = s
                poses.append(poses[-1] @ T)
            self.poses = np.stack(poses)

    seqs = {"09": Seq([0.5, 3.0, 0.2, 0.0], [1.0, 0.5, 1.2, 0.3]), "10": Seq([1.0, 0.1], [0.9, 1.1])}
    picks = pick_pairs(seqs)
    assert picks["rotation-dominated"] == ("09", 1)
    assert picks["translation-dominated"] == ("10", 1)  # the smallest rotation among the faster half


def _diag(oracle: tuple[float, float], ransac: tuple[float, float], last: tuple[float, float], mass: float) -> dict:
    row = lambda name, rt, m: {"weights": name, "rot_median": rt[0], "trans_median": rt[1], "rot_inlier": 0.5, "trans_inlier": 0.5,
                               "inlier_mass": m, "effective_points": 80.0}
    return {"n_pairs": 100, "oracle_px": 1.0, "domain": "synth-kitti", "mean_matches": 240.0, "true_inlier_fraction": 0.6, "rows": [row("uniform", (3.0, 40.0), 0.6), row("oracle (< 1 px)", oracle, 1.0),
                                                       row("ransac_inliers", ransac, 0.9), row("pass_1", (1.0, 9.0), 0.6),
                                                       row("pass_5", last, mass)]}


def test_summary_names_what_blocks_a_claim_from_the_training_and_diagnose_files(default_params):
    """A fine-tuned variant whose best validation is step 0 is its init (published start, a tie); a
    run whose best step is its last was still improving; the diagnose numbers follow."""
    p = copy.deepcopy(default_params)
    p["variants"]["Sp-Df-fp-end"]["init"] = "Sp-Df-f"  # the paper's init: the published start is Sp-Df-f
    pose = _pose(p, {"Sp-Df-f", "Sp-Df-fp-end", "Sp-Df-f-end", "Sp-Df-p-end"})
    for v in ("Sp-Df-fp-end", "Sp-Df-f-end"):  # the end-to-end runs published their start: Sp-Df-f's numbers
        pose[v] = pose["Sp-Df-f"]
    best = {"score": 0.333, "rot_median": 0.245, "trans_median": 1.99}
    training = {v: [{"best_step": 0, "steps": 50, "best": best}] for v in ("Sp-Df-fp-end", "Sp-Df-f-end", "Sp-Df-p-end")}
    training.update({v: [{"best_step": 600, "steps": 600, "best": best}] for v in ("Si-Df-f", "Si-Df-p", "Si-Df-fp", "Sp-Df-f", "Sp-Df-p", "Sp-Df-fp")})
    diagnostics = {"Sp-Df-f": _diag((0.173, 1.71), (0.511, 7.45), (0.356, 4.61), 0.701)}
    md = summary_markdown(p, pose, {}, None, diagnostics, training)
    section = md.split("## What blocks the claims that do not hold")[1].split("\n## ")[0]
    fp = next(l for l in section.splitlines() if l.startswith("- **Sp-Df-fp-end**"))
    assert "published its start at every seed" in fp and "none of its 50 fine-tuning steps" in fp
    assert "`Sp-Df-f` weights" in fp and "0.333" in fp and "ties with it" in fp
    after = section.split(fp)[1].splitlines()[1]
    assert "`Sp-Df-f`'s (which it equals)" in after and "0.173 / 1.71" in after and "0.511 / 7.45" in after
    assert "0.356 / 4.61" in after and "30 % of its weight" in after
    # Si-Df-fp is bad in _pose and started from Si-Df-f (best step 600 = its last): still improving.
    si = next(l for l in section.splitlines() if l.startswith("- **Si-Df-fp**"))
    assert "still improving" in si and "600" in si
    # Variants that win every comparison they are first in, and untrained ones, get no line.
    assert "- **Sp-Df-f**" not in section and "- **Si-Ran**" not in section
    # Without the training files (older callers) there is no such section.
    assert "What blocks" not in summary_markdown(p, pose, {}, None, diagnostics)


def test_a_run_that_publishes_its_last_step_is_not_read_as_its_start(default_params):
    """With `publish: last`, a fine-tuning run whose best validation is step 0 still publishes its
    last step: the summary must not call it its init, and says what it publishes."""
    p = copy.deepcopy(default_params)
    pose = _pose(p, {"Sp-Df-f", "Si-Ran"})  # Si-Df-fp loses to Si-Ran: it gets a line
    best = {"score": 0.333, "rot_median": 0.245, "trans_median": 1.99}
    training = {v: [{"best_step": 600, "published_step": 600, "steps": 600, "best": best}]
                for v in ("Si-Df-f", "Si-Df-p", "Sp-Df-f", "Sp-Df-p", "Sp-Df-fp")}
    training.update({v: [{"best_step": 0, "published_step": 50, "steps": 50, "best": best}]
                     for v in ("Sp-Df-fp-end", "Sp-Df-f-end", "Sp-Df-p-end")})
    training["Si-Df-fp"] = [{"best_step": 0, "published_step": 600, "steps": 600, "best": best}]
    md = summary_markdown(p, pose, {}, None, {}, training)
    section = md.split("## What blocks the claims that do not hold")[1].split("\n## ")[0]
    si = next(l for l in section.splitlines() if l.startswith("- **Si-Df-fp**"))
    assert "published its start" not in si
    assert "best validation step (of 600): 0" in si and "publishes its last step (`pe.train.publish`)" in si
    # An end-to-end variant's publication is the end-to-end stage's setting, not pe.train's.
    fe = next(l for l in section.splitlines() if l.startswith("- **Sp-Df-f-end**"))
    assert "publishes its last step (`e2e.adapt.publish`" in fe and "pe.train.publish" not in fe
    # The same record without `published_step` (best.pt = the best step) is its start.
    training["Si-Df-fp"] = [{"best_step": 0, "steps": 600, "best": best}]
    md = summary_markdown(p, pose, {}, None, {}, training)
    section = md.split("## What blocks the claims that do not hold")[1].split("\n## ")[0]
    si = next(l for l in section.splitlines() if l.startswith("- **Si-Df-fp**"))
    assert "published its start at every seed" in si


def test_an_end_to_end_run_that_published_its_start_after_its_adaptation_says_so(default_params):
    """e2e.adapt.publish: better, and the start validated better than the adapted networks: the
    line names both phases and the adapted networks' validation score."""
    p = copy.deepcopy(default_params)
    pose = _pose(p, {"Sp-Df-f", "Si-Ran", "Si-Df-fp", "Sp-Df-fp-end", "Sp-Df-f-end"})
    pose["Sp-Df-p-end"] = pose["Sp-Df-p"]
    start = {"score": 0.381, "rot_median": 0.208, "trans_median": 1.53}
    training = {v: [{"best_step": 600, "published_step": 600, "steps": 600, "best": start}] for v in p["variants"]
                if p["variants"][v]["pose"] == "deepf"}
    adapt = {"best_step": 0, "published_step": 300, "steps": 300, "skipped_steps": 0, "best": start, "published": {"score": 0.368}}
    training["Sp-Df-p-end"] = [{"best_step": 0, "published_step": 0, "steps": 100, "best": start, "published": "start", "adapt": adapt}]
    md = summary_markdown(p, pose, {}, None, {}, training)
    section = md.split("## What blocks the claims that do not hold")[1].split("\n## ")[0]
    line = next(l for l in section.splitlines() if l.startswith("- **Sp-Df-p-end**"))
    assert "neither its 100 image steps nor its 300 adapted DeepF steps after them (validation score 0.368)" in line
    assert "`Sp-Df-p` weights" in line and "0.381" in line and "ties with it" in line


def test_the_headline_claim_and_what_blocks_it_from_the_diagnosis(default_params):
    """Sp-Df-fp-end against Si-Ran (the paper's headline): when it loses, its line gives both phases
    of its end-to-end run and says whether oracle weights on its own matches would have won (the
    network's weighting blocks it), would not (the features' ceiling), or would in one metric only."""
    p = copy.deepcopy(default_params)
    pose = _pose(p, {"Si-Ran", "Si-Df-fp"})
    pose[OURS] = {d: pose_metrics(0.5, 0.2, 0.5, 0.5, 2.0, 5.0) for d in pose[OURS]}  # beats every variant but Si-Ran
    headline = [c for c in claim_verdicts(p, pose) if "headline" in c["claim"]]
    assert len(headline) == 1 and headline[0]["verdict"] == "does not hold"
    assert [(r["a"], r["b"], r["metric"], r["domain"]) for r in headline[0]["comparisons"]] == [
        (OURS, "Si-Ran", "rot_median", "synth-kitti"), (OURS, "Si-Ran", "trans_median", "synth-kitti")]
    si_ran = pose["Si-Ran"]["synth-kitti"]["headline"]  # the medians Sp-Df-fp-end loses to: 0.1 / 1.0
    assert (si_ran["rot_median"], si_ran["trans_median"]) == (0.1, 1.0)
    best = {"score": 0.4, "rot_median": 0.2, "trans_median": 2.0}
    training = {v: [{"best_step": 600, "published_step": 600, "steps": 600, "best": best}] for v in p["variants"]
                if p["variants"][v]["pose"] == "deepf"}
    training[OURS] = [{"best_step": 100, "published_step": 100, "steps": 100, "best": best, "published": "adapted",
                       "adapt": {"best_step": 250, "published_step": 300, "steps": 300, "best": best}}]

    def line(oracle):
        md = summary_markdown(p, pose, {}, None, {OURS: _diag(oracle, (0.3, 3.0), (0.2, 2.0), 0.8)}, training)
        section = md.split("## What blocks the claims that do not hold")[1].split("\n## ")[0].splitlines()
        i = next(k for k, l in enumerate(section) if l.startswith(f"- **{OURS}**"))
        return section[i], section[i + 1]

    head, diag = line((0.05, 0.5))
    assert "does not beat" in head and "Si-Ran (rot median on synth-kitti, trans median on synth-kitti)" in head
    assert "100 image steps validated best at their last" in head and "300 adapted DeepF steps after them at step 250." in head
    assert "still improving" not in head  # the adaptation's best step (250) is not its last
    assert "0.050 / 0.50 deg with oracle weights" in diag and "20 % of its weight" in diag
    assert "would beat Si-Ran (rot median 0.100, trans median 1.000):" in diag and "the network's weighting, not the features" in diag
    _, diag = line((0.15, 1.5))  # the oracle itself is worse than Si-Ran on both medians
    assert "Even oracle weights on these matches do not beat Si-Ran (rot median 0.100, trans median 1.000)" in diag
    assert "the features' ceiling" in diag
    _, diag = line((0.05, 1.5))  # better in rotation only
    assert "would beat Si-Ran (rot median 0.100) but not Si-Ran (trans median 1.000)" in diag
    training[OURS][0]["adapt"]["best_step"] = 300
    head, _ = line((0.05, 0.5))
    assert "at step 300: it was still improving when training stopped." in head
