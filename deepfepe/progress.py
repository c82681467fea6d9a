"""Progress reporting for long stage work: a tqdm bar on a terminal, plain periodic lines in logs.

Snakemake and DVC send each job's stderr to a log file. A tqdm bar there is a run of block
characters joined by carriage returns, which no pager or ``grep`` reads well, so when stderr is not
a terminal the same calls print one line every ``interval_s`` seconds (and at the end) instead::

    superpoint: step 150/400 (38%), loss 1.234, 2.1 it/s, ETA 1:59

Both kinds take ``update(n)``, ``set_loss(value)`` and ``close()``.
"""
from __future__ import annotations

import math
import sys
import time
from typing import IO, Iterable, Iterator, Optional, TypeVar

from tqdm import tqdm

T = TypeVar("T")


def _clock(seconds: float) -> str:
    """``h:mm:ss`` (or ``m:ss`` under an hour)."""
    s = int(round(seconds))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class LineProgress:
    """Periodic plain progress lines (for a log file): step, share, loss, rate and ETA.

    Args:
        total: the number of units when done (``None``: unknown, no share or ETA).
        desc: what is counted, the line's prefix.
        initial: units already done (a resumed run): the rate counts only the new ones.
        interval_s: at least this many seconds between two lines.
        stream: where to write (default: ``sys.stderr`` at the time of writing).
        clock: the time source (seconds), replaceable in tests.
    """

    def __init__(self, total: Optional[int], desc: str, initial: int = 0, interval_s: float = 30.0,
                 stream: Optional[IO[str]] = None, clock=time.monotonic) -> None:
        self.total, self.desc, self.n, self.start_n = total, desc, int(initial), int(initial)
        self.interval_s, self._stream, self._clock = float(interval_s), stream, clock
        self.t0 = self._last = clock()
        self.loss: Optional[float] = None
        self._closed = False

    def set_loss(self, value: float) -> None:
        self.loss = float(value)

    def update(self, n: int = 1) -> None:
        self.n += int(n)
        now = self._clock()
        if now - self._last >= self.interval_s:
            self._last = now
            self._write(now)

    def line(self, now: Optional[float] = None) -> str:
        """The progress line as of ``now``."""
        now = self._clock() if now is None else now
        done, elapsed = self.n - self.start_n, max(now - self.t0, 1e-9)
        rate = done / elapsed
        parts = [f"{self.n}/{self.total} ({100.0 * self.n / self.total:.0f}%)" if self.total else f"{self.n}"]
        if self.loss is not None:
            parts.append(f"loss {self.loss:.4g}" if math.isfinite(self.loss) else "loss nan")
        parts.append(f"{rate:.3g} it/s" if rate >= 0.1 else f"{1.0 / rate:.3g} s/it" if rate > 0 else "0 it/s")
        if self.total and rate > 0 and self.n < self.total:
            parts.append(f"ETA {_clock((self.total - self.n) / rate)}")
        elif self.total and self.n >= self.total:
            parts.append(f"done in {_clock(elapsed)}")
        return f"{self.desc}: " + ", ".join(parts)

    def _write(self, now: float) -> None:
        stream = self._stream or sys.stderr
        stream.write(self.line(now) + "\n")
        stream.flush()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self.n > self.start_n:
                self._write(self._clock())


class _Bar:
    """tqdm with the same small interface: the loss shows in the bar."""

    def __init__(self, bar: tqdm) -> None:
        self.bar = bar

    def set_loss(self, value: float) -> None:
        self.bar.set_postfix(loss=f"{float(value):.4g}", refresh=False)

    def update(self, n: int = 1) -> None:
        self.bar.update(n)

    def close(self) -> None:
        self.bar.close()


class _Silent:
    def set_loss(self, value: float) -> None:
        pass

    def update(self, n: int = 1) -> None:
        pass

    def close(self) -> None:
        pass


def progress_bar(total: Optional[int], desc: str, enabled: bool = True, initial: int = 0, interval_s: float = 30.0,
             stream: Optional[IO[str]] = None):
    """A progress reporter: nothing when not ``enabled``, a tqdm bar when ``stream`` (default
    stderr) is a terminal, periodic :class:`LineProgress` lines otherwise."""
    if not enabled:
        return _Silent()
    out = stream or sys.stderr
    if getattr(out, "isatty", lambda: False)():
        return _Bar(tqdm(total=total, initial=initial, desc=desc, file=out, mininterval=1.0))
    return LineProgress(total, desc, initial=initial, interval_s=interval_s, stream=stream)


def progress_iter(items: Iterable[T], desc: str, enabled: bool = True, total: Optional[int] = None,
                  interval_s: float = 30.0) -> Iterator[T]:
    """``items`` one by one, reporting through :func:`progress_bar`."""
    if total is None and hasattr(items, "__len__"):
        total = len(items)  # type: ignore[arg-type]
    bar = progress_bar(total, desc, enabled=enabled, interval_s=interval_s)
    try:
        for item in items:
            yield item
            bar.update(1)
    finally:
        bar.close()
