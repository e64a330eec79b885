"""Tests of onboard.control.pipeline (steering -> gait -> roll guard -> head -> joints)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.control.gait import CreepingGait, GaitParams
from onboard.control.head import HeadParams, HeadStabiliser
from onboard.control.pipeline import ControlPipeline
from onboard.control.rollguard import RollGuardParams
from onboard.control.target import FollowOutput, Speed
from onboard.datatypes import ImuSample

PERIOD_S = 0.02  # the 50 Hz control tick


def _imu(t: float, pitch_deg: float, roll_deg: float = 0.0, rate_q: float = 0.0) -> ImuSample:
    return ImuSample(t, math.radians(roll_deg), math.radians(pitch_deg), 0.0, (0.0, rate_q, 0.0))


def _wavy_imu(k: int) -> ImuSample:
    """A head pitching and rolling a little, as it does while creeping."""
    t = k * PERIOD_S
    return _imu(t, 4.0 * math.sin(2.0 * t), 3.0 * math.sin(0.7 * t), 0.14 * math.cos(2.0 * t))


def _follow(speed: Speed, scale: float = 0.5) -> FollowOutput:
    return FollowOutput(0.1, 0.05, 0.7, speed, False, "following", None, scale)


def test_the_targets_are_the_gaits_with_the_stabilisers_neck() -> None:
    gait_p = GaitParams(ramp_time_s=0.5)
    head_p = HeadParams(rate_lead_s=0.03)
    pipe = ControlPipeline(gait=gait_p, head=head_p)
    gait, head = CreepingGait(gait_p), HeadStabiliser(head_p)
    pipe.gait.start(0.0)
    gait.start(0.0)
    necks_differ = 0
    for k in range(300):
        t = k * PERIOD_S
        u = math.radians(12.0) * math.sin(0.3 * t)
        imu = _wavy_imu(k)
        got = pipe.step(t, u, imu)
        want = gait.targets(t, u, imu)
        gait_neck = float(want[0])
        want[0] = head.neck_target(t, gait_neck, imu)
        np.testing.assert_array_equal(got.targets_rad, want)
        assert not got.held and not got.roll_tripped
        necks_differ += got.targets_rad[0] != gait_neck
    assert necks_differ > 250  # the head's target replaced the gait's neck


def test_without_an_imu_sample_the_neck_is_the_gaits() -> None:
    pipe = ControlPipeline(gait=GaitParams(ramp_time_s=0.0, max_step_deg=90.0))
    gait = CreepingGait(GaitParams(ramp_time_s=0.0, max_step_deg=90.0))
    pipe.gait.start(0.0)
    gait.start(0.0)
    for k in range(20):
        t = k * PERIOD_S
        np.testing.assert_array_equal(pipe.step(t, 0.1, None).targets_rad, gait.targets(t, 0.1))
    pipe.step(0.4, 0.1, _imu(0.4, 3.0))  # the stabiliser's first sample: no time elapsed yet
    gait.targets(0.4, 0.1)
    assert pipe.step(0.42, 0.1, _imu(0.42, 3.0)).targets_rad[0] != gait.targets(0.42, 0.1)[0]


def test_a_held_tick_repeats_the_last_targets_and_the_gait_stands_still() -> None:
    pipe = ControlPipeline()
    pipe.gait.start(0.0)
    for k in range(50):
        last = pipe.step(k * PERIOD_S, 0.2, _wavy_imu(k))
    phase = pipe.gait.phase_rad
    for k in range(50, 80):
        held = pipe.step(k * PERIOD_S, -0.3, _wavy_imu(k), hold=True)
        assert held.held
        np.testing.assert_array_equal(held.targets_rad, last.targets_rad)
    assert pipe.gait.phase_rad == phase
    held.targets_rad[:] = 9.0  # the caller's copy: the held posture is not changed through it
    last_targets = pipe.last_targets
    assert last_targets is not None
    np.testing.assert_array_equal(last_targets, last.targets_rad)


def test_before_any_tick_there_is_nothing_to_hold() -> None:
    pipe = ControlPipeline()
    out = pipe.step(0.0, 0.0, None, hold=True)
    assert not out.held and out.targets_rad.shape == (16,)


def test_a_held_posture_is_repeated_and_the_gait_leaves_it_step_limited() -> None:
    p = GaitParams(max_step_deg=2.0)
    pipe = ControlPipeline(gait=p)
    pipe.gait.start(0.0)
    for k in range(100):
        pipe.step(k * PERIOD_S, 0.0, None)
    posture = np.linspace(-0.4, 0.4, 16)
    pipe.hold_posture(2.0, posture)
    np.testing.assert_array_equal(pipe.step(2.02, 0.3, None, hold=True).targets_rad, posture)
    pipe.gait.start(2.04)
    prev = posture
    for k in range(103, 200):
        out = pipe.step(k * PERIOD_S, 0.3, None).targets_rad
        assert np.max(np.abs(out - prev)) <= math.radians(2.0) + 1e-12
        prev = out


def test_the_roll_guard_trips_once_and_the_wave_ramps_down() -> None:
    guard = RollGuardParams(trip_deg=15.0, ramp_down_s=0.5)
    pipe = ControlPipeline(gait=GaitParams(ramp_time_s=0.5, roll_guard=guard))
    pipe.gait.start(0.0)
    for k in range(100):  # 2 s: the wave is up
        assert not pipe.step(k * PERIOD_S, 0.1, _imu(k * PERIOD_S, 0.0, 5.0)).roll_tripped
    assert pipe.gait.amplitude_rad == pytest.approx(math.radians(30.0))
    trips = [pipe.step(k * PERIOD_S, 0.1, _imu(k * PERIOD_S, 0.0, 20.0)) for k in range(100, 150)]
    assert [o.roll_tripped for o in trips].count(True) == 1 and trips[0].roll_tripped
    assert pipe.gait.roll_guard.tripped and pipe.gait.amplitude_rad == 0.0
    pitch_joints = trips[-1].targets_rad[2::2]  # joints 3, 5, ...: the wave (1 is the neck)
    np.testing.assert_array_equal(pitch_joints, np.zeros(7))
    yaw_joints = trips[-1].targets_rad[1::2]
    np.testing.assert_allclose(yaw_joints, -0.1)  # the steering stays (yaw_joint_sign = -1)


def test_the_follower_speed_command_drives_the_gait() -> None:
    pipe = ControlPipeline()
    pipe.gait.start(0.0)
    pipe.follow_speed(0.1, _follow(Speed.CREEP, 0.4), back_away=True)
    assert not pipe.gait.paused and not pipe.gait.reverse and pipe.gait.speed_scale == 0.4
    pipe.follow_speed(0.2, _follow(Speed.BACK, 0.7), back_away=True)
    assert not pipe.gait.paused and pipe.gait.reverse and pipe.gait.speed_scale == 0.7
    pipe.follow_speed(0.3, _follow(Speed.BACK, 0.7), back_away=False)  # the strip is not clear
    assert pipe.gait.paused
    pipe.follow_speed(0.4, _follow(Speed.CREEP, 0.2), back_away=False)
    assert not pipe.gait.paused and not pipe.gait.reverse and pipe.gait.speed_scale == 0.2
    pipe.follow_speed(0.5, _follow(Speed.STOP, 0.0), back_away=True)
    assert pipe.gait.paused and pipe.gait.speed_scale == 0.2
