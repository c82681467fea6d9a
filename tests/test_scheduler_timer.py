"""deepfepe.scheduler_timer: one pending re-evaluation timer per Snakemake scheduler."""
from __future__ import annotations

import threading
import time

import pytest

from deepfepe import scheduler_timer


class FakeTimer:
    """threading.Timer stand-in: records each timer; ``fire()`` runs it as the thread would."""

    made: list["FakeTimer"] = []

    def __init__(self, delay, fn):
        self.delay, self.fn, self.daemon, self.started = delay, fn, False, False
        FakeTimer.made.append(self)

    def start(self):
        self.started = True

    def fire(self):
        self.fn()


def scheduler_class():
    """A class shaped like Snakemake's JobScheduler where it matters: its original method starts one
    timer per call (the pile-up)."""

    class Scheduler:
        def __init__(self):
            self._open_jobs = threading.Semaphore(0)

        def _schedule_reevalutation(self, delay):
            threading.Timer(delay, lambda: self._open_jobs.release()).start()

    return Scheduler


def releases(s) -> int:
    n = 0
    while s._open_jobs.acquire(blocking=False):
        n += 1
    return n


@pytest.fixture
def fake_timers(monkeypatch):
    FakeTimer.made = []
    monkeypatch.setattr(threading, "Timer", FakeTimer)
    return FakeTimer.made


def test_unpatched_class_piles_up_timers(fake_timers):
    # The behaviour the patch removes: every call is one more timer, so one more wake-up.
    s = scheduler_class()()
    for _ in range(5):
        s._schedule_reevalutation(5)
    assert len(fake_timers) == 5
    for t in fake_timers:
        t.fire()
    assert releases(s) == 5


def test_one_pending_timer_per_scheduler(fake_timers):
    cls = scheduler_class()
    assert scheduler_timer.single_timer(cls)
    a, b = cls(), cls()
    for _ in range(5):
        a._schedule_reevalutation(5)
    b._schedule_reevalutation(7)
    assert [(t.delay, t.started, t.daemon) for t in fake_timers] == [(5, True, True), (7, True, True)]
    assert releases(a) == 0  # nothing wakes before the timer fires
    fake_timers[0].fire()
    assert releases(a) == 1 and releases(b) == 0
    # Fired, so the next pass that leaves jobs waiting gets a timer again.
    a._schedule_reevalutation(5)
    assert len(fake_timers) == 3 and fake_timers[2].started
    fake_timers[2].fire()
    fake_timers[1].fire()
    assert releases(a) == 1 and releases(b) == 1


def test_patch_once_and_only_where_the_method_exists():
    cls = scheduler_class()
    assert scheduler_timer.single_timer(cls)
    patched = cls._schedule_reevalutation
    assert not scheduler_timer.single_timer(cls)
    assert cls._schedule_reevalutation is patched

    class Other:  # another Snakemake version, without the method: left alone
        pass

    assert not scheduler_timer.single_timer(Other)
    assert not hasattr(Other, "_schedule_reevalutation")


def test_real_timer_wakes_once_and_is_a_daemon():
    cls = scheduler_class()
    scheduler_timer.single_timer(cls)
    s = cls()
    for _ in range(3):
        s._schedule_reevalutation(0.05)
    timer = s._deepfepe_timer
    assert timer.daemon
    timer.join(5.0)
    deadline = time.monotonic() + 5.0
    while s._deepfepe_timer is not None and time.monotonic() < deadline:
        time.sleep(0.01)
    assert releases(s) == 1


def test_snakemake_scheduler_is_patched():
    from snakemake.scheduling.job_scheduler import JobScheduler

    scheduler_timer.patch_snakemake()
    assert getattr(JobScheduler, scheduler_timer.PATCHED, False)
    assert JobScheduler._schedule_reevalutation.__module__ == scheduler_timer.__name__
