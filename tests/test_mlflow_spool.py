"""The MLflow spool: jobs inside a pipeline run write their runs to files, the pipeline's process
logs them. What lands in the store must be what a job logging directly writes."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
import time

import pytest

from deepfepe import mlflow_spool, tracking
from deepfepe.mlflow_spool import SPOOL_ENV, SpoolLogger


@pytest.fixture(scope="module")
def template_store(tmp_path_factory):
    """An initialised store, made once: MLflow's schema migrations take seconds per database."""
    d = tmp_path_factory.mktemp("store")
    uri = f"sqlite:///{d / 'mlflow.db'}"
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MLFLOW_TRACKING_URI", uri)
        mp.chdir(d)
        tracking.init_store()
    return d / "mlflow.db"


@pytest.fixture
def store(template_store, tmp_path, monkeypatch):
    """A fresh copy of the template store: (client, experiment id)."""
    shutil.copy(template_store, tmp_path / "mlflow.db")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path / 'mlflow.db'}")
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv(SPOOL_ENV, raising=False)
    monkeypatch.delenv(tracking.PIPELINE_RUN_ENV, raising=False)
    exp_id = tracking.init_store()
    return tracking._client(), exp_id


def _runs(client, exp_id):
    return client.search_runs([exp_id], order_by=["attributes.start_time ASC"])


def _job(default_params, art, value):
    """What an evaluate job logs: params, nested metrics, a step series, an artifact."""
    logged = {"estimators.ransac": default_params["estimators"]["ransac"]}
    with tracking.stage_run(default_params, "evaluate", "Si-Ran", "synth-kitti", logged, extra_tags={"seed": "0"}) as run:
        run.log_metrics({"headline": {"rot_median": value, "bad": "n/a"}, "n_pairs": 12})
        log = run.step_logger(flush_every=2)
        for step in range(3):
            log({"loss": value + step}, step)
        log.flush()
        run.log_artifact(art, "figures")
    return run


def _content(client, r):
    hist = sorted((m.step, m.value) for m in client.get_metric_history(r.info.run_id, "loss"))
    tags = {k: v for k, v in r.data.tags.items()}
    return (tags, dict(r.data.params), dict(r.data.metrics), hist, r.info.status,
            [f.path for f in client.list_artifacts(r.info.run_id, "figures")])


def test_a_spooled_run_lands_as_the_same_run_a_direct_job_logs(store, default_params, tmp_path, monkeypatch):
    client, exp_id = store
    art = tmp_path / "cdf.png"
    art.write_bytes(b"png")
    _job(default_params, art, 0.25)  # direct: no spool in the environment
    d = mlflow_spool.claim(tmp_path / "spool")
    monkeypatch.setenv(SPOOL_ENV, str(d))
    t0 = int(time.time() * 1000)
    run = _job(default_params, art, 0.25)
    assert isinstance(run, tracking.SpooledRun)
    assert len(_runs(client, exp_id)) == 1, "nothing reaches the store before the logger reads the spool"
    n = SpoolLogger(client, exp_id, d, tracking._retry).poll()
    assert n == 6  # start, metrics, two step batches, artifact, end
    direct, spooled = _runs(client, exp_id)
    assert _content(client, spooled) == _content(client, direct)
    assert _content(client, spooled)[3] == [(0, 0.25), (1, 1.25), (2, 2.25)]
    assert spooled.info.start_time >= t0 and spooled.info.end_time >= spooled.info.start_time
    assert list(d.glob("*.jsonl*")) == [], "a logged run's files are removed"


def test_only_complete_lines_are_logged_and_a_new_logger_resumes_without_duplicates(store, default_params, tmp_path):
    client, exp_id = store
    d = mlflow_spool.claim(tmp_path / "spool")
    w = mlflow_spool.SpoolWriter(d, {"stage": "evaluate", "mlflow.runName": "evaluate/x"}, {"a": "1"})
    w.metrics([("m", 1.0, 1000, 0)])
    line = json.dumps({"event": "metrics", "rows": [["m", 2.0, 2000, 1]]}) + "\n"
    w._f.write(line[:10])  # a line the job is still writing
    w._f.flush()
    assert SpoolLogger(client, exp_id, d).poll() == 2
    (r,) = _runs(client, exp_id)
    assert [m.value for m in client.get_metric_history(r.info.run_id, "m")] == [1.0]
    assert r.info.status == "RUNNING" and r.data.params == {"a": "1"}
    w._f.write(line[10:])
    w.end("FINISHED")
    assert SpoolLogger(client, exp_id, d).poll() == 2  # a fresh logger: the state file says where to go on
    (r,) = _runs(client, exp_id)
    assert sorted(m.value for m in client.get_metric_history(r.info.run_id, "m")) == [1.0, 2.0]
    assert r.info.status == "FINISHED"


def test_a_job_killed_before_its_end_is_marked_failed_when_drained(store, tmp_path):
    client, exp_id = store
    d = mlflow_spool.claim(tmp_path / "spool")
    mlflow_spool.SpoolWriter(d, {"stage": "render"}, {})  # never ends
    logger = SpoolLogger(client, exp_id, d)
    logger.poll()
    assert [r.info.status for r in _runs(client, exp_id)] == ["RUNNING"]
    logger.poll(final=True)
    assert [r.info.status for r in _runs(client, exp_id)] == ["FAILED"]
    assert list(d.glob("*.jsonl*")) == []


def test_a_failing_job_ends_failed(store, default_params, tmp_path, monkeypatch):
    client, exp_id = store
    d = mlflow_spool.claim(tmp_path / "spool")
    monkeypatch.setenv(SPOOL_ENV, str(d))
    with pytest.raises(RuntimeError, match="boom"):
        with tracking.stage_run(default_params, "vo", "Si-Ran", "synth-kitti", {}):
            raise RuntimeError("boom")
    SpoolLogger(client, exp_id, d).poll()
    assert [r.info.status for r in _runs(client, exp_id)] == ["FAILED"]


def test_the_thread_logs_while_jobs_run_and_stop_drains(store, tmp_path):
    client, exp_id = store
    d = mlflow_spool.claim(tmp_path / "spool")
    logger = SpoolLogger(client, exp_id, d)
    logger.start(interval_s=0.05)
    w = mlflow_spool.SpoolWriter(d, {"stage": "render"}, {})
    deadline = time.time() + 30
    while not _runs(client, exp_id) and time.time() < deadline:
        time.sleep(0.05)
    assert [r.info.status for r in _runs(client, exp_id)] == ["RUNNING"], "the run shows while its job runs"
    w.metrics([("frames", 3.0, 1000, 0)])
    w.end("FINISHED")
    logger.stop()
    (r,) = _runs(client, exp_id)
    assert r.info.status == "FINISHED" and r.data.metrics == {"frames": 3.0}


def test_a_bad_spool_file_is_kept_and_named_and_the_others_still_land(store, tmp_path, capsys):
    client, exp_id = store
    d = mlflow_spool.claim(tmp_path / "spool")
    (d / "a.jsonl").write_text(json.dumps({"event": "end", "time": 1, "status": "FINISHED"}) + "\n")
    (d / "b.jsonl").write_text("not json\n")
    w = mlflow_spool.SpoolWriter(d, {"stage": "render"}, {})
    w.end("FINISHED")
    logger = SpoolLogger(client, exp_id, d)
    logger.poll()
    assert "before the run's start" in logger.failed[d / "a.jsonl"] and "not JSON" in logger.failed[d / "b.jsonl"]
    assert [r.info.status for r in _runs(client, exp_id)] == ["FINISHED"]
    logger.poll(final=True)
    out = capsys.readouterr().out
    assert f"{d / 'a.jsonl'} was not logged" in out and f"{d / 'b.jsonl'} was not logged" in out
    assert (d / "a.jsonl").is_file() and (d / "b.jsonl").is_file(), "nothing is deleted that was not logged"
    with pytest.raises(FileNotFoundError, match=SPOOL_ENV):
        mlflow_spool.SpoolWriter(tmp_path / "missing", {}, {})


def test_the_pipeline_run_spools_its_jobs_and_logs_what_a_dead_pipeline_left(store, default_params, tmp_path):
    client, exp_id = store
    # A pipeline that died: its folder's owner is a process that has exited.
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    left = tmp_path / ".mlflow-spool" / "old"
    left.mkdir(parents=True)
    (left / mlflow_spool.OWNER_FILE).write_text(json.dumps({"pid": int(dead.stdout), "host": os.uname().nodename}))
    w = mlflow_spool.SpoolWriter(left, {"stage": "render", "mlflow.runName": "render/left"}, {})
    w.end("FINISHED")
    assert mlflow_spool.orphaned(tmp_path / ".mlflow-spool") == [left]

    parent = tracking.start_pipeline_run(default_params, ["-c2"])
    try:
        assert not left.exists(), "the dead pipeline's runs are logged and its folder removed"
        d = os.environ[SPOOL_ENV]
        assert mlflow_spool.orphaned(tmp_path / ".mlflow-spool") == [], "a live pipeline's folder is not orphaned"
        with tracking.stage_run(default_params, "evaluate", "Si-Ran", "synth-kitti", {}) as run:
            assert isinstance(run, tracking.SpooledRun)
            run.log_metrics({"x": 1.0})
        with tracking.stage_run(default_params, "summary", "all", "all", {}, spool=False) as run:
            assert isinstance(run, tracking.StageRun), "the summary (it moves model aliases) talks to the store"
    finally:
        tracking.end_pipeline_run(True)
    assert SPOOL_ENV not in os.environ and not os.path.exists(d)
    runs = {r.data.tags["stage"]: r for r in _runs(client, exp_id)}
    assert runs["render"].info.status == "FINISHED"
    assert runs["evaluate"].data.metrics == {"x": 1.0} and runs["evaluate"].data.tags["mlflow.parentRunId"] == parent
    assert runs["pipeline"].info.status == "FINISHED"


def test_a_spooled_registration_registers_what_the_job_trained_as_a_direct_one_does(store, default_params, tmp_path, monkeypatch):
    from deepfepe.registry import POSE_MODEL, log_and_register, model_files

    client, exp_id = store
    ckpt = tmp_path / "best.pt"
    spec = {"kind": "pose", "variant": "Si-Df-f", "profile": "default"}
    ckpt.write_bytes(b"weights of seed 0")
    with tracking.stage_run(default_params, "pe_train", "Si-Df-f", "synth-kitti", {}) as run:
        assert isinstance(run, tracking.StageRun)
        assert log_and_register(run.client, run.run_id, POSE_MODEL, {**spec, "seed": "0"}, default_params, {"deepf": ckpt},
                                ["default-Si-Df-f-seed0"]) == "1"
    d = mlflow_spool.claim(tmp_path / "spool")
    monkeypatch.setenv(SPOOL_ENV, str(d))
    assert tracking.wait_for_spool(timeout_s=0.0), "nothing spooled: nothing to wait for"
    ckpt.write_bytes(b"weights of seed 1")
    with tracking.stage_run(default_params, "pe_train", "Si-Df-f", "synth-kitti", {}, extra_tags={"seed": "1"}) as run:
        assert isinstance(run, tracking.SpooledRun)
        assert run.register_model(POSE_MODEL, {**spec, "seed": "1"}, default_params, {"deepf": ckpt}, ["default-Si-Df-f-seed1"]) is None
    ckpt.write_bytes(b"overwritten after the job")  # what is registered is what the job had
    with tracking.stage_run(default_params, "evaluate", "Si-Df-f", "synth-kitti", {}) as other:
        other.log_metrics({"x": 1.0})
    spooled = mlflow_spool.pending(d, tracking.TRAINING_STAGES)
    assert len(spooled) == 1 and len(mlflow_spool.pending(d, frozenset({"evaluate"}))) == 1
    assert len(list(d.glob("*.deepf.pt"))) == 1
    assert not tracking.wait_for_spool(timeout_s=0.0), "a training run is still to be logged"
    without = SpoolLogger(client, exp_id, d, tracking._retry)
    without.poll()
    assert spooled[0] in without.failed, "a logger given no register function keeps the file"
    SpoolLogger(client, exp_id, d, tracking._retry, log_and_register).poll()
    assert mlflow_spool.pending(d, tracking.TRAINING_STAGES) == [] and tracking.wait_for_spool(timeout_s=0.0)
    assert list(d.glob("*.pt")) == [], "the checkpoint copies go once registered"
    direct_spec, direct_params, direct_files = model_files(f"models:/{POSE_MODEL}@default-Si-Df-f-seed0")
    s_spec, s_params, s_files = model_files(f"models:/{POSE_MODEL}@default-Si-Df-f-seed1")
    assert direct_files["deepf"].read_bytes() == b"weights of seed 0"
    assert s_files["deepf"].read_bytes() == b"weights of seed 1"
    assert s_spec == {**spec, "seed": "1"} and s_params == direct_params
    mv = client.get_model_version_by_alias(POSE_MODEL, "default-Si-Df-f-seed1")
    runs = {r.info.run_id: r for r in _runs(client, exp_id)}
    assert str(mv.version) == "2" and runs[mv.run_id].data.tags["seed"] == "1" and runs[mv.run_id].info.status == "FINISHED"


def test_a_spooling_job_never_imports_mlflow(tmp_path):
    d = mlflow_spool.claim(tmp_path / "spool")
    code = textwrap.dedent("""
        import sys
        from deepfepe import tracking
        with tracking.stage_run({"profile": "default"}, "vo", "Si-Ran", "synth-kitti", {"a": 1}) as run:
            run.log_metrics({"x": 1.0})
        assert "mlflow" not in sys.modules, sorted(m for m in sys.modules if m.startswith("mlflow"))
    """)
    env = {**os.environ, SPOOL_ENV: str(d)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    (f,) = d.glob("*.jsonl")
    assert [json.loads(line)["event"] for line in f.read_text().splitlines()] == ["start", "metrics", "end"]
