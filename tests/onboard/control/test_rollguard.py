"""Tests of onboard.control.rollguard (the wave stops while the head rolls too far)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.control.rollguard import RollGuard, RollGuardParams
from onboard.datatypes import ImuSample


def _imu(t: float, roll_deg: float) -> ImuSample:
    return ImuSample(t, math.radians(roll_deg), 0.0, 0.0)


def test_trips_above_the_threshold_either_way() -> None:
    for sign in (1.0, -1.0):
        guard = RollGuard(RollGuardParams(trip_deg=15.0))
        assert not guard.update(0.0, _imu(0.0, sign * 14.9))
        assert guard.update(0.02, _imu(0.02, sign * 15.1))
        assert guard.trip_count == 1


def test_releases_only_after_the_roll_stayed_small_for_the_hold_time() -> None:
    guard = RollGuard(RollGuardParams(trip_deg=15.0, release_deg=6.0, hold_s=1.0))
    guard.update(0.0, _imu(0.0, 20.0))
    assert guard.update(0.5, _imu(0.5, 10.0))  # between the thresholds: still tripped
    assert guard.update(1.0, _imu(1.0, 5.0))  # calm from 1.0 s
    assert guard.update(1.5, _imu(1.5, 7.0))  # above release again: the hold restarts
    assert guard.update(2.0, _imu(2.0, 5.0))
    assert guard.update(2.9, _imu(2.9, 5.0))
    assert not guard.update(3.0, _imu(3.0, 5.0))
    assert guard.trip_count == 1


def test_stale_or_non_finite_samples_change_nothing() -> None:
    guard = RollGuard(RollGuardParams(stale_after_s=0.2))
    assert not guard.update(1.0, _imu(0.5, 40.0))  # half a second old
    assert not guard.update(1.0, _imu(1.0, math.nan))
    assert not guard.update(math.nan, _imu(1.0, 40.0))
    assert not guard.update(1.0, None)
    assert guard.update(1.0, _imu(1.0, 40.0))
    assert guard.update(5.0, _imu(1.0, 0.0))  # a stale calm sample does not release


def test_disabled_guard_never_trips_and_disabling_releases() -> None:
    assert not RollGuard(RollGuardParams(enabled=False)).update(0.0, _imu(0.0, 80.0))
    guard = RollGuard()
    assert guard.update(0.0, _imu(0.0, 80.0))
    guard.set_params(RollGuardParams(enabled=False))
    assert not guard.tripped
    guard.set_params(RollGuardParams())
    guard.reset()
    assert not guard.tripped and guard.trip_count == 0


def test_release_above_trip_is_refused() -> None:
    with pytest.raises(ValueError):
        RollGuardParams(trip_deg=10.0, release_deg=12.0)
    with pytest.raises(ValueError):
        RollGuardParams(trip_deg=0.0)


@settings(max_examples=100, deadline=None)
@given(rolls=st.lists(st.floats(-180.0, 180.0, allow_nan=False), min_size=1, max_size=80))
def test_never_released_while_the_roll_is_above_release(rolls: list[float]) -> None:
    p = RollGuardParams(trip_deg=15.0, release_deg=6.0, hold_s=0.1)
    guard = RollGuard(p)
    before = False
    for k, roll in enumerate(rolls):
        t = 0.02 * k
        tripped = guard.update(t, _imu(t, roll))
        if abs(roll) > p.trip_deg:
            assert tripped
        if before and abs(roll) >= p.release_deg:
            assert tripped  # a tripped guard holds while the roll is not below release
        before = tripped
