"""Tests of onboard.control.head (neck-joint head stabilisation)."""

from __future__ import annotations

import math

import pytest

from onboard.control.head import HeadParams, HeadStabiliser
from onboard.datatypes import ImuSample


def _imu(t: float, pitch_deg: float, roll_deg: float = 0.0) -> ImuSample:
    return ImuSample(t, math.radians(roll_deg), math.radians(pitch_deg), 0.0)


def test_with_the_measured_neck_angle_the_target_is_q1_plus_pitch() -> None:
    head = HeadStabiliser(HeadParams(max_step_deg=90.0))
    target = head.neck_target(0.0, 0.3, _imu(0.0, 2.0), neck_angle_rad=0.1)
    assert target == pytest.approx(0.1 + math.radians(2.0))
    flipped = HeadStabiliser(HeadParams(max_step_deg=90.0, neck_sign=-1))
    assert flipped.neck_target(0.0, 0.3, _imu(0.0, 2.0), neck_angle_rad=0.1) == pytest.approx(
        0.1 - math.radians(2.0)
    )


def test_without_it_the_pitch_is_integrated_at_the_configured_rate() -> None:
    head = HeadStabiliser(HeadParams(integral_rate_per_s=25.0, max_step_deg=90.0))
    first = head.neck_target(0.0, 0.2, _imu(0.0, 4.0))
    assert first == pytest.approx(0.2)  # no elapsed time yet
    second = head.neck_target(0.02, 0.2, _imu(0.02, 4.0))
    assert second == pytest.approx(0.2 + 0.5 * math.radians(4.0))


def test_disabled_stale_or_bad_imu_falls_back_to_the_gait() -> None:
    off = HeadStabiliser(HeadParams(enabled=False))
    assert off.neck_target(0.0, 0.25, _imu(0.0, 5.0), neck_angle_rad=0.0) == 0.25
    head = HeadStabiliser(HeadParams(max_step_deg=90.0))
    assert head.neck_target(1.0, 0.1, _imu(0.5, 5.0), neck_angle_rad=0.0) == 0.1
    assert head.neck_target(1.0, 0.1, _imu(1.0, math.nan), neck_angle_rad=0.0) == 0.1


def test_correction_and_step_are_bounded() -> None:
    head = HeadStabiliser(HeadParams(max_correction_deg=10.0, max_step_deg=2.0))
    a = head.neck_target(0.0, 0.0, _imu(0.0, 0.0), neck_angle_rad=0.0)
    b = head.neck_target(0.02, 0.0, _imu(0.02, 60.0), neck_angle_rad=0.0)
    assert b - a == pytest.approx(math.radians(2.0))
    for k in range(20):
        b = head.neck_target(0.02 * k, 0.0, _imu(0.02 * k, 60.0), neck_angle_rad=0.0)
    assert b == pytest.approx(math.radians(10.0))


def test_head_level_gates_on_pitch_and_optionally_roll() -> None:
    head = HeadStabiliser(HeadParams(limit_deg=1.5))
    assert head.head_level(_imu(0.0, 1.4, roll_deg=10.0))
    assert not head.head_level(_imu(0.0, -1.6))
    assert not head.head_level(_imu(0.0, math.nan))
    gated = HeadStabiliser(HeadParams(limit_deg=1.5, roll_limit_deg=5.0))
    assert not gated.head_level(_imu(0.0, 1.0, roll_deg=6.0))
