"""MLflow runs of a pipeline's short jobs, logged by the pipeline's own process.

Importing MLflow and opening its SQLite store costs a job about 2.5 s of CPU, more than many jobs
compute (an evaluation of a DeepF variant, a VO evaluation, a figure). Under ``snakemake`` the jobs
therefore do not talk to MLflow (the summary, which moves model aliases, aside): each appends its run, as JSON lines, to a
file of the spool folder that Snakemake's process exports in ``DEEPFEPE_MLFLOW_SPOOL``
(:func:`deepfepe.tracking.start_pipeline_run`). A thread of that process (:class:`SpoolLogger`),
which has MLflow open already, logs each line as it appears, so the UI shows a job's run while
it runs, with the job's own timestamps. The end of the pipeline drains what is left.

File format: one file per run, ``<spool>/<name>.jsonl``, one event per line:

- ``{"event": "start", "time": ms, "tags": {...}, "params": {...}}`` (first line);
- ``{"event": "metrics", "rows": [[key, value, ms, step], ...]}``;
- ``{"event": "artifact", "path": absolute file, "artifact_path": folder or null}``;
- ``{"event": "register", "name": registered model, "spec": {...}, "params": {...}, "checkpoints":
  {role: file}, "aliases": [...]}``: the run's model, registered with
  :func:`deepfepe.registry.log_and_register` from copies of its checkpoints that the job put beside
  its file (``<name>.<role>.pt``, removed once registered), so what is registered is what the job
  trained, whatever happens to its outputs afterwards;
- ``{"event": "end", "time": ms, "status": "FINISHED" | "FAILED"}`` (last line).

Only complete lines are read. The logger keeps its progress in ``<name>.state`` (the bytes read and
the MLflow run id, written atomically after every batch), so a pipeline process that dies and a
later one that drains the folder log no event twice. A run whose job died without its ``end`` line
is marked FAILED when the folder is drained for good. Without ``DEEPFEPE_MLFLOW_SPOOL`` (``dvc
repro``, a command run by hand, the tests' direct calls) a job logs to MLflow itself.
"""
from __future__ import annotations

import json
import os
import threading
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping

SPOOL_ENV = "DEEPFEPE_MLFLOW_SPOOL"
OWNER_FILE = "owner.json"  # {"pid", "host"} of the process that logs the folder


def now_ms() -> int:
    return int(time.time() * 1000)


class SpoolWriter:
    """The job side: one run's spool file (:class:`deepfepe.tracking.SpooledRun` writes through it).

    Args:
        spool_dir: the pipeline's spool folder (``DEEPFEPE_MLFLOW_SPOOL``).
        tags, params: the run's tags and flat parameters (strings), the ``start`` event.
    """

    def __init__(self, spool_dir: str | Path, tags: Mapping[str, str], params: Mapping[str, str]) -> None:
        d = Path(spool_dir)
        if not d.is_dir():
            raise FileNotFoundError(f"{SPOOL_ENV}={d}: no such folder (the pipeline process creates it)")
        self.path = d / f"{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}-{uuid.uuid4().hex[:8]}.jsonl"
        self._f = open(self.path, "a", encoding="utf-8")
        self.write({"event": "start", "time": now_ms(), "tags": dict(tags), "params": dict(params)})

    def write(self, event: Mapping[str, Any]) -> None:
        """Append one event as one line, flushed: the logger reads complete lines only."""
        self._f.write(json.dumps(event) + "\n")
        self._f.flush()

    def metrics(self, rows: list[tuple[str, float, int, int]]) -> None:
        """(key, value, timestamp ms, step) rows."""
        if rows:
            self.write({"event": "metrics", "rows": [list(r) for r in rows]})

    def artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        """A file to log when the event is read: it must still be there then (the jobs log their outputs)."""
        p = Path(path).resolve()
        if not p.is_file():
            raise FileNotFoundError(f"artifact {p}: no such file")
        self.write({"event": "artifact", "path": str(p), "artifact_path": artifact_path})

    def register(self, name: str, spec: Mapping[str, Any], params: Mapping[str, Any], checkpoints: Mapping[str, str | Path],
                 aliases: list[str]) -> None:
        """A model version of the run to register (:func:`deepfepe.registry.log_and_register`'s
        arguments); each checkpoint is copied beside the spool file now."""
        import shutil

        copies = {}
        for role, f in checkpoints.items():
            dst = self.path.with_name(f"{self.path.stem}.{role}.pt")
            tmp = dst.with_name(dst.name + ".tmp")
            shutil.copyfile(f, tmp)
            os.replace(tmp, dst)
            copies[role] = str(dst)
        self.write({"event": "register", "name": name, "spec": dict(spec), "params": json.loads(json.dumps(params, default=str)),
                    "checkpoints": copies, "aliases": list(aliases)})

    def end(self, status: str) -> None:
        self.write({"event": "end", "time": now_ms(), "status": status})
        self._f.close()


def pending(spool_dir: str | Path, stages: set[str] | frozenset[str]) -> list[Path]:
    """The spool files of runs of ``stages`` not yet logged to the end (a logged run's file is
    removed): what a job that reads those runs from the store waits for."""
    out = []
    for f in sorted(Path(spool_dir).glob("*.jsonl")):
        try:
            with open(f, encoding="utf-8") as fh:
                first = json.loads(fh.readline() or "{}")
        except (OSError, ValueError):
            continue  # removed meanwhile, or its first line not complete yet
        if first.get("tags", {}).get("stage") in stages:
            out.append(f)
    return out


def _read_state(path: Path) -> dict[str, Any]:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return {"offset": 0, "run_id": None}


def _write_state(path: Path, state: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(state))
    os.replace(tmp, path)


class SpoolLogger:
    """The pipeline side: logs the spool folder's runs to MLflow.

    Args:
        client: an ``MlflowClient`` of the project's store.
        experiment_id: the experiment the runs go to.
        spool_dir: the folder the jobs write to.
        retry: wraps each store call (``deepfepe.tracking._retry``: SQLite lock retries).
        register: ``(client, run_id, name, spec, params, checkpoints, aliases) -> version``, what
            logs a ``register`` event (:func:`deepfepe.registry.log_and_register`); a logger without
            one fails on such events (and keeps their file).
    """

    def __init__(self, client, experiment_id: str, spool_dir: str | Path, retry: Callable[[Callable[[], Any]], Any] | None = None,
                 register: Callable[..., Any] | None = None) -> None:
        self.client, self.experiment_id, self.dir = client, str(experiment_id), Path(spool_dir)
        self.register = register
        self.retry = retry or (lambda fn: fn())
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        # Files whose events could not be logged, with the reason: skipped until the final pass,
        # which tries them once more and leaves them in the folder if they still fail.
        self.failed: dict[Path, str] = {}

    # -- one pass over the folder

    def poll(self, final: bool = False) -> int:
        """Log every complete line not logged yet; return the number of events logged. A file whose
        ``end`` is logged is removed. ``final``: the jobs are over, so a run without an ``end``
        line (its job was killed) ends FAILED and its file is removed too.

        A file that cannot be logged (a line that is not a spool event, a store error that
        outlasts the retries) does not stop the others: it is recorded in :attr:`failed` and
        kept, with its progress, for a later pipeline or a person to look at."""
        n = 0
        for f in sorted(self.dir.glob("*.jsonl")):
            if f in self.failed and not final:
                continue
            try:
                n += self._poll_file(f, final)
                self.failed.pop(f, None)
            except Exception as exc:  # noqa: BLE001  one bad file must not lose the others' runs
                self.failed[f] = f"{type(exc).__name__}: {exc}"
        if final:
            for f, why in self.failed.items():
                print(f"warning: MLflow spool file {f} was not logged ({why}); it is kept")
        return n

    def _poll_file(self, f: Path, final: bool) -> int:
        state_file = f.with_name(f.name + ".state")
        state = _read_state(state_file)
        with open(f, "rb") as fh:
            fh.seek(int(state["offset"]))
            data = fh.read()
        complete = data[: data.rfind(b"\n") + 1]
        n, ended = 0, False
        offset = int(state["offset"])
        for line in complete.splitlines(keepends=True):
            try:
                ev = json.loads(line)
            except ValueError:
                raise ValueError(f"line at byte {offset} is not JSON: {line[:80]!r}") from None
            state["run_id"] = self._apply(ev, state.get("run_id"))
            offset += len(line)
            n += 1
            ended = ev["event"] == "end"
            # Progress after every event: a crash between events never logs one twice.
            _write_state(state_file, {"offset": offset, "run_id": state["run_id"]})
        if not ended and final:
            if state.get("run_id"):
                self.retry(lambda: self.client.set_terminated(state["run_id"], "FAILED", now_ms()))
            ended = True
        if ended:
            f.unlink()
            state_file.unlink(missing_ok=True)
        return n

    def _apply(self, ev: Mapping[str, Any], run_id: str | None) -> str | None:
        from mlflow.entities import Metric, Param

        kind = ev["event"]
        if kind == "start":
            run_id = self.retry(lambda: self.client.create_run(self.experiment_id, start_time=int(ev["time"]),
                                                               tags=ev["tags"])).info.run_id
            batch = [Param(k, v) for k, v in ev["params"].items()]
            for i in range(0, len(batch), 90):
                self.retry(lambda: self.client.log_batch(run_id, params=batch[i: i + 90]))
            return run_id
        if run_id is None:
            raise ValueError(f"spool event {kind!r} before the run's start event")
        if kind == "metrics":
            batch = [Metric(k, float(v), int(t), int(s)) for k, v, t, s in ev["rows"]]
            for i in range(0, len(batch), 900):
                self.retry(lambda: self.client.log_batch(run_id, metrics=batch[i: i + 900]))
        elif kind == "artifact":
            self.retry(lambda: self.client.log_artifact(run_id, ev["path"], ev["artifact_path"]))
        elif kind == "register":
            if self.register is None:
                raise ValueError("a register event, and this logger was given no register function")
            self.register(self.client, run_id, ev["name"], ev["spec"], ev["params"], ev["checkpoints"], ev["aliases"])
            for f in ev["checkpoints"].values():
                Path(f).unlink(missing_ok=True)
        elif kind == "end":
            self.retry(lambda: self.client.set_terminated(run_id, ev["status"], int(ev["time"])))
        else:
            raise ValueError(f"unknown spool event {kind!r}")
        return run_id

    # -- the background thread

    def start(self, interval_s: float = 0.5) -> None:
        """Poll the folder every ``interval_s`` seconds in a daemon thread until :meth:`stop`."""
        def loop() -> None:
            while not self._stop.wait(interval_s):
                self.poll()

        self._thread = threading.Thread(target=loop, name="deepfepe-mlflow-spool", daemon=True)
        self._thread.start()

    def stop(self) -> int:
        """Stop the thread, then log everything left (:meth:`poll` with ``final``); the number of
        events that took."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        return self.poll(final=True)


def claim(spool_dir: str | Path) -> Path:
    """Create ``spool_dir`` and mark this process as the one that logs it (``owner.json``)."""
    import socket

    d = Path(spool_dir)
    d.mkdir(parents=True, exist_ok=True)
    (d / OWNER_FILE).write_text(json.dumps({"pid": os.getpid(), "host": socket.gethostname()}))
    return d


def orphaned(spool_root: str | Path) -> list[Path]:
    """The folders under ``spool_root`` whose logging process (on this host) is gone: what a
    pipeline that died left unlogged."""
    import socket

    out = []
    root = Path(spool_root)
    if not root.is_dir():
        return out
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        try:
            owner = json.loads((d / OWNER_FILE).read_text())
        except (OSError, ValueError):
            owner = {}
        if owner.get("host") not in (None, socket.gethostname()):
            continue  # another machine's pipeline: not ours to judge
        pid = owner.get("pid")
        if pid is None or not _alive(int(pid)):
            out.append(d)
    return out


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
