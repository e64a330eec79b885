"""Tests of onboard.control.steering (paper eq. 7-8)."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.control.steering import PdSteering, SteeringParams

PAPER = SteeringParams(
    k_p=0.05,
    k_d_s=0.02,
    u_lim_deg=15.0,
    rate_hz=10.0,
    derivative_tau_s=0.0,
    u_rate_limit_dps=None,
    cross_track_integral_gain=0.0,
)


def test_incremental_law_matches_eq7_8() -> None:
    pd = PdSteering(PAPER)
    e0, e1 = 0.1, 0.12
    u0 = pd.step(0.0, e0)
    assert u0 == pytest.approx(0.05 * e0)  # no derivative on the first update
    u1 = pd.step(0.1, e1)
    assert u1 == pytest.approx(u0 + 0.05 * e1 + 0.02 * (e1 - e0) / 0.1)


def test_positive_error_turns_left_and_u_is_clamped() -> None:
    pd = PdSteering(PAPER)
    u = 0.0
    for k in range(200):
        u = pd.step(0.1 * k, 1.0)
    assert u == pytest.approx(math.radians(15.0))
    for k in range(200, 230):
        u = pd.step(0.1 * k, -1.0)
    assert u < 0.0  # no wind-up beyond the limit: it comes back at once


def test_updates_only_at_the_configured_rate() -> None:
    pd = PdSteering(PAPER)
    u0 = pd.step(0.0, 0.2)
    assert pd.step(0.05, 0.2) == u0  # 20 Hz call, 10 Hz law: held
    assert pd.step(0.1, 0.2) != u0
    assert pd.step(0.05, 0.2) == pd.u_rad  # time went back: held


def test_derivative_is_filtered() -> None:
    raw = PdSteering(PAPER)
    filt = PdSteering(PAPER.model_copy(update={"derivative_tau_s": 0.5, "k_p": 0.0}))
    raw0 = PdSteering(PAPER.model_copy(update={"k_p": 0.0}))
    for pd in (raw, filt, raw0):
        pd.step(0.0, 0.0)
    assert abs(filt.step(0.1, 0.1)) < abs(raw0.step(0.1, 0.1))


def test_feed_forward_and_proportional_terms() -> None:
    p = PAPER.model_copy(update={"k_p": 0.0, "k_d_s": 0.0, "curvature_ff_m": 0.2})
    pd = PdSteering(p)
    assert pd.step(0.0, 0.0, curvature_per_m=0.5) == pytest.approx(0.1)
    pd = PdSteering(p.model_copy(update={"curvature_ff_m": 0.0, "proportional_gain": 2.0}))
    assert pd.step(0.0, 0.05) == pytest.approx(0.1)
    assert pd.step(0.1, -0.05) == pytest.approx(-0.1)  # not accumulated


def test_cross_track_integral_turns_against_a_steady_offset() -> None:
    p = PAPER.model_copy(update={"cross_track_integral_gain": 1.0})
    pd = PdSteering(p)
    u = 0.0
    for k in range(30):
        u = pd.step(0.1 * k, 0.0, cross_track_m=0.03)  # left of the path
    assert u < 0.0  # steers right


def test_a_large_integral_gain_never_wraps_the_correction_round() -> None:
    # k_i = 20 with a 1 m s limit could ask for 20 rad of correction, which wraps to a turn the
    # wrong way; the integral is held at pi/2 / k_i instead, so a steady offset to the left
    # keeps steering right, down to the limit
    p = PAPER.model_copy(
        update={"k_p": 0.5, "cross_track_integral_gain": 20.0, "u_rate_limit_dps": None}
    )
    pd = PdSteering(p)
    for k in range(600):
        u = pd.step(0.1 * k, 0.0, cross_track_m=0.04)
        assert u <= 0.0
    assert u == pytest.approx(-math.radians(p.u_lim_deg))
    assert pd._xt_integral_ms == pytest.approx(math.pi / 2 / 20.0)


def test_non_finite_inputs_hold_u_and_reset_clears() -> None:
    pd = PdSteering(PAPER)
    u = pd.step(0.0, 0.3)
    assert pd.step(0.1, math.nan) == u
    assert pd.step(0.2, 0.1, curvature_per_m=math.inf) == u
    pd.reset()
    assert pd.u_rad == 0.0


@settings(max_examples=100, deadline=None)
@given(
    errors=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=1, max_size=50),
    lim=st.floats(1.0, 60.0),
)
def test_u_always_within_the_limit(errors: list[float], lim: float) -> None:
    p = SteeringParams(u_lim_deg=lim, proportional_gain=3.0, curvature_ff_m=5.0)
    pd = PdSteering(p)
    for k, e in enumerate(errors):
        u = pd.step(0.1 * k, e, curvature_per_m=e if math.isfinite(e) else 0.0)
        assert math.isfinite(u) and abs(u) <= math.radians(lim) + 1e-12


def test_slew_limit_bounds_the_change_of_u() -> None:
    pd = PdSteering(PAPER.model_copy(update={"u_rate_limit_dps": 2.0, "k_p": 1.0}))
    u0 = pd.step(0.0, 0.0)
    u1 = pd.step(0.1, 1.0)
    assert u1 - u0 == pytest.approx(math.radians(0.2))


def test_an_integral_wound_up_near_the_path_unwinds_once_the_head_is_out_of_the_zone() -> None:
    # a long arc held the head 3.5 cm left of the path (inside the zone): the integral winds
    # up to its limit. Then the path bends away and the head ends up 20 cm to the right, with
    # the LOS asking to turn left. A frozen integral would cancel that request for good (the
    # head was seen held 23 cm off for 90 s); it must unwind and let the robot steer back.
    p = SteeringParams()
    assert p.cross_track_integral_gain > 0.0
    pd = PdSteering(p)
    t = 0.0
    for _ in range(2000):
        t += 0.1
        pd.step(t, 0.0, cross_track_m=0.035)
    wound = pd._xt_integral_ms
    assert wound > 0.0
    # 40 s: the slew limit (2 deg/s) takes 30 s from one limit to the other
    for _ in range(400):
        t += 0.1
        u = pd.step(t, 0.45, cross_track_m=-0.20)
    assert pd._xt_integral_ms == pytest.approx(0.0)  # unwound down to zero, not through it
    assert u == pytest.approx(math.radians(p.u_lim_deg))  # steering back left, hard


def test_far_from_the_path_the_integral_does_not_wind_up() -> None:
    # approaching from 0.3 m off: nothing accumulates outside the zone
    pd = PdSteering(SteeringParams())
    for k in range(600):
        pd.step(0.1 * k, 0.2, cross_track_m=-0.3)
    assert pd._xt_integral_ms == 0.0
