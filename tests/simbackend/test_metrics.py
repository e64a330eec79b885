"""The mission metrics against hand-computed values."""

from __future__ import annotations

import numpy as np
import pytest

from simbackend.metrics import (
    Summary,
    TrackingRecorder,
    ate,
    path_length,
    point_to_polyline_distance,
)


def test_distance_to_a_polyline_uses_the_nearest_segment_and_clamps_at_the_ends() -> None:
    line = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    pts = np.array([[0.5, 0.2], [1.3, 0.5], [-1.0, 0.0], [2.0, 2.0], [1.0, 0.0]])
    d = point_to_polyline_distance(pts, line)
    assert d == pytest.approx([0.2, 0.3, 1.0, np.hypot(1.0, 1.0), 0.0])


def test_distance_to_a_single_point_path() -> None:
    assert point_to_polyline_distance(np.array([[3.0, 4.0]]), np.array([[0.0, 0.0]]))[0] == 5.0


def test_tracking_error_counts_only_after_first_convergence_per_leg() -> None:
    rec = TrackingRecorder(converge_m=0.05)
    line = np.array([[0.0, 0.0], [10.0, 0.0]])
    rec.add(0.0, 0, (0.0, 0.30), line)  # not converged yet: ignored
    rec.add(1.0, 0, (1.0, 0.04), line)  # converged
    rec.add(2.0, 0, (2.0, 0.10), line)  # counted although above 5 cm
    rec.add(3.0, 1, (3.0, 0.20), line)  # new leg waits again
    s = rec.summary()
    assert s.n == 2
    assert s.mean == pytest.approx(0.07)
    assert s.max == pytest.approx(0.10)


def test_ate_and_summary_and_length() -> None:
    est = np.array([[0.0, 0.0], [1.0, 0.1], [2.0, -0.1]])
    true = np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])
    rmse, mx = ate(est, true)
    assert rmse == pytest.approx(np.sqrt(0.02 / 3))
    assert mx == pytest.approx(0.1)
    assert path_length(true) == pytest.approx(2.0)
    assert Summary.of(np.array([])).n == 0
    assert Summary.of(np.array([1.0, np.nan, 3.0])).mean == 2.0
    with pytest.raises(ValueError):
        ate(est, true[:2])


def test_recorder_measures_against_the_path_of_each_sample_when_it_changes() -> None:
    """The recorder prepares a curve once and reuses it while the same path object comes in;
    a new path (a replan) is measured against its own segments."""
    rec = TrackingRecorder(converge_m=0.05)
    first = np.array([[0.0, 0.0], [10.0, 0.0]])
    second = np.array([[0.0, 1.0], [10.0, 1.0]])
    rec.add(0.0, 0, (1.0, 0.01), first)
    rec.add(1.0, 0, (2.0, 0.03), first)
    rec.add(2.0, 0, (3.0, 0.95), second)  # replanned: 5 cm from the new path
    rec.add(3.0, 0, (4.0, 0.02), first)  # and back
    assert rec.errors_m == pytest.approx([0.01, 0.03, 0.05, 0.02])
    rng = np.random.default_rng(2)
    curve = np.cumsum(rng.normal(size=(40, 2)), axis=0)
    pts = rng.normal(scale=4.0, size=(30, 2))
    expected = point_to_polyline_distance(pts, curve)
    rec = TrackingRecorder(converge_m=np.inf)
    for i, p in enumerate(pts):
        rec.add(float(i), 0, (float(p[0]), float(p[1])), curve)
    np.testing.assert_array_equal(rec.errors_m, expected)
