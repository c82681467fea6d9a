"""The whole pipeline on the `ci` profile, run by Snakemake in a temporary copy of the project."""
from __future__ import annotations

import json
import math
import os
import re

import numpy as np
import pytest

from tests.pipeline import copy_project as _copy_project, snakemake as _snakemake

pytestmark = pytest.mark.slow

E2E = ("Sp-Df-f-end", "Sp-Df-p-end", "Sp-Df-fp-end")
VARIANTS = ("Si-Ran", "Si-MAGSAC", "Sp-Ran", "Si-Df-f", "Si-Df-p", "Si-Df-fp", "Sp-Df-f", "Sp-Df-p", "Sp-Df-fp") + E2E
DEEPF = ("Si-Df-f", "Si-Df-p", "Si-Df-fp", "Sp-Df-f", "Sp-Df-p", "Sp-Df-fp")  # trained from a cache (pe_train)


def _numbers(row: str) -> list[float]:
    cells = row.split("&")[1:]
    return [float(re.sub(r"\\textbf\{|\}|\\\\.*", "", c).strip()) for c in cells]


def test_tables_have_the_rows_of_every_defined_variant(ci_run):
    tex = (ci_run / "reports/tables.tex").read_text()
    assert tex.count(r"\begin{table}") == 6
    assert tex.count("Base(Si-Ran) &") == 3 and tex.count("Base(Si-MAGSAC) &") == 3  # Tables III, V, VI
    assert tex.count("Base(Sp-Ran) &") == 3  # Tables II, IV, VI
    for v in ("Sp-Df-f", "Sp-Df-p", "Si-Df-f", "Si-Df-p"):
        assert len(re.findall(rf"^{v} & ", tex, re.M)) == 2, v  # Tables II and IV, or III and V
    assert len(re.findall(r"^Si-Df-fp & ", tex, re.M)) == 3  # Tables III, V and VI
    assert re.search(r"^Si-Ran & ", tex, re.M) and re.search(r"^Sp-Ran & ", tex, re.M)  # Table VII
    # End-to-end rows are "Ours(...)" in Tables II-VI (fp-end: all five, the others II and IV) and plain in Table VII.
    for v, n in (("Sp-Df-f-end", 2), ("Sp-Df-p-end", 2), ("Sp-Df-fp-end", 5)):
        assert tex.count(f"Ours({v}) &") == n and len(re.findall(rf"^{v} & ", tex, re.M)) == 1, v
    assert "no variant of this table is defined" not in tex
    assert "profile \\texttt{ci}" in tex and "rendered synth-kitti" in tex and "rendered synth-apollo" in tex
    for line in tex.splitlines():
        if line.startswith(("Base(", "Ours(", "Si-", "Sp-")):
            vals = _numbers(line)
            assert vals and all(math.isfinite(v) for v in vals), line


def test_metrics_are_finite_and_si_magsac_is_accurate(ci_run):
    m = json.loads((ci_run / "reports/metrics.json").read_text())
    for v in VARIANTS:
        for d in ("synth-kitti", "synth-apollo"):
            h = m[v][d]
            assert h["n_pairs"] > 20 and all(math.isfinite(x) for x in h.values())
            assert 0.0 <= h["rot_inlier_0.1"] <= 1.0
        for seq, vo in m[v].get("vo", {}).items():
            assert math.isfinite(vo["t_err_percent"]) and vo["t_err_percent"] > 0
    assert {v for v in VARIANTS if "vo" in m[v]} == {"Si-Ran", "Si-MAGSAC", "Sp-Ran", "Si-Df-fp", "Sp-Df-fp-end"}  # report.tables.vo
    assert set(m["correspondences"]) == {"sift", "superpoint", *E2E}
    # Data, ground truth and evaluation agree: a wrong pose, intrinsics or frame convention
    # would give errors of degrees to tens of degrees.
    k = m["Si-MAGSAC"]["synth-kitti"]
    assert k["rot_median"] < 0.2, k
    assert k["trans_median"] < 3.0, k
    c = m["correspondences"]["sift"]["inlier_ratio"]
    assert c["0.2"] < c["0.5"] < c["1"] < c["2"] <= 1.0 and c["2"] > 0.5


def test_rules_keep_logs_and_benchmarks_and_rerun_nothing(ci_run):
    assert list((ci_run / "data/ci/logs").rglob("*.log"))
    bench = list((ci_run / "data/ci/benchmarks").rglob("*.tsv"))
    assert len(bench) >= 6
    r = _snakemake(ci_run, "-n", "reports/tables.tex", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0 and "Nothing to be done" in (r.stdout + r.stderr)


def test_bad_parameter_stops_before_any_job(tmp_path):
    work = _copy_project(tmp_path)
    (work / "bad.yaml").write_text("profile: bad\nestimators:\n  ransac:\n    threshold_px: 1e-4\n")
    r = _snakemake(work, "reports/tables.tex", "--configfile", "workflow/params/ci.yaml", "bad.yaml")
    assert r.returncode != 0
    out = r.stdout + r.stderr
    assert "estimators.ransac.threshold_px" in out and "1.0e-4" in out
    assert not (work / "data").exists() and not (work / "reports").exists()


def test_every_job_logged_one_finished_mlflow_run(ci_run):
    """Jobs ran two at a time (-c2) against one SQLite store: all runs landed, none twice."""
    from mlflow.tracking import MlflowClient

    c = MlflowClient(f"sqlite:///{ci_run / 'mlflow.db'}")
    exp = c.get_experiment_by_name("deepfepe")
    runs = c.search_runs([exp.experiment_id], max_results=1000)
    assert all(r.info.status == "FINISHED" for r in runs)
    # One invocation: one pipeline run, every job's run nested under it.
    (pipeline,) = [r for r in runs if r.data.tags["stage"] == "pipeline"]
    runs = [r for r in runs if r is not pipeline]
    assert all(r.data.tags["mlflow.parentRunId"] == pipeline.info.run_id for r in runs)
    jobs = sorted((r.data.tags["stage"], r.data.tags["variant"], r.data.tags["domain"], r.data.tags.get("seq", ""), r.data.tags.get("split", ""))
                  for r in runs)
    assert len(jobs) == len(set(jobs))
    evaluate = [j[1:3] for j in jobs if j[0] == "evaluate"]
    assert sorted(evaluate) == sorted((v, d) for v in VARIANTS for d in ("synth-kitti", "synth-apollo"))
    assert sorted(j[1] for j in jobs if j[0] == "pe_train") == sorted(DEEPF)
    assert sorted(j[1] for j in jobs if j[0] == "e2e_train") == sorted(E2E)
    # Each end-to-end variant re-extracts the test caches of both domains with its own SuperPoint.
    assert sorted(j[1:3] for j in jobs if j[0] == "cache" and j[1] in E2E) == sorted((v, d) for v in E2E for d in ("synth-kitti", "synth-apollo"))
    # Rendered: synth-kitti train 00, 01, val 04, test 09, 10 (FE and DeepF train on them) and synth-apollo test 00, 01.
    assert sum(j[0] == "render" for j in jobs) == 7 and sum(j[0] == "tables" for j in jobs) == 1
    for r in runs:
        assert r.data.tags["profile"] == "ci" and r.data.tags["mlflow.source.git.commit"] and r.data.tags["env.torch"]
        assert ("/seed" in r.data.tags["mlflow.runName"]) == ("seed" in r.data.tags), r.data.tags["mlflow.runName"]
        if r.data.tags["stage"] == "evaluate":
            method = {"Si-MAGSAC": "estimators.magsac.threshold_px"}.get(r.data.tags["variant"], "estimators.ransac.threshold_px")
            assert "headline.rot_median" in r.data.metrics and (r.data.tags["variant"] in DEEPF + E2E or method in r.data.params)
            assert {f.path for f in c.list_artifacts(r.info.run_id)} == {"metrics.json", "pairs.csv"}


def test_mlflow_ui_serves_the_runs_of_each_variant(ci_run):
    """The README's `mlflow ui` command, on a free loopback port, answers the REST API."""
    from tests.pipeline import mlflow_ui

    with mlflow_ui(ci_run / "mlflow.db", ci_run) as api:
        exp = api("experiments/get-by-name?experiment_name=deepfepe")["experiment"]
        for variant in VARIANTS:
            found = api("runs/search", {"experiment_ids": [exp["experiment_id"]],
                                        "filter": f"tags.variant = '{variant}' and tags.stage = 'evaluate'"})
            runs = found.get("runs", [])
            assert len(runs) == 2, variant
            domains = sorted(next(t["value"] for t in r["data"]["tags"] if t["key"] == "domain") for r in runs)
            assert domains == ["synth-apollo", "synth-kitti"]
            metrics = {m["key"] for m in runs[0]["data"]["metrics"]}
            assert {"headline.rot_median", "headline.trans_median"} <= metrics


def test_mlflow_ui_in_a_browser_lands_on_the_runs_and_shows_every_variant(ci_run, tmp_path):
    """What a user sees: the runs page the pipeline's closing hint links, rendered by headless
    Chromium (its scripts run), holds the runs table with this pipeline run; the evaluate runs of
    every variant on both domains show on MLflow's compare page. A screenshot of the runs page is
    kept in the test's folder."""
    import urllib.parse

    from tests.pipeline import chromium, mlflow_ui, render

    if chromium() is None:
        if os.environ.get("DEEPFEPE_TEST_BROWSER"):
            pytest.fail("DEEPFEPE_TEST_BROWSER is set but no chromium is installed (apt-get install chromium)")
        pytest.skip("no chromium installed (apt-get install chromium); .ci/run installs it")
    exp_id = json.loads((ci_run / "data/ci/mlflow/init.json").read_text())["experiment_id"]  # what the hint links
    with mlflow_ui(ci_run / "mlflow.db", ci_run) as api:
        shot = tmp_path / "mlflow_runs_page.png"
        page = render(f"{api.base}/#/experiments/{exp_id}/runs", screenshot=shot)
        assert "Run Name" in page and "pipeline/ci/" in page, page[:2000]
        assert "Send your first trace" not in page, "landed on the GenAI page, not the runs"
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 20_000
        found = api("runs/search", {"experiment_ids": [exp_id], "filter": "tags.stage = 'evaluate'", "max_results": 200})["runs"]
        ids = [r["info"]["run_id"] for r in found]
        q = urllib.parse.urlencode({"runs": json.dumps(ids), "experiments": json.dumps([exp_id])})
        page = render(f"{api.base}/#/compare-runs?{q}")
    assert f"Comparing {len(ids)} Runs" in page, page[:2000]
    for v in VARIANTS:
        for d in ("synth-kitti", "synth-apollo"):
            assert f"evaluate/{v}/{d}/seed0" in page, (v, d)
    print(f"screenshot: {shot}")


def test_snakemake_html_report_holds_tables_and_figures(ci_run):
    r = _snakemake(ci_run, "--report", "reports/report.html", "--configfile", "workflow/params/ci.yaml")
    assert r.returncode == 0, r.stderr[-3000:]
    html = (ci_run / "reports/report.html").read_text(errors="replace")
    for name in ("tables.tex", "metrics.json", "cdf_synth-kitti.png", "pair_synth-apollo.png", "keypoints.png", "summary.md",
                 "comparison.png", "vo_trajectories.png", "training_curves.png", "keypoint_distribution_Sp-Df-fp-end.png"):
        assert name in html


def test_figures_are_pngs(ci_run):
    files = [f"reports/figures/{kind}_{d}.png" for d in ("synth-kitti", "synth-apollo") for kind in ("cdf", "pair")]
    paper = ["comparison", "vo_trajectories", "training_curves", "keypoint_distribution_Sp-Df-fp-end"]
    for f in files + ["reports/figures/keypoints.png"] + [f"reports/figures/{k}.png" for k in paper]:
        data = (ci_run / f).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000, f


def test_deepf_training_runs_log_steps_validations_and_checkpoints(ci_run):
    from mlflow.tracking import MlflowClient

    from deepfepe.config import load_params

    p = load_params([ci_run / "params.yaml", ci_run / "workflow/params/ci.yaml"])
    c = MlflowClient(f"sqlite:///{ci_run / 'mlflow.db'}")
    exp = c.get_experiment_by_name("deepfepe")
    every = int(p["pe"]["train"]["val_every"])
    for v in DEEPF:
        # pe.train.iterations (20), times the variant's steps_fraction (Si-Df-fp, Si-Df-p, Sp-Df-p: 0.5).
        n = max(1, round(int(p["pe"]["train"]["iterations"]) * float(p["variants"][v].get("steps_fraction", 1.0))))
        assert n == (10 if v in ("Si-Df-fp", "Si-Df-p", "Sp-Df-p") else 20)
        (run,) = c.search_runs([exp.experiment_id], f"tags.stage = 'pe_train' and tags.variant = '{v}'")
        assert run.data.params["variants." + v + ".loss"] in ("f", "pose")
        losses = c.get_metric_history(run.info.run_id, "loss")
        assert [m.step for m in losses] == list(range(1, n + 1)) and all(math.isfinite(m.value) for m in losses)
        assert len(c.get_metric_history(run.info.run_id, "grad_norm")) == n
        assert [m.step for m in c.get_metric_history(run.info.run_id, "val_score")] == list(range(every, n + 1, every))
        assert run.data.metrics["skipped_steps"] == 0
        arts = {a.path for a in c.list_artifacts(run.info.run_id, "checkpoints")}
        assert arts == {"checkpoints/best.pt", "checkpoints/last.pt"}
        m = json.loads((ci_run / f"data/ci/pe/{v}/seed0/metrics.json").read_text())
        assert m["steps"] == n and m["best_step"] in range(every, n + 1, every)


def test_end_to_end_runs_log_steps_validations_and_both_networks(ci_run):
    from mlflow.tracking import MlflowClient

    c = MlflowClient(f"sqlite:///{ci_run / 'mlflow.db'}")
    exp = c.get_experiment_by_name("deepfepe")
    for v in E2E:
        (run,) = c.search_runs([exp.experiment_id], f"tags.stage = 'e2e_train' and tags.variant = '{v}'")
        losses = c.get_metric_history(run.info.run_id, "loss")
        assert [m.step for m in losses] == list(range(1, 7)) and all(math.isfinite(m.value) for m in losses)
        assert [m.step for m in c.get_metric_history(run.info.run_id, "val_score")] == [3, 6]
        assert run.data.metrics["skipped_steps"] == 0
        arts = {a.path for a in c.list_artifacts(run.info.run_id, "checkpoints")}
        assert arts == {"checkpoints/superpoint.pt", "checkpoints/deepf.pt", "checkpoints/last.pt"}
        m = json.loads((ci_run / f"data/ci/e2e/{v}/seed0/metrics.json").read_text())
        assert m["steps"] == 6 and m["best_step"] in (3, 6)
        # The variant's own caches differ from the frozen SuperPoint's: its features were fine-tuned.
        import h5py

        with h5py.File(ci_run / f"data/ci/e2e/{v}/seed0/cache/synth-kitti/test.h5") as a, h5py.File(ci_run / "data/ci/cache/superpoint/synth-kitti/test.h5") as b:
            assert a["pts1"].shape == b["pts1"].shape and not np.array_equal(a["pts1"][:], b["pts1"][:])


def test_summary_states_each_claim_with_the_tables_numbers(ci_run):
    from deepfepe.report.claims import CLAIMS

    md = (ci_run / "reports/summary.md").read_text()
    m = json.loads((ci_run / "reports/metrics.json").read_text())
    verdicts = re.findall(r"^## (.+) — \*\*(.+)\*\*$", md, re.M)
    assert [v[0] for v in verdicts[: len(CLAIMS)]] == [c[0] for c in CLAIMS]
    assert all(v[1] in ("holds", "holds, not resolved", "partly", "does not hold") for v in verdicts[: len(CLAIMS)])
    rows = re.findall(r"^\| (\S+) vs (\S+) \| (\S+) \| (\w+) \| ([\d.]+) \| ([\d.]+) \| (yes|no) \|", md, re.M)
    assert len(rows) == sum(len(c[1]) for c in CLAIMS)
    for a, b, dom, metric, va, vb, better in rows:
        assert float(va) == pytest.approx(m[a][dom][metric], abs=5e-4) and float(vb) == pytest.approx(m[b][dom][metric], abs=5e-4)
        assert (better == "yes") == (m[a][dom][metric] < m[b][dom][metric])
    boot = (ci_run / "reports/bootstrap.tex").read_text()
    assert boot.count(r"\begin{table}") == 2 and "Sp-Df-fp-end minus" in boot


def test_benchmarks_report_lists_every_rule(ci_run):
    md = (ci_run / "reports/benchmarks.md").read_text()
    for rule in ("render", "magicpoint", "superpoint", "pe_train", "e2e_train", "e2e_cache", "evaluate", "tables"):
        assert f"| {rule} |" in md, rule
    assert "Largest peak memory" in md and "Wall time, first job start to last job end" in md


def test_trained_networks_are_registered_models_with_the_best_aliased(ci_run):
    """Every trained network is a version in the project's own registry, aliased by profile,
    variant and seed; `best` points at the trained variant the summary found best."""
    from mlflow.tracking import MlflowClient

    c = MlflowClient(f"sqlite:///{ci_run / 'mlflow.db'}")
    versions = c.search_model_versions("name = 'deepfepe'")
    assert sorted(v.tags["variant"] for v in versions) == sorted(DEEPF + E2E)
    for v in DEEPF + E2E:
        mv = c.get_model_version_by_alias("deepfepe", f"ci-{v}-seed0")
        assert mv.tags["variant"] == v and mv.tags["profile"] == "ci"
        run = c.get_run(mv.run_id)
        assert run.data.tags["variant"] == v and run.data.tags["stage"] in ("pe_train", "e2e_train")
        files = {f.path for f in c.list_artifacts(mv.run_id, "models/deepfepe/artifacts")}
        assert "models/deepfepe/artifacts/deepf.pt" in files
        assert ("models/deepfepe/artifacts/superpoint.pt" in files) == v.startswith("Sp-")
    for net in ("magicpoint", "superpoint"):
        assert c.get_model_version_by_alias(f"deepfepe-{net}", "ci").tags["network"] == net
    best = c.get_model_version_by_alias("deepfepe", "ci-best")
    assert best.version == c.get_model_version_by_alias("deepfepe", "best").version
    metrics = {v: json.loads((ci_run / f"data/ci/eval/{v}/synth-kitti/seed0/metrics.json").read_text())["headline"] for v in DEEPF + E2E}
    score = {v: sum(m.values()) / len(m) for v, m in metrics.items()}
    assert score[best.tags["variant"]] == max(score.values())
