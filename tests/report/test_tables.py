"""LaTeX tables from metrics: row order and labels, bold best values, number format, captions,
empty-table notes, headline metrics, the whole document and the `tables` stage on files."""
from __future__ import annotations

import copy
import json
import re
import shutil
import subprocess

import numpy as np
import pytest

from deepfepe import paths
from deepfepe.config import validate
from deepfepe.io import write_json
from deepfepe.report.tables import (
    collect,
    correspondence_table,
    headline_metrics,
    pose_table,
    render_tables,
    row_label,
    vo_table,
)

NOTE = "no variant of this table is defined in params.yaml yet"


# --- fake metrics in the shape of pose_eval.summarize / vo / correspondence_quality --------
def pose_metrics(rot_inl, rot_mean, rot_med, tr_inl, tr_mean, tr_med, n_pairs=69, n_failed=0) -> dict:
    return {
        "n_pairs": n_pairs,
        "n_failed": n_failed,
        "headline": {"rot_inlier_0.1": rot_inl, "rot_mean": rot_mean, "rot_median": rot_med,
                     "trans_inlier_2": tr_inl, "trans_mean": tr_mean, "trans_median": tr_med},
    }


def vo_metrics(t09, r09, t10, r10, len09=612.4, len10=401.6) -> dict:
    return {
        "09": {"t_err_percent": t09, "r_err_deg_per_100m": r09, "num_segments": 12, "n_failed": 0, "path_length_m": len09},
        "10": {"t_err_percent": t10, "r_err_deg_per_100m": r10, "num_segments": 7, "n_failed": 1, "path_length_m": len10},
    }


def corr_metrics(r02, r05, r1, r2, mean, median, n_pairs=69) -> dict:
    return {"n_pairs": n_pairs, "inlier_ratio": {"0.2": r02, "0.5": r05, "1": r1, "2": r2},
            "matches_mean": mean, "matches_median": median}


@pytest.fixture
def params(default_params) -> dict:
    """Default params with the SIFT table listing Si-MAGSAC before Si-Ran (and undefined variants between)."""
    p = copy.deepcopy(default_params)
    p["report"]["tables"]["sift"] = ["Si-Df-f", "Si-MAGSAC", "Si-Df-p", "Si-Ran", "Sp-Df-fp-end"]
    return validate(p)


@pytest.fixture
def pose() -> dict:
    return {
        "Si-Ran": {"synth-kitti": pose_metrics(0.5, 0.1234, 0.0456, 0.25, 3.5, 1.25),
                   "synth-apollo": pose_metrics(0.3, 0.9, 0.5, 0.1, 9.0, 4.0, n_pairs=29)},
        "Si-MAGSAC": {"synth-kitti": pose_metrics(0.61234, 0.2, 0.04, 0.2, 2.0, 1.5),
                      "synth-apollo": pose_metrics(0.4, 0.8, 0.6, 0.2, 8.0, 5.0, n_pairs=29)},
    }


def body_rows(table: str) -> dict[str, list[str]]:
    """{row label: [cell strings]} of a table's body rows, in order."""
    rows = {}
    for line in table.splitlines():
        m = re.match(r"^(\S.*?) & (.*) \\\\ \\hline$", line)
        if m:
            rows[m.group(1)] = m.group(2).split(" & ")
    return rows


def row_order(table: str) -> list[str]:
    return list(body_rows(table))


def caption(table: str) -> str:
    (cap,) = [line for line in table.splitlines() if line.startswith(r"\caption{")]
    return cap


# --- labels -------------------------------------------------------------------------------
def test_row_label():
    p = {"variants": {"Si-Ran": {"pose": "ransac", "end_to_end": False},
                      "Si-MAGSAC": {"pose": "magsac", "end_to_end": False},
                      "Sp-Df-fp-end": {"pose": "deepf", "end_to_end": True},
                      "Sp-Df-f": {"pose": "deepf", "end_to_end": False}}}
    assert row_label(p, "Si-Ran") == "Base(Si-Ran)"
    assert row_label(p, "Si-MAGSAC") == "Base(Si-MAGSAC)"
    assert row_label(p, "Sp-Df-fp-end") == "Ours(Sp-Df-fp-end)"
    assert row_label(p, "Sp-Df-f") == "Sp-Df-f"


# --- pose tables --------------------------------------------------------------------------
def test_pose_table_rows_follow_report_tables_order_for_defined_variants(params, pose):
    t = pose_table(params, pose, "sift", "synth-kitti", "T.", "tab:x")
    assert row_order(t) == ["Base(Si-MAGSAC)", "Base(Si-Ran)"]
    # Undefined paper variants listed in report.tables get no row.
    assert "Si-Df-f" not in t and "Sp-Df-fp-end" not in t.split(r"\caption")[0]
    # The original order flips the rows.
    p = copy.deepcopy(params)
    p["report"]["tables"]["sift"] = ["Si-Ran", "Si-MAGSAC"]
    assert row_order(pose_table(p, pose, "sift", "synth-kitti", "T.", "tab:x")) == ["Base(Si-Ran)", "Base(Si-MAGSAC)"]


def test_pose_table_unlisted_or_unevaluated_variant_has_no_row(params, pose):
    p = copy.deepcopy(params)
    p["report"]["tables"]["sift"] = ["Si-Ran"]
    assert row_order(pose_table(p, pose, "sift", "synth-kitti", "T.", "tab:x")) == ["Base(Si-Ran)"]
    only_kitti = {"Si-Ran": pose["Si-Ran"], "Si-MAGSAC": {"synth-kitti": pose["Si-MAGSAC"]["synth-kitti"]}}
    assert row_order(pose_table(params, only_kitti, "sift", "synth-apollo", "T.", "tab:x")) == ["Base(Si-Ran)"]


def test_pose_table_bolds_best_per_column_with_three_decimals(params, pose):
    rows = body_rows(pose_table(params, pose, "sift", "synth-kitti", "T.", "tab:x"))
    ran, mag = rows["Base(Si-Ran)"], rows["Base(Si-MAGSAC)"]
    # Columns: rot inlier (max), rot mean (min), rot median (min), trans inlier (max), trans mean (min), trans median (min).
    assert ran == ["0.500", r"\textbf{0.123}", "0.046", r"\textbf{0.250}", "3.500", r"\textbf{1.250}"]
    assert mag == [r"\textbf{0.612}", "0.200", r"\textbf{0.040}", "0.200", r"\textbf{2.000}", "1.500"]


def test_pose_table_ties_in_printed_value_are_all_bold(params, pose):
    pose = copy.deepcopy(pose)
    pose["Si-MAGSAC"]["synth-kitti"]["headline"]["rot_mean"] = 0.1231   # prints 0.123 like Si-Ran's 0.1234
    rows = body_rows(pose_table(params, pose, "sift", "synth-kitti", "T.", "tab:x"))
    assert rows["Base(Si-Ran)"][1] == rows["Base(Si-MAGSAC)"][1] == r"\textbf{0.123}"


def test_pose_table_nan_prints_dashes_and_is_never_bold(params, pose):
    pose = copy.deepcopy(pose)
    pose["Si-MAGSAC"]["synth-kitti"]["headline"]["rot_mean"] = float("nan")
    rows = body_rows(pose_table(params, pose, "sift", "synth-kitti", "T.", "tab:x"))
    assert rows["Base(Si-MAGSAC)"][1] == "--"
    assert rows["Base(Si-Ran)"][1] == r"\textbf{0.123}"


def test_pose_table_single_row_is_not_bold(params, pose):
    p = copy.deepcopy(params)
    p["report"]["tables"]["sift"] = ["Si-Ran"]
    t = pose_table(p, pose, "sift", "synth-kitti", "T.", "tab:x")
    assert body_rows(t)["Base(Si-Ran)"] == ["0.500", "0.123", "0.046", "0.250", "3.500", "1.250"]
    assert r"\textbf{0" not in t


def test_pose_table_empty_prints_note(params, pose):
    # Default `learned` lists only Sp-* paper variants, none defined.
    t = pose_table(params, pose, "learned", "synth-kitti", "T.", "tab:x")
    assert body_rows(t) == {}
    assert rf"\multicolumn{{7}}{{l}}{{\emph{{{NOTE}}}}}" in t
    assert "test pairs" in caption(t)


def test_pose_table_caption_and_header(params, pose):
    t = pose_table(params, pose, "sift", "synth-kitti", "My title.", "tab:lbl")
    cap = caption(t)
    assert cap.startswith(r"\caption{\label{tab:lbl} \textbf{My title.}")
    assert r"profile \texttt{default}" in cap
    assert "rendered synth-kitti" in cap
    assert "69 test pairs" in cap
    assert "seed(s) 0." in cap
    assert "Si-MAGSAC, Si-Ran train nothing" in cap
    assert r"0.1$\uparrow$" in t and r"2$\uparrow$" in t        # headline thresholds in the header
    assert "synth-kitti models" in t
    t_apo = pose_table(params, pose, "sift", "synth-apollo", "T.", "tab:x")
    assert "rendered synth-apollo" in caption(t_apo) and "29 test pairs" in caption(t_apo)
    # Models are named by the source domain even on the target domain.
    assert "synth-kitti models" in t_apo


def test_pose_table_caption_without_count_when_pair_counts_differ(params, pose):
    pose = copy.deepcopy(pose)
    pose["Si-MAGSAC"]["synth-kitti"]["n_pairs"] = 68
    cap = caption(pose_table(params, pose, "sift", "synth-kitti", "T.", "tab:x"))
    assert "test pairs" in cap and "69 test pairs" not in cap and "68 test pairs" not in cap


def test_pose_table_real_data_caption(repo):
    from deepfepe.config import load_params

    p = load_params([repo / "params.yaml", repo / "workflow/params/real-kitti.yaml"])
    m = {"Si-Ran": {"kitti": pose_metrics(0.5, 0.1, 0.1, 0.5, 1.0, 1.0, n_pairs=1200)}}
    cap = caption(pose_table(p, m, "sift", "kitti", "T.", "tab:x"))
    assert "kitti (real data from /data/kitti/odometry/dataset)" in cap and "1200 test pairs" in cap
    # The learned models trained on KITTI, and the caption and heading say so.
    m = {v: {"apollo": pose_metrics(0.5, 0.1, 0.1, 0.5, 1.0, 1.0, n_pairs=300)} for v in ("Sp-Ran", "Sp-Df-f", "Sp-Df-fp-end")}
    t = pose_table(p, m, "learned", "apollo", "T.", "tab:x")
    cap = caption(t)
    assert "DeepF (Sp-Df-f) trained" in cap and "on the kitti train split, checkpoint chosen on its val split" in cap
    assert "Sp-Df-fp-end fine-tuned end to end" in cap and "from their init variant on the kitti train split" in cap
    assert f"then DeepF adapted {p['e2e']['adapt']['iterations']} steps on that split's matches" in cap
    assert "validated better than the start" not in cap
    p["e2e"]["adapt"]["publish"] = "better"
    assert "(kept only where it validated better than the start)" in caption(pose_table(p, m, "learned", "apollo", "T.", "tab:x"))
    p["e2e"]["adapt"]["iterations"] = 0
    assert "adapted" not in caption(pose_table(p, m, "learned", "apollo", "T.", "tab:x"))
    assert "SuperPoint trained on homography-adaptation labels of the kitti train and val frames" in cap
    assert "kitti models" in t and "synth" not in t


def test_pose_table_caption_gives_each_deepf_variant_its_own_step_count(repo):
    """variants.<v>.steps_fraction: the caption names the steps each frozen DeepF variant trained."""
    from deepfepe.config import load_params
    from deepfepe.train.deepf import trainer_config

    p = load_params([repo / "params.yaml"])
    n = int(p["pe"]["train"]["iterations"])
    def deepf_steps(p, v):  # what the training stage trains
        return trainer_config(p, v)["iterations"]
    p["variants"]["Si-Df-p"].pop("steps_fraction", None)
    p["variants"]["Si-Df-fp"]["steps_fraction"] = 0.5
    assert deepf_steps(p, "Si-Df-f") == n and deepf_steps(p, "Si-Df-fp") == n // 2
    m = {v: {"synth-kitti": pose_metrics(0.5, 0.1, 0.1, 0.5, 1.0, 1.0, n_pairs=100)} for v in ("Si-Ran", "Si-Df-f", "Si-Df-p", "Si-Df-fp")}
    cap = caption(pose_table(p, m, "sift", "synth-kitti", "T.", "tab:x"))
    assert f"DeepF trained {n} steps (Si-Df-f, Si-Df-p), {n // 2} steps (Si-Df-fp) of batch" in cap
    p["variants"]["Si-Df-p"]["steps_fraction"] = 0.5  # two variants share a step count: one group
    cap = caption(pose_table(p, m, "sift", "synth-kitti", "T.", "tab:x"))
    assert f"DeepF trained {n} steps (Si-Df-f), {n // 2} steps (Si-Df-p, Si-Df-fp) of batch" in cap
    p["variants"]["Si-Df-p"].pop("steps_fraction")
    p["variants"]["Si-Df-fp"].pop("steps_fraction")
    cap = caption(pose_table(p, m, "sift", "synth-kitti", "T.", "tab:x"))
    assert f"DeepF (Si-Df-f, Si-Df-p, Si-Df-fp) trained {n} steps of batch" in cap


def test_pose_table_caption_gives_each_end_to_end_variant_its_adaptation_steps(repo):
    """variants.<v>.adapt_steps_fraction: the caption names the DeepF adaptation steps of each
    end-to-end variant, as the adaptation trains them."""
    from deepfepe.config import load_params
    from deepfepe.train.adaptation import adaptation_config

    p = load_params([repo / "params.yaml"])
    n = int(p["e2e"]["adapt"]["iterations"])
    m = {v: {"synth-kitti": pose_metrics(0.5, 0.1, 0.1, 0.5, 1.0, 1.0, n_pairs=100)} for v in ("Sp-Ran", "Sp-Df-f-end", "Sp-Df-fp-end")}
    p["variants"]["Sp-Df-f-end"]["adapt_steps_fraction"] = 2.0
    p["variants"]["Sp-Df-fp-end"].pop("adapt_steps_fraction", None)
    assert adaptation_config(p, "Sp-Df-f-end", 0, "x")["iterations"] == 2 * n
    assert adaptation_config(p, "Sp-Df-fp-end", 0, "x")["iterations"] == n
    cap = caption(pose_table(p, m, "learned", "synth-kitti", "T.", "tab:x"))
    assert f"then DeepF adapted {2 * n} steps (Sp-Df-f-end), {n} steps (Sp-Df-fp-end) on that split's matches" in cap
    p["variants"]["Sp-Df-f-end"].pop("adapt_steps_fraction")
    cap = caption(pose_table(p, m, "learned", "synth-kitti", "T.", "tab:x"))
    assert f"then DeepF adapted {n} steps on that split's matches" in cap


def test_pose_table_heading_names_both_training_domains_when_they_differ(params, pose):
    p = copy.deepcopy(params)
    p["domains"]["other"] = copy.deepcopy(p["domains"]["synth-kitti"])
    p["fe"]["adaptation"]["domain"] = "other"
    t = pose_table(validate(p), pose, "sift", "synth-kitti", "T.", "tab:x")
    assert "synth-kitti / other models" in t


# --- VO table -----------------------------------------------------------------------------
def test_vo_table(params):
    vo = {"Si-Ran": vo_metrics(3.21, 1.5, 8.0, 2.25),
          "Si-MAGSAC": vo_metrics(4.0, 1.25, 7.5, 3.0)}
    t = vo_table(params, vo)
    # report.tables.vo = [Si-Ran, Si-MAGSAC, Sp-Ran, ...]
    rows = body_rows(t)
    assert list(rows) == ["Base(Si-Ran)", "Base(Si-MAGSAC)"]
    assert rows["Base(Si-Ran)"] == [r"\textbf{3.210}", "1.500", "8.000", r"\textbf{2.250}"]
    assert rows["Base(Si-MAGSAC)"] == ["4.000", r"\textbf{1.250}", r"\textbf{7.500}", "3.000"]
    assert r"\multicolumn{2}{c}{Seq. 09} & \multicolumn{2}{c}{Seq. 10}" in t
    assert r"\begin{tabular}{lllll}" in t
    cap = caption(t)
    assert "rendered synth-kitti" in cap and r"profile \texttt{default}" in cap
    assert "09: 612 m, 10: 402 m" in cap
    assert "segments of 100, 200, 300, 400 m starting every 10 frames" in cap


def test_vo_table_empty_prints_note(params):
    t = vo_table(params, {})
    assert body_rows(t) == {}
    assert rf"\multicolumn{{5}}{{l}}{{\emph{{{NOTE}}}}}" in t
    assert "path lengths" not in t


# --- correspondence table -----------------------------------------------------------------
def test_correspondence_table_single_variant(params):
    t = correspondence_table(params, {"sift": corr_metrics(0.1234, 0.25, 0.5, 0.75, 312.5, 300.0, n_pairs=69)})
    # report.tables.correspondences lists Si-Ran (defined) and Sp-* (not).
    rows = body_rows(t)
    assert list(rows) == ["Si-Ran"]
    assert rows["Si-Ran"] == ["0.123", "0.250", "0.500", "0.750", "312.500", "300.000"]
    assert r"synth-kitti models & 0.2 & 0.5 & 1 & 2 & Mean & Med. \\" in t
    cap = caption(t)
    assert "rendered synth-kitti" in cap and "69 test pairs" in cap and r"profile \texttt{default}" in cap


def test_correspondence_table_bolds_best(params):
    # Two feature types (the schema knows only sift yet; the table must not care).
    p = copy.deepcopy(params)
    p["variants"]["Sp-Ran"] = {"features": "superpoint", "pose": "ransac", "loss": "none", "init": "none", "end_to_end": False}
    corr = {"sift": corr_metrics(0.1, 0.3, 0.5, 0.9, 400.0, 390.0), "superpoint": corr_metrics(0.2, 0.25, 0.5004, 0.8, 500.0, 380.0)}
    rows = body_rows(correspondence_table(p, corr))
    assert list(rows) == ["Si-Ran", "Sp-Ran"]
    assert rows["Si-Ran"] == ["0.100", r"\textbf{0.300}", r"\textbf{0.500}", r"\textbf{0.900}", "400.000", r"\textbf{390.000}"]
    assert rows["Sp-Ran"] == [r"\textbf{0.200}", "0.250", r"\textbf{0.500}", "0.800", r"\textbf{500.000}", "380.000"]


def test_correspondence_table_empty_prints_note(params):
    t = correspondence_table(params, {})
    assert body_rows(t) == {}
    assert rf"\multicolumn{{7}}{{l}}{{\emph{{{NOTE}}}}}" in t


# --- headline metrics and the whole document ----------------------------------------------
def test_headline_metrics(params, pose):
    vo = {"Si-Ran": vo_metrics(3.0, 1.0, 4.0, 2.0)}
    corr = {"sift": corr_metrics(0.1, 0.2, 0.3, 0.4, 100.0, 90.0)}
    h = headline_metrics(params, pose, vo, corr)
    assert set(h) == {"Si-Ran", "Si-MAGSAC", "correspondences"}
    assert set(h["Si-Ran"]) == {"synth-kitti", "synth-apollo", "vo"}
    assert set(h["Si-MAGSAC"]) == {"synth-kitti", "synth-apollo"}
    assert h["Si-Ran"]["synth-kitti"] == dict(pose["Si-Ran"]["synth-kitti"]["headline"], n_pairs=69, n_failed=0)
    assert h["Si-MAGSAC"]["synth-apollo"]["n_pairs"] == 29
    assert h["Si-Ran"]["vo"] == {"09": {"t_err_percent": 3.0, "r_err_deg_per_100m": 1.0},
                                 "10": {"t_err_percent": 4.0, "r_err_deg_per_100m": 2.0}}
    assert h["correspondences"] == {"sift": {"inlier_ratio": {"0.2": 0.1, "0.5": 0.2, "1": 0.3, "2": 0.4}, "matches_mean": 100.0}}
    json.dumps(h)   # serialisable


def _document(params, pose) -> str:
    vo = {"Si-Ran": vo_metrics(3.0, 1.0, 4.0, 2.0), "Si-MAGSAC": vo_metrics(2.0, 1.5, 5.0, 1.0)}
    corr = {"sift": corr_metrics(0.1, 0.2, 0.3, 0.4, 100.0, 90.0)}
    return render_tables(params, pose, vo, corr)


def test_render_tables_document(params, pose):
    doc = _document(params, pose)
    lines = [line for line in doc.splitlines() if line.strip() and not line.startswith("%")]
    assert lines[0] == r"\documentclass{article}"
    assert doc.rstrip("\n").endswith(r"\end{document}")
    assert doc.count(r"\begin{document}") == doc.count(r"\end{document}") == 1
    assert doc.count(r"\begin{table}") == doc.count(r"\end{table}") == 6
    assert doc.count(r"\begin{tabular}") == doc.count(r"\end{tabular}") == 6
    labels = re.findall(r"\\label\{([^}]*)\}", doc)
    assert labels == ["tab:exp_ablation_kitti-kit-ours", "tab:exp_ablation_kitti-kit-base", "tab:exp_ablation_kitti-apo-ours",
                      "tab:exp_ablation_kitti-apo-base", "tab:exp_kitti_metric", "tab:exp_sp_epiDist"]
    # Learned tables are empty in the default profile; SIFT tables have both baselines.
    assert doc.count(NOTE) == 2
    assert doc.count("Base(Si-MAGSAC) & ") == 3   # two SIFT pose tables + VO
    assert r"\textbf{0.612}" in doc and "rendered synth-apollo" in doc
    assert "{" in doc and doc.count("{") == doc.count("}")


def _outside_math_and_labels(doc: str) -> str:
    doc = re.sub(r"\\label\{[^}]*\}", "", doc)
    doc = re.sub(r"\$[^$]*\$", "", doc)
    return "\n".join(line for line in doc.splitlines() if not line.startswith("%"))


def test_underscores_are_escaped(default_params):
    # Domain names may contain '_' (schema pattern); LaTeX text must get '\_'.
    p = copy.deepcopy(default_params)
    p["domains"]["synth_kitti"] = p["domains"].pop("synth-kitti")
    p["evaluation"]["domains"] = ["synth_kitti", "synth-apollo"]
    p["evaluation"]["vo"]["domain"] = "synth_kitti"
    p["report"]["source_domain"] = "synth_kitti"
    p["fe"]["adaptation"]["domain"] = "synth_kitti"
    p["pe"]["domain"] = "synth_kitti"
    p["profile"] = "my_profile"
    p = validate(p)
    pose = {"Si-Ran": {"synth_kitti": pose_metrics(0.5, 0.1, 0.1, 0.5, 1.0, 1.0), "synth-apollo": pose_metrics(0.5, 0.1, 0.1, 0.5, 1.0, 1.0)}}
    doc = render_tables(p, pose, {"Si-Ran": vo_metrics(1.0, 1.0, 1.0, 1.0)}, {"sift": corr_metrics(0.1, 0.2, 0.3, 0.4, 10.0, 9.0)})
    text = _outside_math_and_labels(doc)
    assert re.search(r"(?<!\\)_", text) is None, [line for line in text.splitlines() if re.search(r"(?<!\\)_", line)]
    assert r"synth\_kitti models" in doc and r"\texttt{my\_profile}" in doc


@pytest.mark.skipif(shutil.which("pdflatex") is None, reason="pdflatex not installed")
def test_document_compiles(params, pose, tmp_path):
    (tmp_path / "tables.tex").write_text(_document(params, pose))
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "tables.tex"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stdout[-3000:]
    assert (tmp_path / "tables.pdf").stat().st_size > 0


# --- reading metrics files: collect and the `tables` stage --------------------------------
def _write_metrics(params, pose, vo, corr) -> None:
    for v, doms in pose.items():
        for d, m in doms.items():
            write_json(paths.path(params, "metrics", variant=v, domain=d, seed="0"), m)
    for v, m in vo.items():
        write_json(paths.path(params, "vo", variant=v, seed="0"), m)
    for src, m in corr.items():  # a features name, or an end-to-end variant with its own correspondences
        dom = params["report"]["source_domain"]
        out = paths.correspondence_files(params, src, dom)[0] if src in params["variants"] else paths.path(params, "correspondences", features=src, domain=dom)
        write_json(out, m)


def _complete(params, pose, vo, corr) -> None:
    """Metrics for every variant params.yaml defines beyond the fixtures' (numbers from its index)."""
    listed = set().union(*map(set, params["report"]["tables"].values()))
    for k, v in enumerate(params["variants"]):
        if v not in listed:
            continue
        pose.setdefault(v, {d: pose_metrics(0.1 + 0.01 * k, 0.3, 0.2, 0.4, 4.0, 2.0 + k) for d in params["evaluation"]["domains"]})
        if v in params["report"]["tables"]["vo"]:
            vo.setdefault(v, vo_metrics(4.0 + k, 1.0, 5.0, 2.0))
        if v in params["report"]["tables"]["correspondences"]:
            corr.setdefault(paths.correspondence_source(params, v), corr_metrics(0.05, 0.1, 0.2, 0.3, 200.0 + k, 180.0))


def test_collect_reads_the_listed_variants(default_params, pose, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    p = default_params
    vo = {"Si-Ran": vo_metrics(3.0, 1.0, 4.0, 2.0), "Si-MAGSAC": vo_metrics(2.0, 1.5, 5.0, 1.0)}
    corr = {"sift": corr_metrics(0.1, 0.2, 0.3, 0.4, 100.0, 90.0)}
    _complete(p, pose, vo, corr)
    _write_metrics(p, pose, vo, corr)
    got_pose, got_vo, got_corr = collect(p)
    assert got_pose == pose and got_vo == vo and got_corr == corr
    # A missing metrics file is an error naming it.
    paths.path(p, "metrics", variant="Si-MAGSAC", domain="synth-apollo", seed="0").unlink()
    with pytest.raises(FileNotFoundError, match="Si-MAGSAC/synth-apollo/seed0/metrics.json"):
        collect(p)


def test_several_seeds_give_mean_and_std_of_the_trained_variants(default_params, pose, tmp_path, monkeypatch):
    r"""seeds [0, 1]: a DeepF variant's two runs average (sample std beside, printed as mean $\pm$ std);
    a classical variant is evaluated once (seed 0) and printed plainly."""
    monkeypatch.chdir(tmp_path)
    p = copy.deepcopy(default_params)
    p["seeds"] = [0, 1]
    vo = {"Si-Ran": vo_metrics(3.0, 1.0, 4.0, 2.0), "Si-MAGSAC": vo_metrics(2.0, 1.5, 5.0, 1.0)}
    corr = {"sift": corr_metrics(0.1, 0.2, 0.3, 0.4, 100.0, 90.0)}
    _complete(p, pose, vo, corr)
    _write_metrics(p, pose, vo, corr)  # seed 0 of everything
    runs = {0: pose["Si-Df-fp"]["synth-kitti"], 1: pose_metrics(0.7, 0.5, 0.3, 0.6, 6.0, 3.0)}
    for v in p["variants"]:
        if p["variants"][v]["pose"] == "deepf":
            for d in p["evaluation"]["domains"]:
                write_json(paths.path(p, "metrics", variant=v, domain=d, seed="1"), runs[1] if v == "Si-Df-fp" else pose[v][d])
            if v in vo:
                write_json(paths.path(p, "vo", variant=v, seed="1"), vo[v])
    for v in ("Sp-Df-f-end", "Sp-Df-p-end", "Sp-Df-fp-end"):
        write_json(paths.path(p, "e2e_correspondences", variant=v, domain="synth-kitti", seed="1"), corr[v])
    got, _, _ = collect(p)
    h0, h1 = runs[0]["headline"], runs[1]["headline"]
    m = got["Si-Df-fp"]["synth-kitti"]
    assert m["n_seeds"] == 2 and m["n_pairs"] == 69
    assert m["headline"]["rot_median"] == pytest.approx((h0["rot_median"] + h1["rot_median"]) / 2)
    assert m["std"]["headline"]["rot_median"] == pytest.approx(np.std([h0["rot_median"], h1["rot_median"]], ddof=1))
    assert "std" not in got["Si-Ran"]["synth-kitti"] and "std" not in got["Si-MAGSAC"]["synth-kitti"]
    tex = render_tables(p, *collect(p))
    row = next(line for line in tex.splitlines() if line.startswith("Si-Df-fp &"))
    assert rf"{m['headline']['rot_median']:.3f} $\pm$ {m['std']['headline']['rot_median']:.3f}" in row
    assert r"\pm" not in next(line for line in tex.splitlines() if line.startswith("Base(Si-Ran) &"))
    assert "mean $\\pm$ std over their runs" in tex


def test_tables_stage_writes_tex_and_metrics(repo, pose, tmp_path, monkeypatch):
    from deepfepe.cli import main
    from deepfepe.config import load_params

    monkeypatch.chdir(tmp_path)
    p = load_params([repo / "params.yaml"])
    vo = {"Si-Ran": vo_metrics(3.0, 1.0, 4.0, 2.0), "Si-MAGSAC": vo_metrics(2.0, 1.5, 5.0, 1.0)}
    corr = {"sift": corr_metrics(0.1, 0.2, 0.3, 0.4, 100.0, 90.0)}
    _complete(p, pose, vo, corr)
    _write_metrics(p, pose, vo, corr)
    main(["tables", "--configfile", str(repo / "params.yaml"), "--out", "out/tables.tex", "--metrics", "out/metrics.json"])
    assert (tmp_path / "out/tables.tex").read_text() == render_tables(p, pose, vo, corr)
    assert json.loads((tmp_path / "out/metrics.json").read_text()) == headline_metrics(p, pose, vo, corr)


@pytest.mark.parametrize("publish", ["last", "better"])
def test_the_learned_caption_reads_only_what_the_tables_stage_declares(default_params, publish):
    """The caption reads e2e.adapt: the tables stage must declare it, or a change of it would not
    rerun the tables (and the stage fails under the strict check)."""
    from deepfepe.param_reads import RecordingDict, undeclared
    from deepfepe.stages import stage_keys

    p = copy.deepcopy(default_params)
    p["e2e"]["adapt"]["publish"] = publish
    rec = RecordingDict(p)
    m = {v: {"synth-kitti": pose_metrics(0.5, 0.1, 0.1, 0.5, 1.0, 1.0, n_pairs=300)} for v in ("Sp-Ran", "Sp-Df-f", "Sp-Df-fp-end")}
    assert "then DeepF adapted" in caption(pose_table(rec, m, "learned", "synth-kitti", "T.", "tab:x"))
    assert any(r.startswith("e2e.adapt") for r in rec.reads)
    assert undeclared(rec.reads, stage_keys(p, "tables", {})) == []
