"""Tests of onboard.control.tracker (LOS + PD)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.control.los import LosParams
from onboard.control.steering import SteeringParams
from onboard.control.tracker import PathTracker
from onboard.datatypes import Path, Pose2D


def _unicycle(tracker: PathTracker, pose: Pose2D, seconds: float) -> Pose2D:
    """A kinematic stand-in for the pybullet body at 50 Hz: 2 cm/s, heading = 3.6 u + 0.11 int(u)
    (the body swings the head at once when u changes, then turns slowly)."""
    dt = 0.02
    x, y, base = pose.x_m, pose.y_m, pose.yaw_rad
    u = 0.0
    yaw = base
    for k in range(int(seconds / dt)):
        u, out = tracker.step(k * dt, Pose2D(x, y, yaw))
        if out.arrived:
            break
        base += 0.11 * u * dt
        yaw = base + 3.6 * u
        x += 0.02 * math.cos(yaw) * dt
        y += 0.02 * math.sin(yaw) * dt
    return Pose2D(x, y, yaw)


def test_tracker_converges_to_a_line_from_an_offset() -> None:
    tracker = PathTracker(LosParams(), SteeringParams())
    tracker.set_path(Path.polyline(np.array([[0.0, 0.3], [4.0, 0.3]])))
    end = _unicycle(tracker, Pose2D(0.0, 0.0, 0.0), 180.0)
    assert end.y_m == pytest.approx(0.3, abs=0.03)
    assert tracker.progress_index == 0
    assert tracker.progress_m > 3.0 * 0.9


def test_arrival_with_a_straight_body_gives_zero_steering() -> None:
    tracker = PathTracker(LosParams(goal_tolerance_m=0.1), SteeringParams())
    tracker.set_path(Path.polyline(np.array([[0.0, 0.0], [1.0, 0.0]])))
    u, out = tracker.step(0.0, Pose2D(0.95, 0.0, 0.0))
    assert out.arrived and u == 0.0
    assert tracker.has_path


def test_arrival_holds_the_steering_and_the_next_path_starts_from_it() -> None:
    # snapping u to 0 on arrival reshaped the body at once and swung the head ~8 cm off the
    # spot the next leg was planned from (a random scene: 5 cm cross-track at the leg's start)
    tracker = PathTracker(LosParams(goal_tolerance_m=0.1), SteeringParams())
    tracker.set_path(Path.polyline(np.array([[0.0, 0.0], [1.0, 0.0]])))
    t = 0.0
    for _ in range(100):  # heading 30 degrees right of the path: u winds up to the left
        t += 0.1
        u, out = tracker.step(t, Pose2D(0.2, 0.0, -0.5))
    assert not out.arrived and u > math.radians(5.0)
    held, out = tracker.step(t + 0.1, Pose2D(0.95, 0.0, 0.0))
    assert out.arrived and held == pytest.approx(u, abs=math.radians(0.3))
    tracker.set_path(Path.polyline(np.array([[0.95, 0.0], [3.0, 0.0]])))
    # on the new path, heading along it: u leaves the held value at the slew limit, no faster
    slew = math.radians(SteeringParams().u_rate_limit_dps or 0.0)
    after, _ = tracker.step(t + 0.3, Pose2D(0.95, 0.0, 0.0))
    assert abs(after - held) <= slew * 0.2 + 1e-9
    assert after > 0.0


def test_set_params_keeps_the_path() -> None:
    tracker = PathTracker()
    tracker.set_path(Path.polyline(np.array([[0.0, 0.0], [3.0, 0.0]])))
    tracker.step(0.0, Pose2D(1.0, 0.0, 0.0))
    tracker.set_params(LosParams(lookahead_m=0.8), SteeringParams(k_p=0.1))
    assert tracker.los_params.lookahead_m == 0.8
    assert tracker.steering_params.k_p == 0.1
    assert tracker.progress_m == pytest.approx(1.0)
