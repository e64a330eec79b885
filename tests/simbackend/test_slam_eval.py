"""SLAM accuracy on the pybullet LiDAR and IMU emulators (simbackend.slam_eval).

One closed-loop run in simulated time (deterministic for its seed): about 2.4 m of creeping, a
straight and a 90° left turn, the scans and IMU samples decoded from the emulators' bytes.
Roughly a minute of wall time on a loaded 2-core machine.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from simbackend.slam_eval import SlamEvalResult, run_slam_eval, spiral_course


def test_spiral_course_turns_left_and_never_comes_back() -> None:
    c = spiral_course(20.0)
    assert c.curve[0].tolist() == [0.0, 0.0]
    seg = np.hypot(*np.diff(c.curve, axis=0).T)
    assert math.isclose(float(seg.sum()), 20.0, rel_tol=1e-3)
    assert np.all(c.curvature_per_m >= 0.0)
    # The end lies well inside the first lap: nothing it passes near lies far behind it.
    end = c.curve[-1]
    early = c.curve[: int(0.6 * len(c.curve))]
    assert float(np.hypot(*(early - end).T).min()) > 1.0
    with pytest.raises(ValueError):
        spiral_course(-1.0)
    with pytest.raises(ValueError):
        spiral_course(100.0)


@pytest.fixture(scope="module")
def turn_run() -> SlamEvalResult:
    return run_slam_eval(spiral_course(2.4, first_side_m=0.8))


def test_slam_on_emulated_scans_tracks_a_creeping_turn_within_2_cm(
    turn_run: SlamEvalResult,
) -> None:
    r = turn_run
    assert r.arrived
    assert r.stamps_s.size > 900  # 10 Hz for more than 90 s
    assert r.map_updates >= 5
    assert float(np.mean(r.match_ok)) >= 0.99
    # The figure is an ATE RMSE of 2 cm over 20 m; this 2.4 m run measured 1.7 cm.
    # A few single scans in the turn (head roll 8-16 deg) land 10-20 cm off and the next scan
    # is back on track, hence the loose maximum and the tight 95th percentile.
    assert r.ate_rmse_m <= 0.02, r.ate_rmse_m
    assert float(np.percentile(r.errors_m, 95)) <= 0.03
    assert r.ate_max_m <= 0.25
    assert r.yaw_error_max_rad <= math.radians(2.0)
