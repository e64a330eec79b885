"""Closed-loop pybullet runs of the guidance and control laws (simbackend.tracking).

Simulated time only: the assertions are on tracking errors, pitch and distances, never on
wall-clock time. About 60 s of wall time in all.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.planning.params import PlannerParams
from simbackend.tracking import (
    arc_course,
    follow_scene,
    run_course,
    run_follow,
    run_open_loop,
    s_curve_course,
    straight_course,
    turn_course,
)


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_positive_steering_turns_left(sign: float) -> None:
    # pins the gait's sign mapping against the body: u > 0 => yaw increases
    r = run_open_loop(sign * math.radians(8.0), 15.0)
    assert sign * r.yaw_rate_dps > 0.5


def test_head_stabilisation_keeps_the_lidar_level_while_creeping_straight() -> None:
    on = run_open_loop(0.0, 20.0)
    off = run_open_loop(0.0, 20.0, head=HeadParams(enabled=False))
    assert on.head_pitch_abs_deg.p95 <= 1.5
    assert off.head_pitch_abs_deg.p95 > 5.0


@pytest.mark.parametrize(
    ("course", "mean_m", "max_m"),
    [
        # the straight course's max is the 5 cm convergence threshold itself (the first sample
        # counted is the first within 5 cm); the goal is mean <= 1.5 cm, max <= 4 cm
        (straight_course(), 0.015, 0.0505),
        (arc_course(), 0.015, 0.04),
        (s_curve_course(), 0.015, 0.04),
    ],
    ids=["straight", "arc", "s-curve"],
)
def test_default_controller_tracks_the_courses(course: object, mean_m: float, max_m: float) -> None:
    from simbackend.tracking import Course

    assert isinstance(course, Course)
    r = run_course(course)
    assert r.arrived
    assert r.cross_track.n > 100
    assert r.cross_track.mean <= mean_m
    assert r.cross_track.max <= max_m
    assert r.settled_max_m <= 0.02  # no overshoot past 2 cm once on the path


@pytest.mark.parametrize(
    ("angle_deg", "left"), [(90.0, False), (200.0, True)], ids=["quarter-right", "turn-around"]
)
def test_the_planners_tightest_arc_is_followed_within_4_cm(angle_deg: float, left: bool) -> None:
    # The planner's floor on the radius, read from its defaults (lowering it below what the
    # steering can hold fails here). A quarter turn: the integral LOS at 0.6 let the head drift
    # 5-8 cm at the arc's ends, at 3 it stays within ~2 cm. A turn-around needs the curvature
    # held, not just the entry transient: the body holds 0.35 m only above u ~ 25 deg (0.47 m
    # at 20 deg), and with the steering clamped at 20 the head drifted 17 cm out of a 180
    # degree turn (34 cm in 300)
    floor_m = PlannerParams().min_turning_radius_floor_m
    course = turn_course(floor_m, angle_deg, lead_m=0.3, exit_m=0.3, left=left, time_s=160.0)
    r = run_course(course)
    assert r.arrived
    assert r.cross_track.n > 100
    assert r.cross_track.mean <= 0.015
    assert r.cross_track.max <= 0.04
    assert r.head_roll_abs_deg.max <= 12.0


@pytest.mark.parametrize("left", [True, False], ids=["left", "right"])
def test_a_one_metre_turn_from_straight_is_followed_without_rolling_over(left: bool) -> None:
    # the planner's 1.0 m arcs (issue 6: the snake rolled over in one at w_n = pi/4, where
    # |head roll| reached 35-45 degrees). With the default gait it stays under ~7 degrees; the
    # bound sits below the roll guard's 15 degree trip, so the run never needs the guard and
    # the head stays level enough for the LiDAR
    course = turn_course(1.0, 60.0, lead_m=0.3, exit_m=0.2, left=left, time_s=120.0)
    r = run_course(course)
    assert r.arrived
    assert r.head_roll_abs_deg.n > 1000
    assert r.head_roll_abs_deg.max <= 12.0
    assert r.head_pitch_abs_deg.p95 <= 1.5
    assert r.cross_track.n > 100
    assert r.cross_track.mean <= 0.015
    assert r.cross_track.max <= 0.04
    # it really turned the way the path does (u > 0 turns left)
    yaw_sign = 1.0 if left else -1.0
    assert yaw_sign * r.yaw_rate_dps > 0.0


def test_target_is_followed_at_the_standoff_without_contact() -> None:
    r = run_follow(follow_scene(), 50.0, gait=GaitParams(temporal_freq_radps=4.0))
    d = np.asarray(r.distances_m)
    # held from the first time within the follower's band (0.05 m), as the mission judges it
    reached = int(np.argmax(d <= 0.6 + 0.05))
    assert d[reached] <= 0.65
    assert np.all(np.abs(d[reached:] - 0.6) <= 0.1)
    # the speed law keeps pace with the target (2 cm/s) instead of stopping and starting: the
    # distance settles within a centimetre of the stand-off (0.56-0.69 m with stops, before)
    settled = np.asarray(r.times_s) >= 40.0
    assert np.all(np.abs(d[settled] - 0.6) <= 0.015)
    assert not any(out.hold for out in r.outputs[reached:])
    assert r.target_contacts == 0
    assert r.lost_reported_at_s is None


def test_a_vanished_target_stops_the_robot_and_is_reported() -> None:
    r = run_follow(
        follow_scene(), 25.0, hide_target_after_s=12.0, gait=GaitParams(temporal_freq_radps=4.0)
    )
    assert r.lost_reported_at_s is not None
    assert 12.0 < r.lost_reported_at_s <= 12.0 + 1.0 + 0.2
    assert r.outputs[-1].lost and "lost" in r.outputs[-1].reason
    assert r.moved_after_loss_m < 0.1
