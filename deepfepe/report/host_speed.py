"""How fast the host computes: the reading that puts a run's timings in context.

The pipeline's stages are mostly float32 arithmetic on one thread per job (convolutions, matrix
products, OpenCV's RANSAC), so the same work takes longer on a slower or busier host. The one-thread
float32 matrix-product rate measured here, right after a run, is printed beside the run's wall time
in reports/benchmarks.md: two runs' times compare only together with their hosts' readings.
"""
from __future__ import annotations

import time
from typing import Callable


# The reading's settings, which reports/benchmarks.md names beside it.
SIZE = 1024
REPEATS = 5


def matmul_gflops(n: int = SIZE, repeats: int = REPEATS, min_seconds: float = 0.2,
                  clock: Callable[[], float] = time.perf_counter) -> float:
    """Best of ``repeats`` timings of one-thread float32 ``(n, n) @ (n, n)`` products, in GFLOP/s.

    Each timing repeats the product until ``min_seconds`` have passed and counts ``2 n^3``
    floating-point operations per product. torch's thread count is set to 1 for the measurement
    and restored afterwards.
    """
    import torch

    if n < 1 or repeats < 1 or min_seconds <= 0:
        raise ValueError(f"need n >= 1, repeats >= 1 and min_seconds > 0, got {n}, {repeats}, {min_seconds}")
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        g = torch.Generator().manual_seed(0)
        a, b = torch.rand(n, n, generator=g), torch.rand(n, n, generator=g)
        a @ b  # first call: allocation and kernel selection, not timed
        best = 0.0
        for _ in range(repeats):
            k, t0 = 0, clock()
            while True:
                a @ b
                k += 1
                dt = clock() - t0
                if dt >= min_seconds:
                    break
            best = max(best, 2.0 * n**3 * k / dt / 1e9)
        return best
    finally:
        torch.set_num_threads(threads)
