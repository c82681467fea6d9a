"""The one place that talks to MLflow: opening runs for stages, and listing them.

Store: ``MLFLOW_TRACKING_URI`` when set (a team server), else ``sqlite:///<repo>/mlflow.db`` with
an absolute path, so jobs started from any directory find the same store. The repository root is
``DEEPFEPE_ROOT`` (the Snakefile exports it) or the nearest folder above the working directory
that holds a Snakefile. Experiment: ``deepfepe``. The database and experiment are created once,
by the ``mlflow_init`` rule, before parallel jobs start; SQLite "database is locked" errors from
concurrent jobs are retried.
"""
from __future__ import annotations

import os
import random
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence, TypeVar

EXPERIMENT = "deepfepe"
T = TypeVar("T")

os.environ.setdefault("MLFLOW_DISABLE_TELEMETRY", "true")


def repo_root() -> Path:
    """The project root: DEEPFEPE_ROOT, else the nearest ancestor of the cwd with a Snakefile."""
    env = os.environ.get("DEEPFEPE_ROOT")
    if env:
        return Path(env).resolve()
    here = Path.cwd().resolve()
    for d in (here, *here.parents):
        if (d / "Snakefile").is_file():
            return d
    return here


def tracking_uri() -> str:
    """MLFLOW_TRACKING_URI if set, else the SQLite store at the repository root (absolute)."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{repo_root() / 'mlflow.db'}"


def store_description() -> str:
    """The store as written into tracked files: ``mlflow.db`` (relative to the project root) for the
    default SQLite store, so a clone at another path records the same text; otherwise the URI."""
    uri = tracking_uri()
    return "mlflow.db" if uri == f"sqlite:///{repo_root() / 'mlflow.db'}" else uri


def runs_page(experiment_id: str, port: int = 5000) -> str:
    """The URL of the experiment's runs table in a local ``mlflow ui`` (MLflow 3 otherwise opens
    an experiment on its GenAI traces page)."""
    return f"http://127.0.0.1:{port}/#/experiments/{experiment_id}/runs"


def ui_hint(init_file: str | Path) -> str:
    """Two lines for the end of a pipeline run: how to start the UI and where its runs are.
    Reads the ``mlflow_init`` marker (no MLflow import: it runs in Snakemake's process)."""
    import json

    exp_id = json.loads(Path(init_file).read_text())["experiment_id"]
    uri = tracking_uri()
    if uri.startswith("sqlite:///"):
        start = f"mlflow ui --backend-store-uri {uri} --port 5000"
        return f"MLflow runs: {start}\n  then open {runs_page(exp_id)}"
    return f"MLflow runs: {uri.rstrip('/')}/#/experiments/{exp_id}/runs"


def _retry(fn: Callable[[], T], attempts: int = 30) -> T:
    """Run ``fn``, retrying while SQLite reports a lock held by a concurrent job."""
    for k in range(attempts):
        try:
            return fn()
        except Exception as exc:  # MLflow wraps the SQLAlchemy error in its own exception types
            if "locked" not in str(exc).lower() or k == attempts - 1:
                raise
            time.sleep(0.2 + random.random() * 0.5)
    raise AssertionError("unreachable")


def _client():
    import mlflow
    from mlflow.tracking import MlflowClient

    mlflow.set_tracking_uri(tracking_uri())
    return MlflowClient(tracking_uri())


def init_store() -> str:
    """Create the store (schema migrations) and the experiment if missing; return the experiment id."""
    client = _client()

    # With the default SQLite store, artifacts go to <repo>/mlruns (absolute, like the database).
    location = None if os.environ.get("MLFLOW_TRACKING_URI") else (repo_root() / "mlruns").as_uri()

    def get_or_create() -> str:
        exp = client.get_experiment_by_name(EXPERIMENT)
        return exp.experiment_id if exp else client.create_experiment(EXPERIMENT, artifact_location=location)

    return _retry(get_or_create)


def git_commit(root: Path | None = None) -> str:
    """HEAD of the repository (with '-dirty' when tracked files changed), or 'unknown'."""
    root = root or repo_root()
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True, timeout=10)
        if head.returncode != 0:
            return "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root, capture_output=True, text=True, timeout=10)
        return head.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def environment() -> dict[str, str]:
    """What a run ran in, as MLflow tags: ``env.python``, ``env.platform`` and ``env.<package>`` for
    deepfepe and every package it declares (its test extra excepted), with the installed versions
    (those the lock file pins when installed from it)."""
    import platform
    import re
    from importlib.metadata import PackageNotFoundError, requires, version

    out = {"env.python": platform.python_version(), "env.platform": platform.platform()}
    try:
        declared = requires("deepfepe") or []
        out["env.deepfepe"] = version("deepfepe")
    except PackageNotFoundError:  # a source tree that was never installed
        return out
    for req in declared:
        if "extra ==" in req:
            continue
        name = re.match(r"[A-Za-z0-9_.\-]+", req).group(0)
        try:
            out[f"env.{name.lower()}"] = version(name)
        except PackageNotFoundError:
            out[f"env.{name.lower()}"] = "missing"
    return out


def flatten(values: Mapping[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested parameters as MLflow params: dotted keys, lists and scalars as strings."""
    out: dict[str, str] = {}
    for k, v in values.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping) and v:
            out.update(flatten(v, key + "."))
        else:
            out[key] = str(v)[:6000]
    return out


class _Run:
    """What a job's run offers the stage code; subclasses say where (metric, value, time, step) rows go."""

    def log_metrics(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log scalar metrics (keys may be nested dicts: flattened with dots)."""
        self.log_metric_rows([(metrics, step or 0)])

    def log_metric_rows(self, rows: list[tuple[Mapping[str, float], int]]) -> None:
        """Log many (metrics, step) rows in as few store transactions (or spool lines) as possible."""
        now = int(time.time() * 1000)
        self._write_rows([(k, v, now, int(step)) for metrics, step in rows for k, v in numeric_items(metrics)])

    def step_logger(self, flush_every: int = 50) -> "StepLogger":
        """A per-step metrics logger that writes every ``flush_every`` steps (one SQLite transaction each)."""
        return StepLogger(self, flush_every)

    def _write_rows(self, rows: list[tuple[str, float, int, int]]) -> None:
        raise NotImplementedError


class StageRun(_Run):
    """An open MLflow run of one (stage, variant, domain) job."""

    def __init__(self, client, run_id: str):
        self.client = client
        self.run_id = run_id

    def _write_rows(self, rows: list[tuple[str, float, int, int]]) -> None:
        from mlflow.entities import Metric

        batch = [Metric(k, v, t, s) for k, v, t, s in rows]
        for i in range(0, len(batch), 900):
            _retry(lambda: self.client.log_batch(self.run_id, metrics=batch[i : i + 900]))

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        _retry(lambda: self.client.log_artifact(self.run_id, str(path), artifact_path))

    def end(self, status: str) -> None:
        _retry(lambda: self.client.set_terminated(self.run_id, status))


class SpooledRun(_Run):
    """A run written to the pipeline's spool folder (:mod:`deepfepe.mlflow_spool`), which the
    pipeline's process logs: what :class:`StageRun` offers, less ``client`` and ``run_id`` (the
    jobs that need those log to the store themselves)."""

    def __init__(self, spool_dir: str | Path, tags: Mapping[str, str], params: Mapping[str, str]):
        from deepfepe.mlflow_spool import SpoolWriter

        self.writer = SpoolWriter(spool_dir, tags, params)

    def _write_rows(self, rows: list[tuple[str, float, int, int]]) -> None:
        self.writer.metrics(rows)

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        self.writer.artifact(path, artifact_path)

    def register_model(self, name: str, spec: Mapping[str, Any], params: Mapping[str, Any],
                       checkpoints: Mapping[str, str | Path], aliases: list[str]) -> None:
        """Have the pipeline's process register the run's model (``deepfepe.registry.log_and_register``'s
        arguments, less the client and run), from copies of ``checkpoints`` made now."""
        self.writer.register(name, spec, params, checkpoints, aliases)

    def end(self, status: str) -> None:
        self.writer.end(status)


class StepLogger:
    """Callable ``(metrics, step)`` that buffers rows and logs them in batches; ``flush()`` at the end.

    Validation rows (keys starting ``val_``) are written at once, so the UI shows them while training runs.
    """

    def __init__(self, run: StageRun, flush_every: int):
        self.run, self.flush_every, self.rows = run, int(flush_every), []

    def __call__(self, metrics: Mapping[str, float], step: int) -> None:
        self.rows.append((dict(metrics), int(step)))
        if len(self.rows) >= self.flush_every or any(str(k).startswith("val_") for k in metrics):
            self.flush()

    def flush(self) -> None:
        if self.rows:
            self.run.log_metric_rows(self.rows)
            self.rows = []


def _is_number(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def numeric_items(metrics: Mapping[str, Any]) -> list[tuple[str, float]]:
    """The scalar metrics of a (nested) dict as (dotted key, float); non-numbers are dropped."""
    return [(k, float(v)) for k, v in flatten(metrics).items() if _is_number(v)]


# The id of the open MLflow run of the pipeline invocation (Snakemake's onstart sets it; the jobs
# it starts inherit it and nest their runs under it).
PIPELINE_RUN_ENV = "DEEPFEPE_PIPELINE_RUN"


def start_pipeline_run(params: Mapping[str, Any], argv: Sequence[str], register: Callable[..., Any] | None = None) -> str:
    """Open the parent run of one pipeline invocation (``snakemake <argv>``) and export its id in
    ``DEEPFEPE_PIPELINE_RUN``, so every job run started from this process is nested under it.
    Also creates the store and the experiment, before any job runs.

    ``register``: how the spool logger registers the training jobs' models
    (:func:`deepfepe.registry.log_and_register`, which the workflow passes: a job's own code never
    depends on the registry through this module)."""
    client = _client()
    exp_id = init_store()
    profile = str(params["profile"])
    tags = {"stage": "pipeline", "variant": "all", "domain": "all", "profile": profile,
            "mlflow.source.git.commit": git_commit(), "mlflow.source.name": "snakemake", "mlflow.source.type": "LOCAL",
            "mlflow.runName": f"pipeline/{profile}/{time.strftime('%Y-%m-%d %H:%M:%S')}", **environment()}
    run_id = _retry(lambda: client.create_run(exp_id, tags=tags)).info.run_id
    from mlflow.entities import Param

    _retry(lambda: client.log_batch(run_id, params=[Param("snakemake_args", " ".join(argv)[:6000] or "(none)")]))
    os.environ[PIPELINE_RUN_ENV] = run_id
    _start_spool(client, exp_id, run_id, register)
    return run_id


# The spool logger of this process's pipeline run (deepfepe.mlflow_spool), or None.
_SPOOL_LOGGER = None


def spool_root() -> Path:
    """Where pipeline runs keep their spool folders, one per run: ``<repo>/.mlflow-spool``."""
    return repo_root() / ".mlflow-spool"


def _start_spool(client, exp_id: str, run_id: str, register: Callable[..., Any] | None) -> None:
    """Log what pipelines that died left in their spool folders, then open this run's folder,
    export it to the jobs (``DEEPFEPE_MLFLOW_SPOOL``) and start logging it."""
    global _SPOOL_LOGGER
    from deepfepe import mlflow_spool

    for d in mlflow_spool.orphaned(spool_root()):
        n = mlflow_spool.SpoolLogger(client, exp_id, d, _retry, register).poll(final=True)
        print(f"MLflow: logged {n} event(s) an earlier pipeline left in {d}")
        _remove_spool_dir(d)
    d = mlflow_spool.claim(spool_root() / run_id)
    _SPOOL_LOGGER = mlflow_spool.SpoolLogger(client, exp_id, d, _retry, register)
    _SPOOL_LOGGER.start()
    os.environ[mlflow_spool.SPOOL_ENV] = str(d)


def _remove_spool_dir(d: Path) -> None:
    """Remove a drained spool folder (its owner file; anything else left stays, with the folder)."""
    from deepfepe.mlflow_spool import OWNER_FILE

    (d / OWNER_FILE).unlink(missing_ok=True)
    try:
        d.rmdir()
    except OSError:
        pass


def stop_spool() -> None:
    """Log everything left in this process's spool folder and stop its logger (nothing when none runs)."""
    global _SPOOL_LOGGER
    from deepfepe.mlflow_spool import SPOOL_ENV

    if _SPOOL_LOGGER is None:
        return
    logger, _SPOOL_LOGGER = _SPOOL_LOGGER, None
    os.environ.pop(SPOOL_ENV, None)
    logger.stop()
    _remove_spool_dir(logger.dir)


# The stages whose runs register models and whose metric histories the reports read.
TRAINING_STAGES = frozenset({"magicpoint", "superpoint", "pe_train", "e2e_train"})


def wait_for_spool(stages: frozenset[str] = TRAINING_STAGES, timeout_s: float = 300.0) -> bool:
    """In a pipeline run, wait until the pipeline's process has logged every spooled run of
    ``stages`` (their registered models and metric histories are then in the store); True when
    nothing is left, False (with a warning) when some still are after ``timeout_s``. Outside a
    pipeline run (no spool) there is nothing to wait for."""
    from deepfepe.mlflow_spool import SPOOL_ENV, pending

    d = os.environ.get(SPOOL_ENV)
    if not d or not Path(d).is_dir():
        return True
    deadline = time.monotonic() + timeout_s
    while True:
        left = pending(d, stages)
        if not left:
            return True
        if time.monotonic() > deadline:
            print(f"warning: after {timeout_s:.0f} s the pipeline's MLflow logger still has {len(left)} training run(s) "
                  f"to log ({', '.join(f.name for f in left)}); reading the store without them", file=sys.stderr)
            return False
        time.sleep(0.2)


def end_pipeline_run(ok: bool) -> None:
    """Log what the jobs left in the spool, then mark this process's pipeline run FINISHED or
    FAILED (nothing when none was opened)."""
    stop_spool()
    run_id = os.environ.get(PIPELINE_RUN_ENV)
    if run_id:
        _retry(lambda: _client().set_terminated(run_id, "FINISHED" if ok else "FAILED"))


@contextmanager
def stage_run(params: Mapping[str, Any], stage: str, variant: str, domain: str, logged_params: Mapping[str, Any],
              extra_tags: Mapping[str, str] | None = None, spool: bool = True) -> Iterator[StageRun]:
    """Open a new run tagged variant / stage / domain / profile, with MLflow's standard source tags
    (``mlflow.source.git.commit``, ``mlflow.source.name``) and the environment (:func:`environment`).

    Args:
        params: the validated parameters (for the profile tag).
        logged_params: the stage's parameters ({dotted key: value}), flattened into MLflow params.
        extra_tags: the job's other wildcards (seed, sequence, split, features); a seed also goes
            into the run name, ``<stage>/<variant>/<domain>[/seed<s>]``.
    The run ends FINISHED when the block succeeds and FAILED when it raises, so a crashed job
    never leaves a run that looks complete. Every call makes a new run (reruns never overwrite).

    ``spool``: inside a pipeline run (``DEEPFEPE_MLFLOW_SPOOL`` set), write the run to the spool
    for the pipeline's process to log (:mod:`deepfepe.mlflow_spool`; the job then never imports
    MLflow), model registrations included. A job that needs the store itself (the summary moves
    model aliases) passes False.
    """
    from deepfepe.mlflow_spool import SPOOL_ENV

    extra = dict(extra_tags or {})
    name = f"{stage}/{variant}/{domain}" + (f"/seed{extra['seed']}" if extra.get("seed") not in (None, "") else "")
    tags = {"variant": variant, "stage": stage, "domain": domain, "profile": str(params["profile"]),
            "mlflow.source.git.commit": git_commit(), "mlflow.source.name": f"deepfepe {stage.replace('_', '-')}",
            "mlflow.source.type": "LOCAL", "mlflow.runName": name, **environment(), **extra}
    if os.environ.get(PIPELINE_RUN_ENV):
        tags["mlflow.parentRunId"] = os.environ[PIPELINE_RUN_ENV]
    flat = flatten(logged_params)
    run = SpooledRun(os.environ[SPOOL_ENV], tags, flat) if spool and os.environ.get(SPOOL_ENV) else _open_run(tags, flat)
    try:
        yield run
    except BaseException:
        run.end("FAILED")
        raise
    run.end("FINISHED")


def _open_run(tags: Mapping[str, str], params: Mapping[str, str]) -> StageRun:
    """A new run in the store with ``tags`` and ``params`` (flat strings)."""
    from mlflow.entities import Param

    client = _client()
    exp_id = init_store()
    run_id = _retry(lambda: client.create_run(exp_id, tags=dict(tags))).info.run_id
    batch = [Param(k, v) for k, v in params.items()]
    for i in range(0, len(batch), 90):
        _retry(lambda: client.log_batch(run_id, params=batch[i : i + 90]))
    return StageRun(client, run_id)


def latest_runs(stage: str | None = None) -> list[dict[str, Any]]:
    """The newest finished run per job (stage, variant, domain, sequence / split) and profile."""
    client = _client()
    exp = _retry(lambda: client.get_experiment_by_name(EXPERIMENT))
    if exp is None:
        return []
    query = "attributes.status = 'FINISHED'" + (f" and tags.stage = '{stage}'" if stage else "")
    runs = _retry(lambda: client.search_runs([exp.experiment_id], query, order_by=["attributes.start_time DESC"], max_results=5000))
    seen: dict[tuple[str, ...], dict[str, Any]] = {}
    for r in runs:
        t = r.data.tags
        # A job is (stage, variant, domain) plus, for data stages, its sequence / split.
        key = tuple(t.get(k, "") for k in ("stage", "variant", "domain", "seq", "split", "profile", "seed"))
        if key not in seen:
            seen[key] = {"stage": key[0], "variant": key[1], "domain": key[2], "seq": key[3], "split": key[4], "profile": key[5],
                         "run_id": r.info.run_id, "start_time": r.info.start_time, "metrics": dict(r.data.metrics)}
    return sorted(seen.values(), key=lambda d: (d["profile"], d["stage"], d["variant"], d["domain"], d["seq"], d["split"]))


def metric_history(stage: str, variant: str, key: str, profile: str, seed: str | None = None) -> list[tuple[int, float]]:
    """(step, value) of one metric of the newest finished run of (stage, variant, profile[, seed]); [] when none."""
    client = _client()
    exp = _retry(lambda: client.get_experiment_by_name(EXPERIMENT))
    if exp is None:
        return []
    query = (f"attributes.status = 'FINISHED' and tags.stage = '{stage}' and tags.variant = '{variant}' "
             f"and tags.profile = '{profile}'" + (f" and tags.seed = '{seed}'" if seed is not None else ""))
    runs = _retry(lambda: client.search_runs([exp.experiment_id], query, order_by=["attributes.start_time DESC"], max_results=1))
    if not runs:
        return []
    hist = _retry(lambda: client.get_metric_history(runs[0].info.run_id, key))
    return sorted((int(m.step), float(m.value)) for m in hist)
