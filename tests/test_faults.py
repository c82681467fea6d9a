"""Faults during a pipeline run, on a copy of the ci-profile run: a training job killed with
SIGKILL resumes from its checkpoint to the same result as the uninterrupted run, and Snakemake
interrupted during a stage completes on the next run without manual cleanup and without taking a
half-written file as finished."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import psutil
import pytest
import torch

pytestmark = pytest.mark.slow

CI = ("--configfile", "workflow/params/ci.yaml")


def _copy_run(ci_run: Path, dst: Path) -> Path:
    """The finished ci run (project files, data, Snakemake metadata, MLflow store), copied with
    modification times so that Snakemake sees it as up to date; without git and DVC (the DVC test
    covers those), so reruns here do not also record dvc.lock."""
    shutil.copytree(ci_run, dst, symlinks=True, ignore=shutil.ignore_patterns(".git", ".dvc", "dvc.lock"))
    return dst


class Snake(subprocess.Popen):
    """A background `snakemake -c2` whose output goes to a file (a full pipe would block it)."""

    def output(self) -> str:
        return self.log.read_text(errors="replace")


def _start(work: Path, *targets: str) -> Snake:
    from tests.pipeline import env

    cmd = [sys.executable, "-m", "snakemake", "-c2", *targets, *CI]
    log = work / f"snakemake-{time.monotonic_ns()}.out"
    with open(log, "w") as f:
        # Ctrl-C as at a terminal, even when pytest itself was started in the background (`cmd &`
        # leaves SIGINT ignored, and an ignored signal stays ignored across exec).
        p = Snake(cmd, cwd=work, env=env(), stdout=f, stderr=subprocess.STDOUT, start_new_session=True,
                  preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    p.log = log
    return p


def _stage_processes(snake: Snake, stage: str) -> list[psutil.Process]:
    """The running `deepfepe <stage>` processes under this Snakemake."""
    try:
        kids = psutil.Process(snake.pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    out = []
    for p in kids:
        try:
            cmd = p.cmdline()
        except psutil.Error:
            continue
        if any(Path(c).name == "deepfepe" for c in cmd[:2]) and stage in cmd:
            out.append(p)
    return out


def _wait_for(cond, snake: Snake, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return
        if snake.poll() is not None:
            raise AssertionError(f"snakemake ended before {what}:\n{snake.output()[-3000:]}")
        time.sleep(0.02)
    snake.kill()
    raise AssertionError(f"timed out waiting for {what}")


def _rerun(work: Path, *targets: str) -> str:
    from tests.pipeline import snakemake

    r = snakemake(work, *targets, *CI)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    return r.stdout + r.stderr


def _state(path: Path) -> dict[str, torch.Tensor]:
    return torch.load(path, map_location="cpu", weights_only=True)["model"]


# (stage command, its output folder in the ci run, the files to compare)
TRAINING = [
    ("magicpoint", "data/ci/fe/magicpoint", ("best.pt", "metrics.json")),
    ("superpoint", "data/ci/fe/superpoint", ("best.pt", "metrics.json")),
    ("pe-train", "data/ci/pe/Sp-Df-f/seed0", ("best.pt", "metrics.json")),
    ("e2e-train", "data/ci/e2e/Sp-Df-fp-end/seed0", ("superpoint.pt", "deepf.pt", "metrics.json")),
]


@pytest.mark.parametrize("stage, folder, files", TRAINING, ids=[t[0] for t in TRAINING])
def test_killed_training_job_resumes_to_the_uninterrupted_result(ci_run, tmp_path, stage, folder, files):
    """SIGKILL the job once its first checkpoint is written; Snakemake reports the failure, and
    the next `snakemake` resumes from last.pt and ends with the uninterrupted run's weights and
    metrics (same seed, CPU)."""
    work = _copy_run(ci_run, tmp_path / "run")
    out = work / folder
    targets = [str(Path(folder) / f) for f in files]
    for f in out.iterdir():
        if f.is_file():
            f.unlink()  # the job's outputs and checkpoints: Snakemake will run it again
    snake = _start(work, *targets)
    _wait_for(lambda: (out / "last.pt").is_file(), snake, 600, f"{folder}/last.pt")
    procs = _stage_processes(snake, stage)
    assert procs, f"no running `deepfepe {stage}` process under snakemake"
    for p in procs:
        p.send_signal(signal.SIGKILL)
    assert not (out / files[-1]).exists(), "the job finished before it could be killed"
    snake.wait(timeout=300)
    assert snake.returncode != 0, snake.output()[-2000:]
    assert (out / "last.pt").is_file()
    t_rerun = time.time()
    _rerun(work, *targets)
    logs = [p.read_text(errors="replace") for p in (work / "data/ci/logs").rglob("*.log") if p.stat().st_mtime >= t_rerun - 1]
    assert any("resuming at step" in text for text in logs), "the rerun did not resume from the checkpoint"
    for f in files:
        if f.endswith(".json"):
            got, want = json.loads((out / f).read_text()), json.loads((ci_run / folder / f).read_text())
            assert got == want, f
        else:
            a, b = _state(out / f), _state(ci_run / folder / f)
            assert a.keys() == b.keys()
            assert all(torch.equal(a[k], b[k]) for k in a), f


def _same_files(a: Path, b: Path) -> None:
    """Two outputs hold the same data: HDF5 datasets equal, other files (and folders' files) byte-equal."""
    if a.is_dir():
        names = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
        assert names == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file()) and names
        for n in names:
            assert (a / n).read_bytes() == (b / n).read_bytes(), n
    elif a.suffix == ".h5":
        with h5py.File(a) as x, h5py.File(b) as y:
            assert sorted(x) == sorted(y)
            for k in x:
                assert np.array_equal(x[k][()], y[k][()]), k
    else:
        assert a.read_bytes() == b.read_bytes()


# (stage command, the outputs of one job, the output whose temporary file shows the job is writing)
INTERRUPTED = [
    ("render", ("data/ci/scenes/synth-kitti/sequences/09", "data/ci/scenes/synth-kitti/poses/09.txt"), 0),
    ("cache", ("data/ci/cache/superpoint/synth-kitti/test.h5",), 0),
]


@pytest.mark.parametrize("stage, outputs, watched", INTERRUPTED, ids=[t[0] for t in INTERRUPTED])
def test_interrupted_snakemake_completes_on_rerun_without_cleanup(ci_run, tmp_path, stage, outputs, watched):
    """Ctrl-C (SIGINT to Snakemake and its jobs) while a job writes (rendered images, an HDF5
    cache): nothing is left under the outputs' names, no temporary file stays behind, and a plain
    rerun finishes with the same files as the uninterrupted run."""
    work = _copy_run(ci_run, tmp_path / "run")
    for o in outputs:
        (shutil.rmtree if (work / o).is_dir() else Path.unlink)(work / o)
    out = Path(outputs[watched])
    folder = (work / out).parent
    writing = lambda: any(p.name.startswith(f".{out.name}") and "tmp" in p.name for p in folder.iterdir())
    snake = _start(work, *outputs)
    _wait_for(lambda: folder.is_dir() and writing() and _stage_processes(snake, stage), snake, 300, f"the {stage} job to start writing")
    time.sleep(1.0)
    assert not (work / out).exists(), f"the {stage} job finished before the interrupt"
    os.killpg(snake.pid, signal.SIGINT)  # Ctrl-C reaches Snakemake and its jobs
    snake.wait(timeout=300)
    assert snake.returncode != 0, snake.output()[-2000:]
    assert not any((work / o).exists() for o in outputs), "a half-written output was left under its final name"
    assert not writing(), "the interrupted job left its temporary file"
    _rerun(work, *outputs)
    for o in outputs:
        _same_files(work / o, ci_run / o)


def test_rerun_while_the_mlflow_ui_is_open_loses_and_duplicates_no_run(ci_run, tmp_path):
    """Two evaluation jobs rerun in parallel (-c2) while `mlflow ui` serves the same store and is
    queried: each job adds exactly one finished run, and every earlier run is still there once."""
    from tests.pipeline import mlflow_ui

    work = _copy_run(ci_run, tmp_path / "run")
    targets = [f"data/ci/eval/Si-MAGSAC/{d}/seed0/metrics.json" for d in ("synth-kitti", "synth-apollo")]

    def runs(api, exp_id: str) -> list[tuple]:
        out, token = [], None
        while True:
            body = {"experiment_ids": [exp_id], "max_results": 1000, **({"page_token": token} if token else {})}
            page = api("runs/search", body)
            for r in page.get("runs", []):
                tags = {t["key"]: t["value"] for t in r["data"]["tags"]}
                out.append((r["info"]["run_id"], r["info"]["status"], tags["stage"], tags["variant"], tags["domain"]))
            token = page.get("next_page_token")
            if not token:
                return out

    with mlflow_ui(work / "mlflow.db", work) as api:
        exp_id = api("experiments/get-by-name?experiment_name=deepfepe")["experiment"]["experiment_id"]
        before = runs(api, exp_id)
        snake = _start(work, *targets, "--forcerun", "evaluate")
        polls, dropped = 0, 0
        while snake.poll() is None:  # the UI keeps reading the store while the jobs write to it
            try:
                runs(api, exp_id)
                polls += 1
            except OSError:  # a request the server dropped on a loaded machine; the store is checked below
                dropped += 1
            time.sleep(0.2)
        assert snake.returncode == 0, snake.output()[-3000:]
        after = runs(api, exp_id)  # the server still answers, and lists every run
    assert polls > 0 and polls >= dropped, (polls, dropped)
    assert len({r[0] for r in after}) == len(after)  # no run listed twice
    assert set(before) <= set(after)
    new = sorted(r[2:] for r in set(after) - set(before))
    # The rerun is one pipeline invocation: its own run, with the two jobs' runs nested under it.
    assert new == [("evaluate", "Si-MAGSAC", "synth-apollo"), ("evaluate", "Si-MAGSAC", "synth-kitti"), ("pipeline", "all", "all")]
    assert all(r[1] == "FINISHED" for r in set(after) - set(before))
    from mlflow.tracking import MlflowClient

    c = MlflowClient(f"sqlite:///{work / 'mlflow.db'}")
    (parent,) = [r[0] for r in set(after) - set(before) if r[2] == "pipeline"]
    assert all(c.get_run(r[0]).data.tags["mlflow.parentRunId"] == parent for r in set(after) - set(before) if r[2] == "evaluate")
