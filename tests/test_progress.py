"""Progress reporting: plain periodic lines when stderr is a log file, a tqdm bar with the loss on a
terminal."""
from __future__ import annotations

import io
import subprocess
import sys

from deepfepe.progress import LineProgress, _Bar, _Silent, progress_bar


class FakeClock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


class TTY(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_lines_come_once_per_interval_with_step_loss_rate_and_eta():
    clock, out = FakeClock(), io.StringIO()
    bar = LineProgress(400, "superpoint", initial=100, interval_s=30.0, stream=out, clock=clock)
    for _ in range(20):  # 20 steps in 20 s: under the interval, nothing yet
        clock.t += 1.0
        bar.set_loss(1.25)
        bar.update(1)
    assert out.getvalue() == ""
    for _ in range(10):  # 30 steps in 30 s: one line
        clock.t += 1.0
        bar.update(1)
    lines = out.getvalue().splitlines()
    assert lines == ["superpoint: 130/400 (32%), loss 1.25, 1 it/s, ETA 4:30"]  # 270 steps left at 1 it/s
    bar.close()
    assert out.getvalue().splitlines()[-1] == "superpoint: 130/400 (32%), loss 1.25, 1 it/s, ETA 4:30"
    assert "\r" not in out.getvalue()


def test_slow_steps_show_seconds_per_step_and_the_end_says_done():
    clock, out = FakeClock(), io.StringIO()
    bar = LineProgress(3, "magicpoint", interval_s=30.0, stream=out, clock=clock)
    for _ in range(3):
        clock.t += 40.0
        bar.update(1)
    bar.close()
    lines = out.getvalue().splitlines()
    assert lines[0] == "magicpoint: 1/3 (33%), 40 s/it, ETA 1:20"
    assert lines[-1] == "magicpoint: 3/3 (100%), 40 s/it, done in 2:00"
    assert len(lines) == 4  # one per step (each over the interval) and the closing line


def test_non_terminal_gets_lines_terminal_gets_a_bar_with_the_loss():
    assert isinstance(progress_bar(10, "x", stream=io.StringIO()), LineProgress)
    assert isinstance(progress_bar(10, "x", enabled=False, stream=TTY()), _Silent)
    tty = TTY()
    bar = progress_bar(10, "pe-train", stream=tty)
    assert isinstance(bar, _Bar)
    bar.set_loss(0.5)
    bar.update(10)
    bar.close()
    assert "pe-train" in tty.getvalue() and "loss=0.5" in tty.getvalue() and "10/10" in tty.getvalue()


def test_a_stage_writing_to_a_log_file_prints_plain_lines():
    """stderr redirected to a file (as Snakemake's `> {log} 2>&1`): no carriage returns or bar."""
    code = ("from deepfepe.progress import progress_iter\n"
            "for _ in progress_iter(range(5), 'render synth-kitti/09', interval_s=0.0):\n    pass\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr and "\u2588" not in r.stderr
    lines = r.stderr.splitlines()
    assert lines[0].startswith("render synth-kitti/09: 1/5 (20%)")
    assert lines[-1].startswith("render synth-kitti/09: 5/5 (100%)") and "done in" in lines[-1]
