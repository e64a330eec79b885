"""LoopStats: the percentiles the status message and the watchdog rule read."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from onboard.service import LoopStats, _percentile_ms


@given(
    st.lists(st.floats(min_value=0.0, max_value=10.0, allow_nan=False), min_size=1, max_size=600),
    st.sampled_from([0.0, 1.0, 50.0, 95.0, 99.0, 100.0]),
)
def test_percentiles_are_numpys_linear_definition(values: list[float], q: float) -> None:
    stats = LoopStats.new()
    stats.lateness_s.extend(values)
    kept = list(stats.lateness_s)  # the window keeps the newest 500
    expected = float(np.percentile(kept, q)) * 1e3
    assert _percentile_ms(stats.lateness_s, q) == pytest.approx(expected, rel=1e-12, abs=1e-12)


def test_window_and_empty() -> None:
    stats = LoopStats.new(window=4)
    assert stats.p99_lateness_ms() == 0.0 and stats.p99_lag_ms() == 0.0
    stats.lateness_s.extend([0.5, 0.001, 0.002, 0.003, 0.004])  # 0.5 s falls out of the window
    assert stats.p99_lateness_ms() == pytest.approx(3.97)
    assert stats.p50_lateness_ms() == pytest.approx(2.5)
    stats.lag_s.extend(deque([0.010]))
    assert stats.p99_lag_ms() == pytest.approx(10.0)
