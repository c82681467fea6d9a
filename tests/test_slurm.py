"""Scale-out: the ci profile through `snakemake --executor slurm` on a single-node Slurm cluster
started by this test, with the tables equal to the local run's.

The cluster: Debian's slurm-wlm and munge (installed when missing; needs root and apt-get), a
private munge socket and a slurm.conf written under a temporary folder, slurmctld and slurmd in the
foreground, stopped by PID at the end. Why each setting is needed is said beside it.

Skipped where Slurm cannot be set up (not root, no apt-get, apt-get failing, a real slurm.conf in
the way); DEEPFEPE_TEST_SLURM=1 (set by .ci/run) turns every such skip into a failure. This run from
clean is also the determinism check's second run: tests/test_determinism.py leaves the comparison
to it only with DEEPFEPE_TEST_SLURM=1 and this test selected, so that check never vanishes through
a skip here.
"""
from __future__ import annotations

import os
import re
import shutil
from collections import Counter
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest
import yaml

from tests.conftest import REPO

pytestmark = [pytest.mark.slow, pytest.mark.slurm]

PARTITION = "deepfepe"
SYSTEM_CONF = Path("/etc/slurm/slurm.conf")
SBIN = ("/usr/sbin", "/usr/bin", "/sbin")
REPORTS = ("reports/tables.tex", "reports/metrics.json", "reports/bootstrap.tex", "reports/summary.md")


def _unavailable(why: str) -> None:
    if os.environ.get("DEEPFEPE_TEST_SLURM") == "1":
        pytest.fail(f"Slurm test required (DEEPFEPE_TEST_SLURM=1) but {why}")
    pytest.skip(why)


def _which(name: str) -> str | None:
    return shutil.which(name) or next((str(Path(d) / name) for d in SBIN if (Path(d) / name).exists()), None)


def _install() -> None:
    """Debian's Slurm and munge, when slurmctld is not there yet."""
    if _which("slurmctld") and _which("slurmd") and _which("munged"):
        return
    if os.geteuid() != 0 or not shutil.which("apt-get"):
        _unavailable("Slurm is not installed and installing it needs root and apt-get")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    cmd = ["apt-get", "install", "-y", "-q", "--no-install-recommends", "slurm-wlm", "munge"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if r.returncode != 0:  # a fresh machine has no package lists yet
        subprocess.run(["apt-get", "update", "-q"], env=env, capture_output=True, text=True, timeout=900)
        r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)
    if r.returncode != 0:
        _unavailable(f"apt-get install slurm-wlm munge failed:\n{r.stdout[-1500:]}{r.stderr[-1500:]}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _node_line() -> str:
    """This machine's topology as slurmd reports it (NodeName=... CPUs=... RealMemory=...)."""
    out = subprocess.run([_which("slurmd"), "-C"], capture_output=True, text=True, timeout=60).stdout
    line = next(ln for ln in out.splitlines() if ln.startswith("NodeName="))
    return " ".join(f for f in line.split() if not f.startswith("UpTime="))


def _slurm_conf(root: Path, host: str, node: str, munge_socket: Path) -> Path:
    for d in ("state", "spool", "log", "run"):
        (root / d).mkdir(parents=True, exist_ok=True)
    conf = root / "slurm.conf"
    conf.write_text("\n".join([
        "ClusterName=deepfepe-test",
        f"SlurmctldHost={host}",
        f"SlurmctldPort={_free_port()}",
        f"SlurmdPort={_free_port()}",
        "SlurmUser=root",
        "AuthType=auth/munge",
        "CredType=cred/munge",
        f"AuthInfo=socket={munge_socket}",
        "ProctrackType=proctrack/linuxproc",
        "TaskPlugin=task/none",
        "MpiDefault=none",
        "SchedulerType=sched/backfill",
        "SelectType=select/cons_tres",
        "SelectTypeParameters=CR_Core_Memory",
        "DefMemPerCPU=1000",
        "ReturnToService=2",
        "MinJobAge=600",  # squeue keeps finished jobs long enough for the executor's status checks
        "JobAcctGatherType=jobacct_gather/none",
        "AccountingStorageType=accounting_storage/none",
        f"StateSaveLocation={root / 'state'}",
        f"SlurmdSpoolDir={root / 'spool'}",
        f"SlurmctldPidFile={root / 'run/slurmctld.pid'}",
        f"SlurmdPidFile={root / 'run/slurmd.pid'}",
        f"SlurmctldLogFile={root / 'log/slurmctld.log'}",
        f"SlurmdLogFile={root / 'log/slurmd.log'}",
        node + " State=UNKNOWN",
        f"PartitionName={PARTITION} Nodes=ALL Default=YES MaxTime=INFINITE State=UP",
        "",
    ]))
    return conf


def _stop(procs: list[subprocess.Popen]) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in reversed(procs):
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A running single-node cluster; yields the environment its clients need (SLURM_CONF)."""
    _install()
    root = tmp_path_factory.mktemp("slurm")
    node = _node_line()
    host = node.split()[0].split("=", 1)[1]  # the name slurmd will register as
    key = Path("/etc/munge/munge.key")
    # The munge user must reach its socket folder: not under pytest's root-only temporary folder.
    munge = Path(tempfile.mkdtemp(prefix="deepfepe-munge-"))
    procs: list[subprocess.Popen] = []
    linked = False
    try:
        if not key.exists():
            subprocess.run([_which("mungekey") or "mungekey", "--create", "--keyfile", str(key)], check=True, timeout=60)
            shutil.chown(key, "munge", "munge")
            key.chmod(0o400)
        shutil.chown(munge, "munge", "munge")
        sock = munge / "munge.socket"
        procs.append(subprocess.Popen(
            ["runuser", "-u", "munge", "--", _which("munged"), "--foreground", f"--socket={sock}", f"--pid-file={munge / 'munged.pid'}",
             f"--log-file={munge / 'munged.log'}", f"--seed-file={munge / 'munged.seed'}", "--force"],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        _wait(lambda: sock.exists(), 30, "munged did not create its socket", munge)
        conf = _slurm_conf(root, host, node, sock)
        # The jobstep plugin drops SLURM_CONF from the environment of the srun it starts inside
        # each job, so the configuration must also be at the default path while the test runs.
        if SYSTEM_CONF.is_symlink() and "pytest-of-" in os.readlink(SYSTEM_CONF):
            SYSTEM_CONF.unlink()  # left by an earlier run of this test that was killed
        if SYSTEM_CONF.exists():
            _unavailable(f"{SYSTEM_CONF} exists (a real Slurm set-up); this test does not replace it")
        SYSTEM_CONF.parent.mkdir(parents=True, exist_ok=True)
        SYSTEM_CONF.symlink_to(conf)
        linked = True
        env = dict(os.environ, SLURM_CONF=str(conf))
        for daemon in ("slurmctld", "slurmd"):
            procs.append(subprocess.Popen([_which(daemon), "-D", "-f", str(conf)], env=env,
                                          stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        sinfo = lambda: subprocess.run(["sinfo", "-h", "-o", "%T"], env=env, capture_output=True, text=True).stdout.strip()
        _wait(lambda: sinfo() == "idle", 90, "the node never became idle", root)
        yield env
    finally:
        _stop(procs)
        shutil.rmtree(munge, ignore_errors=True)
        if linked:
            SYSTEM_CONF.unlink(missing_ok=True)


def _wait(ok, timeout: float, what: str, root: Path) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if ok():
            return
        time.sleep(1)
    logs = "".join(f"\n--- {p.name}\n{p.read_text()[-1500:]}" for p in root.rglob("*.log"))
    raise AssertionError(f"{what}{logs}")


def test_slurm_profile_sets_resources_per_rule_and_rules_set_none(tmp_path):
    """Threads, memory, runtime and the GPU of training rules are in the profile; the rules keep
    only their local default of threads."""
    prof = yaml.safe_load((REPO / "workflow/profiles/slurm/config.yaml").read_text())
    assert prof["executor"] == "slurm"
    for rule in ("magicpoint", "superpoint", "pe_train", "e2e_train"):
        assert prof["set-resources"][rule]["gpu"] == 1, rule
        assert prof["set-threads"][rule] >= 4, rule
    rules = "".join(p.read_text() for p in (REPO / "workflow/rules").glob("*.smk"))
    assert "resources:" not in rules and "mem_mb" not in rules and "runtime" not in rules
    defined = {m for p in (REPO / "workflow/rules").glob("*.smk") for m in re.findall(r"^rule (\w+):", p.read_text(), re.M)}
    assert set(prof["set-threads"]) <= defined and set(prof["set-resources"]) <= defined
    # The one-node profile of the test below: groups of existing rules, each group given its size.
    test_prof = yaml.safe_load((_test_profile(tmp_path / "p") / "config.yaml").read_text())
    assert set(test_prof["groups"]) <= defined and set(test_prof["group-components"]) == set(test_prof["groups"].values())


def _test_profile(dst: Path) -> Path:
    """The repository's Slurm profile for this one small node: no GPU, one thread, memory capped,
    the partition started above, quick status checks, logs kept for the assertions."""
    prof = yaml.safe_load((REPO / "workflow/profiles/slurm/config.yaml").read_text())
    prof["default-resources"].update(slurm_partition=PARTITION, mem_mb=1500, runtime=30)
    # One thread per job, as the local `-c2` run: CPU float reductions depend on the thread count,
    # so only the same threads give the same bytes (other threads give other, equally valid numbers).
    prof["set-threads"] = {r: 1 for r in prof["set-threads"]}
    prof["set-resources"] = {r: {"mem_mb": 3000, "runtime": 30} for r in prof["set-resources"]}
    # On this one small node a Slurm job costs more than most ci jobs (a Snakemake start-up and a
    # status poll), so the short jobs travel in groups: all renders, and the reporting jobs at the
    # end in two groups. A group job runs its jobs one after another (plugin issue #469), so it asks
    # for one CPU (`cores`, which also caps every job's threads: one, as set above).
    prof["groups"] = {"render": "render", **{r: "report" for r in ("vo", "figures", "paper_figures", "summary", "tables")},
                      **{r: "stats" for r in ("correspondences", "e2e_correspondences", "keypoint_figure", "keypoint_distribution")}}
    prof["group-components"] = {g: 100 for g in set(prof["groups"].values())}
    prof.update({"cores": 1, "jobs": 4, "latency-wait": 10, "retries": 0, "slurm-init-seconds-before-status-checks": 3,
                 "slurm-status-command": "squeue", "slurm-keep-successful-logs": True})
    dst.mkdir(parents=True)
    (dst / "config.yaml").write_text(yaml.safe_dump(prof, sort_keys=False))
    return dst


def test_ci_profile_through_slurm_equals_the_local_run(cluster, ci_run, tmp_path):
    from tests.pipeline import copy_project, env

    work = copy_project(tmp_path / "work")
    profile = _test_profile(tmp_path / "profile")
    e = {**env(), "SLURM_CONF": cluster["SLURM_CONF"]}
    cmd = [sys.executable, "-m", "snakemake", "--profile", str(profile), "reports/tables.tex",
           "--configfile", "workflow/params/ci.yaml"]
    try:
        r = subprocess.run(cmd, cwd=work, env=e, capture_output=True, text=True, timeout=2400)
    except subprocess.TimeoutExpired as exc:
        subprocess.run(["scancel", "--user", "root"], env=e)
        raise AssertionError(f"snakemake on Slurm ran past 40 min:\n{(exc.stderr or b'')[-3000:]}") from None
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-5000:]
    # Every job ran in Slurm: one kept Slurm log per job of the local run, except that the jobs of
    # each group of the profile (render, report) shared one Slurm job.
    logs_dir, bench = work / ".snakemake/slurm_logs", ci_run / "data/ci/benchmarks"
    logs = [q.relative_to(logs_dir).parts[0] for q in logs_dir.rglob("*.log")]
    local = Counter(q.relative_to(bench).parts[0].removesuffix(".tsv") for q in bench.rglob("*.tsv"))
    groups = yaml.safe_load((profile / "config.yaml").read_text())["groups"]
    assert Counter(d.removeprefix("rule_") for d in logs if d.startswith("rule_")) == {
        r: n for r, n in local.items() if r not in groups}
    assert sorted(d.split("_")[1] for d in logs if d.startswith("group_")) == sorted(set(groups.values()))
    assert sum(local.values()) > 50 and sum(local[r] for r in groups) > 10
    # Also the determinism check: a second full run from clean writes the same bytes (see
    # tests/test_determinism.py, which makes a local second run unless DEEPFEPE_TEST_SLURM=1 is
    # set and this test is selected).
    for name in REPORTS:
        assert (work / name).read_bytes() == (ci_run / name).read_bytes(), name
