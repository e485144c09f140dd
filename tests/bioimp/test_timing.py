"""bioimp/runtime/timing.py: the percentile arithmetic of status reports and benchmarks, exactly.

Expected values are worked out by hand with linear interpolation between closest ranks
(rank = q/100 * (n - 1)), the definition the status fields and benchmark tables use.
"""

from __future__ import annotations

import pytest

from bioimp.runtime.timing import Window
from schemas.status import Summary


def test_a_window_summarises_in_microseconds_with_interpolated_percentiles() -> None:
    window = Window()
    for us in range(1, 101):  # 1 .. 100 us, added out of order
        window.add(((us * 37) % 100 + 1) * 1000)
    summary = window.summary()
    # p50: rank 49.5 between 50 and 51 us; p99: rank 98.01 between 99 and 100 us.
    assert summary.count == 100
    assert summary.p50_us == pytest.approx(50.5, abs=1e-9)
    assert summary.p99_us == pytest.approx(99.01, abs=1e-9)
    assert summary.max_us == 100.0


def test_a_window_keeps_only_the_last_samples_and_resets_on_summary() -> None:
    window = Window(size=4)
    for ns in (9_000_000, 1_000, 3_000, 5_000, 7_000):  # the first one is pushed out
        window.add(ns)
    kept = window.summary(reset=False)
    assert (kept.count, kept.max_us) == (4, 7.0)
    assert kept.p50_us == pytest.approx(4.0, abs=1e-9)  # between 3 and 5
    assert kept.p99_us == pytest.approx(6.94, abs=1e-9)  # rank 2.97: 5 + 0.97 * 2
    assert window.summary() == kept
    assert window.summary() == Summary()  # reset: nothing since


def test_a_negative_sample_is_reported_as_zero_not_as_a_negative_time() -> None:
    # Cross-process latencies use two wall clocks; a step of one can make a sample negative.
    window = Window()
    window.add(-5_000)
    assert window.summary() == Summary(count=1, p50_us=0.0, p99_us=0.0, max_us=0.0)
