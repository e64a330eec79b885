"""Tests of onboard.control.los (paper eq. 3-4 and the cases it leaves out)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.control.los import LosGuidance, LosParams
from onboard.datatypes import Path


def _line(points: list[tuple[float, float]]) -> Path:
    return Path.polyline(np.array(points, dtype=np.float64))


def _arc(radius: float, angle: float, n: int = 200) -> Path:
    th = np.linspace(0.0, angle, n)
    pts = np.column_stack([radius * np.sin(th), radius * (1.0 - np.cos(th))])
    return Path(waypoints=pts[[0, -1]], curve=pts, curvature_per_m=np.full(n, 1.0 / radius))


def test_los_point_is_circle_intersection_on_the_segment() -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=1.0))
    los.set_path(_line([(0.0, 0.0), (10.0, 0.0)]))
    out = los.step((2.0, 0.6), 0.0)
    # circle of radius 1 around (2, 0.6) meets y = 0 at x = 2 + 0.8
    assert out.los_point == pytest.approx((2.8, 0.0))
    assert out.psi_los_rad == pytest.approx(math.atan2(-0.6, 0.8))
    assert out.heading_error_rad == pytest.approx(math.atan2(-0.6, 0.8))
    assert out.cross_track_m == pytest.approx(0.6)  # left of the path is positive
    assert out.progress_m == pytest.approx(2.0)
    assert not out.arrived
    right = los.step((2.5, -0.6), math.pi / 2)
    assert right.cross_track_m == pytest.approx(-0.6)
    assert right.heading_error_rad == pytest.approx(math.atan2(0.6, 0.8) - math.pi / 2)


def test_far_from_the_path_steers_back_at_45_degrees() -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=0.5))
    los.set_path(_line([(0.0, 0.0), (10.0, 0.0)]))
    out = los.step((3.0, 2.0), 0.0)
    assert out.lookahead_m == pytest.approx(math.hypot(2.0, 0.5))
    assert out.los_point[1] == pytest.approx(0.0)
    assert out.psi_los_rad == pytest.approx(-math.atan2(2.0, 0.5))


def test_segment_switch_inside_acceptance_radius_on_a_coarse_polyline() -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=1.0, acceptance_radius_m=0.3))
    los.set_path(_line([(0.0, 0.0), (5.0, 0.0), (5.0, 5.0)]))
    out = los.step((3.0, 0.0), 0.0)
    assert out.segment_index == 0
    assert out.los_point == pytest.approx((4.0, 0.0))
    out = los.step((4.5, 0.0), 0.0)
    # the first segment ends inside the circle: the LOS point is on the next one
    assert out.los_point == pytest.approx((5.0, math.sqrt(1.0 - 0.25)))
    out = los.step((4.8, 0.05), 0.0)
    assert out.segment_index == 1


def test_dense_curve_and_its_curvature() -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=0.5))
    path = _arc(1.5, math.pi / 2)
    los.set_path(path)
    th = 0.4
    pos = (1.5 * math.sin(th), 1.5 * (1 - math.cos(th)))
    out = los.step(pos, th)
    assert out.cross_track_m == pytest.approx(0.0, abs=1e-3)
    assert out.curvature_per_m == pytest.approx(1 / 1.5)
    assert out.progress_m == pytest.approx(1.5 * th, abs=1e-3)
    assert math.dist(out.los_point, pos) == pytest.approx(0.5, abs=1e-6)
    assert out.heading_error_rad > 0.0  # the arc turns left
    # without the given curvature, the estimate from the points agrees
    los2 = LosGuidance(LosParams(guidance="circle", lookahead_m=0.5))
    los2.set_path(Path.polyline(path.curve))
    assert los2.step(pos, th).curvature_per_m == pytest.approx(1 / 1.5, rel=1e-3)
    inside = los.step((pos[0] * 0.9, pos[1] + 0.05), th)
    assert inside.cross_track_m > 0.0  # inside a left turn = left of the path


def test_curvature_ahead_previews_the_path() -> None:
    # 1 m straight, then a left arc of 0.5 m radius: 0.2 m before the arc the preview sees it
    th = np.linspace(0.0, math.pi / 2, 80)
    arc = np.column_stack([1.0 + 0.5 * np.sin(th), 0.5 * (1.0 - np.cos(th))])
    straight = np.column_stack([np.linspace(0.0, 1.0, 51)[:-1], np.zeros(50)])
    pts = np.vstack([straight, arc])
    kappa = np.concatenate([np.zeros(50), np.full(80, 2.0)])
    path = Path(waypoints=pts[[0, -1]], curve=pts, curvature_per_m=kappa)
    plain = LosGuidance(LosParams())
    ahead = LosGuidance(LosParams(curvature_preview_m=0.25))
    plain.set_path(path)
    ahead.set_path(path)
    at = plain.step((0.8, 0.0), 0.0)
    assert at.curvature_per_m == 0.0 and at.curvature_ahead_per_m == 0.0
    out = ahead.step((0.8, 0.0), 0.0)
    assert out.curvature_per_m == 0.0
    assert out.curvature_ahead_per_m == pytest.approx(2.0)
    early = LosGuidance(LosParams(curvature_preview_m=0.25))
    early.set_path(path)
    assert early.step((0.7, 0.0), 0.0).curvature_ahead_per_m == 0.0  # 0.95 m: still straight
    # past the goal the preview holds the last sample's curvature
    end = ahead.step((1.45, 0.45), math.pi / 2)
    assert end.curvature_ahead_per_m == pytest.approx(2.0)


def test_last_segment_goal_and_arrival() -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=1.0, goal_tolerance_m=0.1))
    los.set_path(_line([(0.0, 0.0), (3.0, 0.0)]))
    out = los.step((2.5, 0.2), 0.0)
    assert out.los_point == pytest.approx((3.0, 0.0))  # goal inside the circle
    assert not out.arrived
    assert out.remaining_m == pytest.approx(0.5)
    assert los.step((2.95, 0.0), 0.0).arrived
    assert los.step((2.0, 0.0), 0.0).arrived  # latched
    # passing the goal's normal line also counts
    los.set_path(_line([(0.0, 0.0), (3.0, 0.0)]))
    assert not los.step((2.5, 0.3), 0.0).arrived
    assert los.step((3.05, 0.3), 0.0).arrived


def test_progress_never_goes_backwards_and_self_approach_is_not_shortcut() -> None:
    # a hairpin: out along y = 0, back along y = 0.3
    los = LosGuidance(
        LosParams(guidance="circle", lookahead_m=0.2, acceptance_radius_m=0.1, search_window_m=0.5)
    )
    los.set_path(_line([(0.0, 0.0), (3.0, 0.0), (3.0, 0.3), (0.0, 0.3)]))
    out = los.step((0.5, 0.14), 0.0)
    assert out.segment_index == 0
    assert out.los_point[1] == pytest.approx(0.0)
    s0 = out.progress_m
    back = los.step((0.2, 0.0), 0.0)
    assert back.progress_m >= s0


def test_path_replaced_mid_run() -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=0.5))
    los.set_path(_line([(0.0, 0.0), (10.0, 0.0)]))
    los.step((5.0, 0.0), 0.0)
    los.set_path(_line([(5.0, 0.0), (5.0, 5.0)]))
    out = los.step((5.0, 0.1), 0.0)
    assert out.progress_m == pytest.approx(0.1)
    assert out.psi_los_rad == pytest.approx(math.pi / 2)
    assert not out.arrived


def test_new_path_that_returns_to_its_start_is_entered_at_the_start() -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=0.5))
    los.set_path(_line([(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (0.0, 0.02)]))
    out = los.step((0.0, 0.0), 0.0)
    assert out.segment_index == 0
    assert out.los_point == pytest.approx((0.5, 0.0))


def test_degenerate_inputs() -> None:
    los = LosGuidance(LosParams(guidance="circle"))
    with pytest.raises(RuntimeError):
        los.step((0.0, 0.0), 0.0)
    los.set_path(_line([(1.0, 1.0), (1.0, 1.0)]))
    out = los.step((0.0, 1.0), 0.0)
    assert out.los_point == pytest.approx((1.0, 1.0))
    assert los.step((1.0, 1.05), 0.0).arrived
    with pytest.raises(ValueError):
        los.step((math.nan, 0.0), 0.0)
    with pytest.raises(ValueError):
        LosParams(guidance="circle", lookahead_m=0.2, acceptance_radius_m=0.3)
    with pytest.raises(ValueError):
        LosGuidance().set_path(_line([(0.0, 0.0), (math.inf, 0.0)]))


def test_adaptive_lookahead_grows_with_cross_track() -> None:
    los = LosGuidance(
        LosParams(guidance="circle", lookahead_m=0.3, lookahead_gain=2.0, lookahead_max_m=1.0)
    )
    los.set_path(_line([(0.0, 0.0), (10.0, 0.0)]))
    assert los.step((1.0, 0.1), 0.0).lookahead_m == pytest.approx(0.5)
    assert los.step((1.0, 0.9), 0.0).lookahead_m == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(
    pts=st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5)), min_size=2, max_size=8),
    moves=st.lists(st.tuples(st.floats(-5, 5), st.floats(-5, 5), st.floats(-4, 4)), max_size=20),
)
def test_any_path_and_pose_give_finite_output_and_monotone_progress(
    pts: list[tuple[float, float]], moves: list[tuple[float, float, float]]
) -> None:
    los = LosGuidance(LosParams(guidance="circle", lookahead_m=0.5))
    los.set_path(_line(pts))
    last = -1.0
    for x, y, yaw in moves:
        out = los.step((x, y), yaw)
        assert math.isfinite(out.heading_error_rad) and -math.pi <= out.heading_error_rad < math.pi
        assert math.isfinite(out.cross_track_m) and math.isfinite(out.curvature_per_m)
        assert out.progress_m >= last
        last = out.progress_m


def test_tangent_guidance_aims_along_the_path_tangent() -> None:
    los = LosGuidance(LosParams(guidance="tangent", lookahead_m=0.3))
    los.set_path(_arc(1.5, math.pi / 2))
    th = 0.5
    on = los.step((1.5 * math.sin(th), 1.5 * (1 - math.cos(th))), th)
    assert on.psi_los_rad == pytest.approx(th, abs=2e-3)  # no chord bias on the arc
    off = los.step(
        (1.5 * math.sin(th) + 0.1 * math.sin(th), 1.5 * (1 - math.cos(th)) - 0.1 * math.cos(th)), th
    )
    assert off.cross_track_m == pytest.approx(-0.1, abs=2e-3)
    assert off.psi_los_rad == pytest.approx(th + math.atan2(0.1, 0.3), abs=5e-3)
