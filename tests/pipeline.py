"""Helpers for tests that run the Snakemake pipeline in a temporary copy of the project."""
from __future__ import annotations

import html
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from contextlib import contextmanager
from pathlib import Path
from typing import Callable, Iterator

from tests.conftest import REPO

PROJECT_FILES = ("Snakefile", "params.yaml", "workflow", "dvc.yaml")


def env() -> dict[str, str]:
    """This environment without tracking overrides, with the venv's executables first, telemetry off,
    undeclared parameter reads failing the stage."""
    e = {k: v for k, v in os.environ.items() if k not in ("MLFLOW_TRACKING_URI", "DEEPFEPE_ROOT", "DEEPFEPE_FROM_DVC")}
    e["PATH"] = f"{Path(sys.executable).parent}{os.pathsep}{e.get('PATH', '')}"
    # A stage reading a parameter it does not declare fails the run (deepfepe/param_reads.py).
    e.update(DVC_NO_ANALYTICS="1", MLFLOW_DISABLE_TELEMETRY="true", DEEPFEPE_STRICT_PARAMS="1")
    return e


def git_env() -> dict[str, str]:
    """env() with a git identity, for commits in temporary checkouts."""
    who = {"NAME": "deepfepe tests", "EMAIL": "tests@deepfepe.invalid"}
    return {**env(), **{f"GIT_{role}_{k}": v for role in ("AUTHOR", "COMMITTER") for k, v in who.items()}}


def copy_project(dst: Path) -> Path:
    """The files a pipeline run needs (no data, no reports), copied into ``dst``."""
    dst.mkdir(parents=True, exist_ok=True)
    for name in PROJECT_FILES:
        src = REPO / name
        if src.is_dir():
            shutil.copytree(src, dst / name, symlinks=False)
        else:
            shutil.copy2(src, dst / name)
    return dst


def ci_checkout(dst: Path) -> Path:
    """A git + DVC checkout of the project in ``dst`` for the ci profile: every file git tracks or
    would track (tests and the default profile's dvc.lock excepted), and dvc.yaml generated for
    params.yaml + workflow/params/ci.yaml, committed. Snakemake's `onsuccess` then records its
    runs in dvc.lock, as in a user's checkout.

    An existing ``dst`` (a reused run, DEEPFEPE_TEST_CI_RUN) gets the current files and dvc.yaml,
    uncommitted.
    """
    fresh = not (dst / ".git").exists()
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=REPO, capture_output=True, text=True,
                           check=True).stdout.split()
    for f in files:
        # dvc.lock belongs to the default profile's dvc.yaml; the ci run records its own.
        if (REPO / f).is_file() and not f.startswith("tests/") and f != "dvc.lock":
            (dst / f).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(REPO / f, dst / f)
    e = git_env()
    steps = [["deepfepe", "dvc-yaml", "--configfile", "params.yaml", "workflow/params/ci.yaml"]]
    if fresh:
        # dvc exp commits through its own git library, which reads the repository's config.
        steps = [["git", "init", "-q"], ["git", "config", "user.name", "deepfepe tests"],
                 ["git", "config", "user.email", "tests@deepfepe.invalid"], *steps,
                 ["git", "add", "-A"], ["git", "commit", "-qm", "ci profile"]]
    for cmd in steps:
        r = subprocess.run(cmd, cwd=dst, env=e, capture_output=True, text=True, timeout=300)
        if r.returncode != 0:
            raise AssertionError(f"{' '.join(cmd)} failed in {dst}:\n{r.stdout[-2000:]}{r.stderr[-2000:]}")
    return dst


def snakemake(cwd: Path, *args: str) -> subprocess.CompletedProcess:
    """``snakemake -c2 <args>`` in ``cwd`` (output captured)."""
    cmd = [sys.executable, "-m", "snakemake", "-c2", *args]
    return subprocess.run(cmd, cwd=cwd, env=env(), capture_output=True, text=True, timeout=1500)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextmanager
def mlflow_ui(store: Path, cwd: Path) -> Iterator[Callable[[str, dict | None], dict]]:
    """The README's `mlflow ui` on ``store`` (an mlflow.db), on a free loopback port; yields
    ``api(path, body=None)`` for its REST API (GET without a body, POST with one)."""
    port = _free_port()
    cmd = [str(Path(sys.executable).parent / "mlflow"), "ui", "--backend-store-uri", f"sqlite:///{store}",
           "--host", "127.0.0.1", "--port", str(port)]
    proc = subprocess.Popen(cmd, cwd=cwd, env=env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(240):
            try:
                with urllib.request.urlopen(f"{base}/health", timeout=2) as r:
                    if r.status == 200:
                        break
            except OSError:
                time.sleep(0.5)
        else:
            raise AssertionError("mlflow ui did not start: " + proc.stderr.read1(4000).decode(errors="replace"))

        def api(path: str, body: dict | None = None) -> dict:
            data = None if body is None else json.dumps(body).encode()
            req = urllib.request.Request(f"{base}/api/2.0/mlflow/{path}", data=data, headers={"Content-Type": "application/json"})
            with urllib.request.urlopen(req, timeout=30) as r:
                return json.loads(r.read())

        api.base = base  # type: ignore[attr-defined]  (for a browser)
        yield api
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


CHROMIUM = ("chromium", "chromium-browser", "google-chrome")


def chromium() -> str | None:
    """The headless browser's executable (Debian's `chromium`, which .ci/run installs), or None."""
    return next((shutil.which(c) for c in CHROMIUM if shutil.which(c)), None)


def render(url: str, *, screenshot: Path | None = None, wait_ms: int = 20000) -> str:
    """The DOM of ``url`` after its scripts ran (headless Chromium), as visible text; with
    ``screenshot``, a PNG of the page too."""
    exe = chromium()
    flags = [exe, "--headless", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage", "--no-proxy-server",
             f"--virtual-time-budget={wait_ms}", "--window-size=1600,1000"]
    if screenshot is not None:
        r = subprocess.run([*flags, f"--screenshot={screenshot}", url], capture_output=True, text=True, timeout=180)
        assert r.returncode == 0 and screenshot.is_file(), r.stderr[-2000:]
    r = subprocess.run([*flags, "--dump-dom", url], capture_output=True, text=True, timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    text = re.sub(r"<(script|style)\b.*?</\1>", " ", r.stdout, flags=re.S)
    return " ".join(html.unescape(re.sub(r"<[^>]+>", " ", text)).split())
