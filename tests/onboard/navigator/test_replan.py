"""The verdict on a plan, and plan requests: the pure decisions of onboard.navigator.replan."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from onboard.datatypes import Path, Pose2D
from onboard.navigator import Mode, NavigatorParams
from onboard.navigator.replan import (
    AskAgain,
    BackUpFirst,
    CarryOn,
    GiveUp,
    LeadOutFirst,
    PlanReason,
    PlanRequest,
    Situation,
    Stale,
    TakePath,
    Verdict,
    commit_point,
    plan_verdict,
)
from onboard.planning import PlannerParams, PlanResult, PlanStats, PlanStatus, ReplanReason
from tests.onboard.navigator.worlds import arc_plan, room, squeezable_plan

GOAL = (1.0, 1.0)
HERE = Pose2D(0.0, 0.0, 0.0)


def _line(x1: float = 4.0, n: int = 401) -> Path:
    curve = np.column_stack([np.linspace(0.0, x1, n), np.zeros(n)])
    return Path(waypoints=curve[[0, -1]], curve=curve, curvature_per_m=np.zeros(n))


def _now(**changes: object) -> Situation:
    base = Situation(
        mode=Mode.PLANNING,
        goal=GOAL,
        queued=False,
        path=None,
        progress_index=0,
        clear_ahead_m=0.0,
        backed_m=0.0,
        steering_rad=0.0,
        view=room(),
        pose=HERE,
    )
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]


def _req(**changes: object) -> PlanRequest:
    base = PlanRequest(1, HERE, GOAL, PlanReason.NEW_GOAL)
    return dataclasses.replace(base, **changes)  # type: ignore[arg-type]


def _verdict(
    result: PlanResult,
    now: Situation | None = None,
    req: PlanRequest | None = None,
    params: NavigatorParams | None = None,
) -> Verdict:
    return plan_verdict(
        _req() if req is None else req,
        result,
        _now() if now is None else now,
        NavigatorParams() if params is None else params,
        PlannerParams(),
    )


def test_a_first_plan_is_taken() -> None:
    plan = arc_plan()
    verdict = _verdict(plan)
    assert verdict == TakePath(plan.path, plan.describe())  # type: ignore[arg-type]


@pytest.mark.parametrize(
    "now",
    [
        _now(goal=None),  # cancelled meanwhile
        _now(goal=(2.0, 0.0)),  # another goal
        _now(queued=True),  # a newer request waits
        _now(mode=Mode.STOPPED),
        _now(mode=Mode.BACKING),
        _now(mode=Mode.ESTOP),
    ],
)
def test_stale_answers_are_dropped(now: Situation) -> None:
    assert _verdict(arc_plan(), now) == Stale()
    assert _verdict(PlanResult(PlanStatus.NO_ROUTE), now) == Stale()


def test_a_plan_on_from_a_path_no_longer_tracked_is_dropped() -> None:
    old, other = _line(), _line()
    req = _req(commit_index=150, commit_path=old, reason=PlanReason.PATH_BLOCKED)
    tracking = _now(mode=Mode.TRACKING, path=old, clear_ahead_m=math.inf)
    assert isinstance(_verdict(arc_plan(), tracking, req), TakePath)
    assert _verdict(arc_plan(), dataclasses.replace(tracking, path=other), req) == Stale()
    assert _verdict(arc_plan(), _now(path=old), req) == Stale()  # no longer tracking


def test_no_plan_from_a_point_ahead_asks_again_from_the_robot() -> None:
    old = _line()
    req = _req(commit_index=150, commit_path=old, reason=PlanReason.PATH_BLOCKED)
    tracking = _now(mode=Mode.TRACKING, path=old, clear_ahead_m=math.inf)
    verdict = _verdict(PlanResult(PlanStatus.NO_ROUTE), tracking, req)
    assert verdict == AskAgain(PlanReason.PATH_BLOCKED)


def test_a_plan_from_ahead_is_stitched_onto_the_stretch_kept() -> None:
    old = _line()
    req = _req(commit_index=150, commit_path=old, reason=PlanReason.PATH_BLOCKED)
    tracking = _now(mode=Mode.TRACKING, path=old, progress_index=100, clear_ahead_m=math.inf)
    new = arc_plan(1.5)
    verdict = _verdict(new, tracking, req)
    assert isinstance(verdict, TakePath)
    assert verdict.message == new.describe() + "; the next 0.50 m of the last path kept"
    assert tuple(verdict.path.curve[0]) == pytest.approx((1.0, 0.0))  # from the robot on
    assert tuple(verdict.path.curve[50]) == pytest.approx((1.5, 0.0))  # the new one begins
    assert new.path is not None and verdict.path.curve.shape[0] == 50 + new.path.curve.shape[0]


def test_a_squeezed_first_plan_backs_up_first_but_a_replan_while_tracking_does_not() -> None:
    plan = squeezable_plan(aligned=False)
    verdict = _verdict(plan)
    assert isinstance(verdict, BackUpFirst) and verdict.result is plan
    assert verdict.back_up.why == "cannot leave along the heading"
    tracking = _now(mode=Mode.TRACKING, path=_line(), clear_ahead_m=math.inf)
    assert isinstance(_verdict(plan, tracking), TakePath)
    # nor the plan that answers a lead-out, nor one when no back-up distance is left
    assert isinstance(_verdict(plan, req=_req(lead_out=_line(0.5, 26))), TakePath)
    assert isinstance(_verdict(plan, _now(backed_m=0.6)), TakePath)


def test_a_first_plan_that_turns_too_soon_goes_straight_first() -> None:
    plan = arc_plan()
    now = _now(view=room((-0.775, -0.175)))
    verdict = _verdict(plan, now)
    assert isinstance(verdict, LeadOutFirst) and verdict.result is plan
    assert verdict.lead_out.end.x_m == pytest.approx(0.975)
    # backing up wins when the plan is squeezed too and the strip behind is clear
    squeezed = dataclasses.replace(plan, stats=PlanStats(heading_aligned=False))
    assert isinstance(_verdict(squeezed, now), LeadOutFirst)  # the post is in that strip
    beside_only = _now(view=room((-0.775, -0.32)))  # within the swing, clear of the strip
    assert isinstance(_verdict(plan, beside_only), LeadOutFirst)
    assert isinstance(_verdict(squeezed, beside_only), BackUpFirst)


def test_the_plan_from_the_end_of_a_lead_out_is_stitched_onto_it() -> None:
    line = _line(0.975, 50)
    new = arc_plan(0.975)
    req = _req(reason=PlanReason.LEAD_OUT, lead_out=line, fallback=arc_plan())
    verdict = _verdict(new, _now(view=room((-0.775, -0.175))), req)
    assert isinstance(verdict, TakePath) and verdict.note == ""
    assert verdict.message == new.describe() + " after 0.97 m straight ahead"
    assert tuple(verdict.path.curve[0]) == pytest.approx((0.0, 0.0))
    assert tuple(verdict.path.curve[49]) == pytest.approx((0.975, 0.0))


def test_no_plan_from_the_end_of_a_lead_out_takes_the_first_one() -> None:
    first = arc_plan()
    req = _req(reason=PlanReason.LEAD_OUT, lead_out=_line(0.975, 50), fallback=first)
    failed = PlanResult(PlanStatus.NO_ROUTE)
    verdict = _verdict(failed, req=req)
    assert isinstance(verdict, TakePath)
    assert verdict.path is first.path and verdict.message == first.describe()
    assert verdict.note == (
        f"no path from the end of the straight lead-out ({failed.describe()}); "
        "taking the one from the robot's pose"
    )


def _timed_out() -> PlanResult:
    return PlanResult(PlanStatus.NO_ROUTE, stats=PlanStats(timed_out=True))


@pytest.mark.parametrize(
    ("result", "clear_m", "params", "carries_on"),
    [
        (PlanResult(PlanStatus.CANNOT_SMOOTH), 3.0, None, True),
        (_timed_out(), 3.0, None, True),  # the search was cut short: more map may help
        (PlanResult(PlanStatus.NO_ROUTE), 3.0, None, False),  # no route: final
        (PlanResult(PlanStatus.GOAL_IN_OBSTACLE), 3.0, None, False),
        (PlanResult(PlanStatus.CANNOT_SMOOTH), 0.9, None, False),  # blocked near the robot
        (PlanResult(PlanStatus.CANNOT_SMOOTH), 3.0, NavigatorParams(blocked_carry_on_m=0), False),
    ],
)
def test_a_failed_replan_carries_on_only_where_more_map_can_show_a_way(
    result: PlanResult, clear_m: float, params: NavigatorParams | None, carries_on: bool
) -> None:
    tracking = _now(mode=Mode.TRACKING, path=_line(), clear_ahead_m=clear_m)
    req = _req(reason=PlanReason.PATH_BLOCKED)
    verdict = _verdict(result, tracking, req, params)
    if carries_on:
        assert verdict == CarryOn(result.describe(), clear_m)
    else:
        assert verdict == GiveUp(result.describe())


def test_a_failed_first_plan_gives_up() -> None:
    failed = PlanResult(PlanStatus.CANNOT_SMOOTH)
    assert _verdict(failed) == GiveUp(failed.describe())


def test_the_commit_point_lies_ahead_on_a_path_clear_for_twice_as_far() -> None:
    path = _line()  # 4 m in 1 cm samples
    ahead = commit_point(path, 100, 1.004, 0.5, math.inf)
    assert ahead is not None
    pose, index = ahead
    assert pose.x_m == pytest.approx(1.51, abs=0.011) and pose.yaw_rad == 0.0
    assert tuple(path.curve[index]) == (pose.x_m, pose.y_m)
    assert commit_point(path, 100, 1.004, 0.5, 0.99) is None  # clear for less than 1 m
    assert commit_point(path, 100, 1.004, 0.0, math.inf) is None  # disabled
    assert commit_point(path, 360, 3.6, 0.5, math.inf) is None  # the goal is about as near


def test_every_path_check_verdict_has_its_reason() -> None:
    for check in ReplanReason:
        reason = PlanReason.after_check(check)
        assert reason == f"the path check says {check.value}"
