"""deepfepe.memory: freed large blocks stay in the process, to be reused without faulting in."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

# Resident memory (MiB) after a touched 256 MiB buffer is freed, less before it was allocated.
PROBE = textwrap.dedent("""
    import os, sys
    import numpy as np
    if sys.argv[1] == "keep":
        from deepfepe.memory import keep_freed_memory
        assert keep_freed_memory()
    def rss_mib():
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20
    before = rss_mib()
    a = np.ones(1 << 25)  # 256 MiB of float64, every page touched
    del a
    print(rss_mib() - before)
""")


def _kept_mib(mode: str) -> float:
    out = subprocess.run([sys.executable, "-c", PROBE, mode], capture_output=True, text=True, check=True)
    return float(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc's mallopt")
def test_freed_large_blocks_stay_in_the_process():
    # Default glibc: a 256 MiB block is its own mmap, unmapped (handed back) when freed.
    assert _kept_mib("default") < 16
    # With keep_freed_memory it came from the heap and stays there for the next allocation.
    assert _kept_mib("keep") > 240
