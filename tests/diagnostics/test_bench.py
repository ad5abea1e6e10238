"""Benchmark helpers on a fake clock (speed itself is never asserted: README, Speed).

The FLOP count of the β/ℓ solve is checked by hand in tests/cli/test_cli.py.
"""

import numpy as np
import pytest

from shbmm.diagnostics import bench
from shbmm.diagnostics.bench import gemm_rate, median_time


class FakeClock:
    """``time.perf_counter`` that only moves when the timed function runs."""

    def __init__(self, durations):
        self.now = 100.0
        self.durations = list(durations)
        self.calls = 0

    def __call__(self):
        return self.now

    def work(self):
        self.calls += 1
        self.now += self.durations.pop(0)


@pytest.mark.parametrize(
    ("durations", "warmup", "expected"),
    [
        ([50.0, 5.0, 1.0, 3.0, 2.0, 4.0], 1, 3.0),  # the slow first (warm-up) run is not timed
        ([1.0, 9.0, 2.0, 8.0], 0, 5.0),  # even count: mean of the middle two
        ([7.0, 7.0, 0.5], 2, 0.5),
        ([0.25], 0, 0.25),
    ],
)
def test_median_time_is_the_median_of_the_timed_runs(monkeypatch, durations, warmup, expected):
    clock = FakeClock(durations)
    monkeypatch.setattr(bench.time, "perf_counter", clock)
    repeats = len(durations) - warmup
    assert median_time(clock.work, repeats, warmup=warmup) == expected
    assert clock.calls == len(durations) and not clock.durations  # warm-up + repeats, no more


def test_median_time_is_robust_to_one_outlier(monkeypatch):
    clock = FakeClock([1.0] * 6 + [1000.0])
    monkeypatch.setattr(bench.time, "perf_counter", clock)
    assert median_time(clock.work, 7, warmup=0) == 1.0


def test_median_time_needs_a_repeat():
    with pytest.raises(ValueError, match="repeats"):
        median_time(lambda: None, 0)


@pytest.mark.parametrize(("n", "k"), [(100, 9), (40, 3)])
def test_gemm_rate_counts_2nk2_flops_per_median_second(monkeypatch, n, k):
    seen = {}

    def fake_median(fn, repeats):
        out = fn()
        seen["shape"], seen["repeats"] = out.shape, repeats
        return 0.5

    monkeypatch.setattr(bench, "median_time", fake_median)
    assert gemm_rate(n, k, repeats=3) == 2 * n * k * k / 0.5
    assert seen == {"shape": (k, k), "repeats": 3}  # it times AᵀA of an (n, k) matrix


def test_gemm_rate_runs_on_this_machine():
    assert np.isfinite(gemm_rate(200, 8, repeats=1)) and gemm_rate(200, 8, repeats=1) > 0
