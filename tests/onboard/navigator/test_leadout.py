"""The straight lead-out: the pure decision of onboard.navigator.leadout."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.datatypes import OccupancyView, Path, Pose2D
from onboard.navigator import NavigatorParams
from onboard.navigator.leadout import LeadOut, decide_lead_out
from onboard.planning import PlannerParams, PlanResult, PlanStatus
from onboard.planning.footprint import Beside
from tests.onboard.navigator.worlds import aligned, arc_plan, room, straight_then_left

HERE = Pose2D(0.0, 0.0, 0.0)


def _decide(
    view: OccupancyView | None,
    result: PlanResult | None = None,
    *,
    params: NavigatorParams | None = None,
    steering_rad: float = 0.0,
    pose: Pose2D = HERE,
) -> LeadOut | None:
    return decide_lead_out(
        arc_plan() if result is None else result,
        params=NavigatorParams() if params is None else params,
        planner=PlannerParams(),
        steering_rad=steering_rad,
        view=view,
        pose=pose,
    )


def test_a_first_turn_that_swings_the_body_into_an_obstacle_goes_straight_first() -> None:
    # The body lies along -x behind the head; a post 0.175 m to its right, 0.775 m behind
    # the head (a cell's centre), is where the body swings out when it bends into a left
    # turn. Going straight 1.65 - 0.775 + 0.1 m first leaves it behind the tail by then.
    lead = _decide(room((-0.775, -0.175)))
    assert lead is not None
    assert lead.beside.where is Beside.SWING_OUT
    assert lead.beside.behind_m == pytest.approx(0.775)
    assert lead.turn_at_m == pytest.approx(0.0)
    assert lead.length_m == pytest.approx(0.975)
    assert (lead.end.x_m, lead.end.y_m, lead.end.yaw_rad) == pytest.approx((0.975, 0.0, 0.0))
    curve = lead.line.curve
    assert tuple(curve[0]) == pytest.approx((0.0, 0.0))
    assert tuple(curve[-1]) == pytest.approx((0.975, 0.0))
    assert np.abs(curve[:, 1]).max() == 0.0
    assert lead.line.curvature_per_m is not None and not np.any(lead.line.curvature_per_m)
    message = lead.message(arc_plan())
    assert "turns 0.00 m ahead" in message
    assert "0.77 m behind the head on the body's right, where the body swings out" in message
    assert message.endswith("going 0.97 m straight ahead first")


def test_a_first_turn_that_curls_the_tail_into_an_obstacle_goes_straight_first() -> None:
    lead = _decide(room((-1.275, 0.075)))
    assert lead is not None and lead.beside.where is Beside.TAIL_CURL
    assert (lead.end.x_m, lead.end.y_m) == pytest.approx((0.475, 0.0))


def test_the_lead_out_runs_along_the_robots_heading() -> None:
    # the same post, the robot turned a quarter to the left: the post to its right is at +x
    pose = Pose2D(0.0, 0.0, math.pi / 2)
    lead = _decide(room((0.175, -0.775)), pose=pose)
    assert lead is not None
    assert (lead.end.x_m, lead.end.y_m) == pytest.approx((0.0, 0.975), abs=1e-12)
    assert lead.end.yaw_rad == pytest.approx(math.pi / 2)


@pytest.mark.parametrize(
    ("occupied", "why"),
    [
        (((-0.8, 0.2),), "on the inner side: the body swings away from it"),
        (((-0.8, -0.6),), "farther out than the swing and the clearance"),
        (((-0.8, -0.2), (0.5, 0.0)), "the strip ahead is not clear"),
        (((0.0, -0.2),), "beside the head: the body would need 1.72 m, more than 1.65 m"),
        (((-0.8, 0.075),), "beside the middle of the body on the inner side"),
        (((-1.275, 0.275),), "beside the tail, farther out than the clearance"),
        ((), "nothing beside the body"),
    ],
)
def test_no_lead_out_when_it_cannot_help(
    occupied: tuple[tuple[float, float], ...], why: str
) -> None:
    assert _decide(room(*occupied)) is None, why


def test_no_lead_out_when_disabled_bent_mapless_or_the_turn_comes_after_the_body_passed() -> None:
    view = room((-0.8, -0.2))
    assert _decide(view) is not None
    assert _decide(view, params=NavigatorParams(lead_out_max_m=0.0)) is None
    assert _decide(view, steering_rad=math.radians(3.0)) is None
    assert _decide(None) is None
    # a path straight for 1 m before it turns: the post is then behind the tail
    later = PlanResult(PlanStatus.OK, path=straight_then_left(1.0), stats=aligned())
    assert _decide(view, later) is None
    # a path without curvature, or none at all
    plain = arc_plan()
    assert plain.path is not None
    flat = Path(plain.path.waypoints, plain.path.curve)
    assert _decide(view, PlanResult(PlanStatus.OK, path=flat)) is None
    assert _decide(view, PlanResult(PlanStatus.NO_ROUTE)) is None
