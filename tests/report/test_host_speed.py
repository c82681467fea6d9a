"""The host reading of reports/benchmarks.md: the arithmetic of the rate, and the report's line."""
from __future__ import annotations

import itertools

import pytest
import torch

from deepfepe.report.host_speed import matmul_gflops


def test_rate_counts_2n3_flops_per_product_over_the_timed_seconds():
    # A clock that advances 0.125 s per reading: a timing of min_seconds 0.5 is 4 products in 0.5 s
    # (the first reading starts it, the fourth product's reading ends it).
    ticks = itertools.count()
    clock = lambda: 0.125 * next(ticks)
    rate = matmul_gflops(n=8, repeats=3, min_seconds=0.5, clock=clock)
    assert rate == pytest.approx(2 * 8**3 * 4 / 0.5 / 1e9)


def test_best_of_the_timings_is_reported():
    # min_seconds 0.5; the second timing fits 4 products in 0.5 s, the first 2 and the third 1.
    steps = iter([0.0, 0.25, 0.5,                 # timing 1: 2 products
                  1.0, 1.125, 1.25, 1.375, 1.5,   # timing 2: 4 products
                  2.0, 2.5])                      # timing 3: 1 product
    rate = matmul_gflops(n=4, repeats=3, min_seconds=0.5, clock=lambda: next(steps))
    assert rate == pytest.approx(2 * 4**3 * 4 / 0.5 / 1e9)


def test_thread_count_is_restored_and_a_real_reading_is_positive():
    before = torch.get_num_threads()
    assert matmul_gflops(n=64, repeats=1, min_seconds=0.01) > 0
    assert torch.get_num_threads() == before


@pytest.mark.parametrize("kw", [{"n": 0}, {"repeats": 0}, {"min_seconds": 0.0}])
def test_bad_settings_are_refused(kw):
    with pytest.raises(ValueError, match="need n >= 1"):
        matmul_gflops(**kw)
