"""One pending re-evaluation timer in Snakemake's job scheduler, instead of one more per finished job.

Snakemake's local scheduler (``snakemake.scheduling.job_scheduler.JobScheduler``, 9.x) ends every
pass that leaves ready jobs waiting for a core with ``_schedule_reevalutation(timespan)``: a
``threading.Timer`` that wakes the scheduler again after the rate limit's timespan
(``max-jobs-per-timespan``). Every finished job wakes it too, and that pass starts one more timer.
So the timers pile up, one chain per finished job while ready jobs wait: on the default profile
(2 cores, more ready jobs than cores for most of the run) the scheduler ran ever more passes, each
stat-ing every input of every ready job. Measured on the Snakemake process of a run from clean
(``top -H``, ``strace -c`` on its main thread): 6 % of a core 5 minutes in (2500 ``stat`` calls and
25 new threads a second), 23.5 % at 20 minutes, and 300 s of CPU by the 68th of 84 jobs; with this
patch, 76 s for the whole run.

:func:`single_timer` replaces the method on the class: a timer is started only when none is
pending, so the scheduler still wakes within ``timespan`` of a pass that left jobs waiting (what
the rate limit needs) and on every finished job, with no pile-up. Its timer is a daemon thread, so
the process does not wait for it at exit. Job selection, order and outputs are unchanged; only the
passes that found nothing new are dropped.
"""
from __future__ import annotations

import threading
from typing import Any

PATCHED = "_deepfepe_single_timer"


def single_timer(scheduler_cls: type) -> bool:
    """Make ``scheduler_cls._schedule_reevalutation`` keep at most one pending timer per scheduler.

    Args:
        scheduler_cls: Snakemake's ``JobScheduler`` (or any class whose instances have an
            ``_open_jobs`` semaphore that wakes the scheduling loop and a
            ``_schedule_reevalutation(delay)`` method).
    Returns:
        True when the class was patched now; False when it already was, or when it has no such
        method (another Snakemake version: it is left as it is).
    """
    if getattr(scheduler_cls, PATCHED, False) or not callable(getattr(scheduler_cls, "_schedule_reevalutation", None)):
        return False
    guard = threading.Lock()

    def _schedule_reevalutation(self: Any, delay: float) -> None:
        with guard:
            if getattr(self, "_deepfepe_timer", None) is not None:
                return  # a wake-up is already on its way, at most `delay` from now

            def fire() -> None:
                with guard:
                    self._deepfepe_timer = None
                self._open_jobs.release()

            timer = threading.Timer(delay, fire)
            timer.daemon = True
            self._deepfepe_timer = timer
        timer.start()

    scheduler_cls._schedule_reevalutation = _schedule_reevalutation
    setattr(scheduler_cls, PATCHED, True)
    return True


def patch_snakemake() -> bool:
    """:func:`single_timer` on Snakemake's ``JobScheduler`` of this process; False where it has none."""
    try:
        from snakemake.scheduling.job_scheduler import JobScheduler
    except ImportError:
        return False
    return single_timer(JobScheduler)
