"""MLflow tracking: one helper opens runs; tags, params, metrics, artifacts, failures, concurrency."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from deepfepe import tracking


@pytest.fixture
def store(tmp_path, monkeypatch) -> str:
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    monkeypatch.chdir(tmp_path)
    tracking.init_store()
    return uri


def _runs(uri: str):
    from mlflow.tracking import MlflowClient

    c = MlflowClient(uri)
    exp = c.get_experiment_by_name("deepfepe")
    return c.search_runs([exp.experiment_id], order_by=["attributes.start_time ASC"])


def test_uri_defaults_to_absolute_sqlite_at_repo_root(tmp_path, monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    (tmp_path / "Snakefile").write_text("")
    sub = tmp_path / "a" / "b"
    sub.mkdir(parents=True)
    monkeypatch.chdir(sub)
    monkeypatch.delenv("DEEPFEPE_ROOT", raising=False)
    assert tracking.tracking_uri() == f"sqlite:///{tmp_path.resolve() / 'mlflow.db'}"
    monkeypatch.setenv("DEEPFEPE_ROOT", str(tmp_path / "a"))
    assert tracking.tracking_uri() == f"sqlite:///{(tmp_path / 'a').resolve() / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://127.0.0.1:5999")
    assert tracking.tracking_uri() == "http://127.0.0.1:5999"


def test_stage_run_records_tags_params_metrics_artifacts(store, default_params, tmp_path):
    art = tmp_path / "metrics.json"
    art.write_text('{"a": 1}')
    logged = {"variants.Si-Ran": default_params["variants"]["Si-Ran"], "estimators.ransac": default_params["estimators"]["ransac"]}
    with tracking.stage_run(default_params, "evaluate", "Si-Ran", "synth-kitti", logged) as run:
        run.log_metrics({"headline": {"rot_median": 0.25, "rot_inlier_0.1": 0.5}, "n_pairs": 12})
        run.log_artifact(art)
    (r,) = _runs(store)
    t = r.data.tags
    assert (t["variant"], t["stage"], t["domain"], t["profile"]) == ("Si-Ran", "evaluate", "synth-kitti", "default")
    assert t["mlflow.source.git.commit"] == tracking.git_commit() and r.info.status == "FINISHED"
    assert t["mlflow.source.name"] == "deepfepe evaluate" and t["mlflow.runName"] == "evaluate/Si-Ran/synth-kitti"
    from importlib.metadata import version

    import numpy, torch  # noqa: E401  the versions this test itself runs with
    assert t["env.torch"] == torch.__version__ and t["env.numpy"] == numpy.__version__
    assert t["env.deepfepe"] == version("deepfepe") and t["env.mlflow"] == version("mlflow")
    assert "env.pytest" not in t, "the test extra is not the run's environment"
    assert r.data.params["estimators.ransac.threshold_px"] == "0.1"
    assert r.data.params["variants.Si-Ran.pose"] == "ransac"
    assert r.data.metrics == {"headline.rot_median": 0.25, "headline.rot_inlier_0.1": 0.5, "n_pairs": 12.0}
    from mlflow.tracking import MlflowClient

    assert [f.path for f in MlflowClient(store).list_artifacts(r.info.run_id)] == ["metrics.json"]


def test_failed_stage_marks_run_failed_and_rerun_makes_a_new_run(store, default_params):
    with pytest.raises(RuntimeError):
        with tracking.stage_run(default_params, "evaluate", "Si-Ran", "synth-kitti", {}):
            raise RuntimeError("boom")
    for value in (1.0, 2.0):
        with tracking.stage_run(default_params, "evaluate", "Si-Ran", "synth-kitti", {}) as run:
            run.log_metrics({"x": value})
    runs = _runs(store)
    assert [r.info.status for r in runs] == ["FAILED", "FINISHED", "FINISHED"]
    assert [r.data.metrics.get("x") for r in runs] == [None, 1.0, 2.0]
    latest = tracking.latest_runs("evaluate")
    assert len(latest) == 1 and latest[0]["metrics"] == {"x": 2.0} and latest[0]["run_id"] == runs[-1].info.run_id


def test_flatten():
    assert tracking.flatten({"a": {"b": 1, "c": [1, 2]}, "d": {}}) == {"a.b": "1", "a.c": "[1, 2]", "d": "{}"}


def test_two_processes_logging_at_once_both_land(store, tmp_path):
    """Two jobs writing to one SQLite store at the same time: every run and metric lands once."""
    script = tmp_path / "job.py"
    script.write_text(textwrap.dedent(
        """
        import sys
        from deepfepe import tracking
        from deepfepe.config import load_params
        p = load_params([sys.argv[2]])
        with tracking.stage_run(p, "evaluate", sys.argv[1], "synth-kitti", {"k": {str(i): i for i in range(40)}}) as run:
            for step in range(30):
                run.log_metrics({"loss": float(step)}, step=step)
        """))
    params = Path(__file__).resolve().parents[1] / "params.yaml"
    env = dict(os.environ)
    procs = [subprocess.Popen([sys.executable, str(script), v, str(params)], env=env, stderr=subprocess.PIPE, text=True)
             for v in ("Si-Ran", "Si-MAGSAC")]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
    runs = _runs(store)
    assert sorted(r.data.tags["variant"] for r in runs) == ["Si-MAGSAC", "Si-Ran"]
    from mlflow.tracking import MlflowClient

    c = MlflowClient(store)
    for r in runs:
        assert r.info.status == "FINISHED" and len(r.data.params) == 40
        assert [m.value for m in c.get_metric_history(r.info.run_id, "loss")] == [float(s) for s in range(30)]


class _RecordingRun:
    """Stands in for a StageRun: records each batched write (one store transaction each)."""

    def __init__(self) -> None:
        self.writes: list[list[int]] = []

    def log_metric_rows(self, rows) -> None:
        self.writes.append([step for _, step in rows])


def test_step_logger_writes_in_batches_and_validation_at_once():
    run = _RecordingRun()
    log = tracking.StepLogger(run, flush_every=50)
    for step in range(1, 121):
        log({"loss": 1.0 / step}, step)
        if step == 75:
            log({"val_score": 0.5}, step)
    log.flush()
    assert [len(w) for w in run.writes] == [50, 26, 45]  # 50 steps; 25 more and the validation row; the rest
    assert run.writes[1][-1] == 75
    assert sorted(s for w in run.writes for s in w) == sorted(list(range(1, 121)) + [75])


def test_feature_training_commands_log_steps_in_batches(monkeypatch):
    """MagicPoint and SuperPoint hand their trainers the batched logger, as DeepF's do (one
    SQLite transaction per step made the store the bottleneck of a short run)."""
    import argparse

    from deepfepe.train import fe_stages

    seen = {}

    class FakeRun:
        def step_logger(self):
            return tracking.StepLogger(self, 50)

        def log_metric_rows(self, rows):
            seen.setdefault("writes", []).append(len(rows))

        def log_metrics(self, *a, **k):
            pass

        def log_artifact(self, *a, **k):
            pass

    class Ctx:
        def __enter__(self):
            return FakeRun()

        def __exit__(self, *a):
            return False

    def fake_train(name):
        def train(*args, **kw):
            log = args[-1]
            seen[name] = type(log)
            for step in range(1, 101):
                log({"loss": 1.0}, step)
            return {"best": {}, "skipped_steps": 0, "best_step": 100}
        return train

    from deepfepe.commands import magicpoint, superpoint, training_runs

    for mod in (magicpoint, superpoint):
        monkeypatch.setattr(mod, "stage_run", lambda *a, **k: Ctx())
        monkeypatch.setattr(mod, "load_params", lambda args: {"fe": {"adaptation": {"domain": "synth-kitti"}}})
    monkeypatch.setattr(training_runs, "register_detector", lambda *a: seen.setdefault("registered", []).append(a[2]))
    monkeypatch.setattr(fe_stages, "run_magicpoint", fake_train("magicpoint"))
    monkeypatch.setattr(fe_stages, "run_superpoint", fake_train("superpoint"))
    ns = argparse.Namespace(train="t", val="v", init="i", out_dir="o", quiet=True)
    magicpoint.run(ns)
    superpoint.run(ns)
    assert seen["magicpoint"] is tracking.StepLogger and seen["superpoint"] is tracking.StepLogger
    assert seen["writes"] == [50, 50, 50, 50]
    assert seen["registered"] == ["magicpoint", "superpoint"]


def test_run_name_carries_the_seed(store, default_params):
    with tracking.stage_run(default_params, "pe_train", "Si-Df-fp", "synth-kitti", {}, extra_tags={"seed": "2"}):
        pass
    (r,) = _runs(store)
    assert r.data.tags["mlflow.runName"] == "pe_train/Si-Df-fp/synth-kitti/seed2" and r.data.tags["seed"] == "2"
    assert r.data.tags["mlflow.source.name"] == "deepfepe pe-train"


def test_init_marker_holds_no_machine_path_and_the_hint_opens_the_runs_table(tmp_path, monkeypatch):
    """data/<profile>/mlflow/init.json is a dependency of every stage: two clones at different
    paths must write the same bytes. The end-of-run hint links the runs table, not the
    experiment's landing page."""
    from deepfepe import cli

    texts = []
    for clone in ("a", "b"):
        root = tmp_path / clone
        root.mkdir()
        (root / "Snakefile").write_text("")
        monkeypatch.chdir(root)
        monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
        monkeypatch.setenv("DEEPFEPE_ROOT", str(root))
        out = root / "init.json"
        cli.main(["mlflow-init", "--out", str(out)])
        texts.append(out.read_text())
        assert str(tmp_path) not in texts[-1]
        hint = tracking.ui_hint(out)
        exp_id = __import__("json").loads(texts[-1])["experiment_id"]
        assert f"--backend-store-uri sqlite:///{root / 'mlflow.db'}" in hint
        assert hint.endswith(f"http://127.0.0.1:5000/#/experiments/{exp_id}/runs")
    assert texts[0] == texts[1]
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://mlflow.example:5000")
    assert tracking.store_description() == "http://mlflow.example:5000"
    assert tracking.ui_hint(out) == f"MLflow runs: http://mlflow.example:5000/#/experiments/{exp_id}/runs"


def test_job_runs_nest_under_the_pipeline_run(store, default_params, monkeypatch):
    """What Snakemake's onstart / onsuccess do: one parent run per invocation, its id handed to
    the jobs through the environment, every job's run nested under it."""
    monkeypatch.delenv(tracking.PIPELINE_RUN_ENV, raising=False)
    parent = tracking.start_pipeline_run(default_params, ["-c2", "reports/tables.tex"])
    assert os.environ[tracking.PIPELINE_RUN_ENV] == parent
    with tracking.stage_run(default_params, "evaluate", "Si-Ran", "synth-kitti", {}, extra_tags={"seed": "0"}):
        pass
    tracking.end_pipeline_run(True)
    monkeypatch.delenv(tracking.PIPELINE_RUN_ENV)
    with tracking.stage_run(default_params, "evaluate", "Si-Ran", "synth-kitti", {}):  # outside any pipeline
        pass
    runs = {r.data.tags["stage"] + str(i): r for i, r in enumerate(_runs(store))}
    p, child, alone = runs["pipeline0"], runs["evaluate1"], runs["evaluate2"]
    assert p.info.run_id == parent and p.info.status == "FINISHED"
    assert p.data.params["snakemake_args"] == "-c2 reports/tables.tex" and p.data.tags["mlflow.runName"].startswith("pipeline/default/")
    assert child.data.tags["mlflow.parentRunId"] == parent
    assert "mlflow.parentRunId" not in alone.data.tags
