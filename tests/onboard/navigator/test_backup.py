"""Backing up and backing away: the pure decisions of onboard.navigator.backup."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.datatypes import OccupancyView, Pose2D
from onboard.navigator import NavigatorParams
from onboard.navigator.backup import (
    BackUp,
    back_away_clear,
    back_up_over,
    backed_m,
    decide_back_up,
    room_to_back,
    squeezed,
)
from onboard.planning import PlannerParams, PlanResult, PlanStats
from onboard.planning.footprint import Strip
from tests.onboard.navigator.worlds import room, squeezable_plan

P = NavigatorParams()
PP = PlannerParams()
STRIP = Strip.of(PP)
HERE = Pose2D(0.0, 0.0, 0.0)


def _decide(
    result: PlanResult,
    view: OccupancyView | None,
    *,
    params: NavigatorParams = P,
    planner: PlannerParams = PP,
    backed: float = 0.0,
    steering_rad: float = 0.0,
) -> BackUp | None:
    return decide_back_up(
        result,
        params=params,
        planner=planner,
        backed_m=backed,
        steering_rad=steering_rad,
        view=view,
        pose=HERE,
    )


@pytest.mark.parametrize(
    ("stats", "why"),
    [
        (PlanStats(heading_aligned=False), "cannot leave along the heading"),
        (
            PlanStats(heading_aligned=True, clearance_margin_m=-0.0775, turn_swing_m=0.15),
            "leaves along the heading only by giving up part of the clearance margin",
        ),
        (PlanStats(heading_aligned=True, clearance_margin_m=0.0, turn_swing_m=0.15), ""),
        # the first turn keeps no outer room, lost within a body length (1.65 m) of the start
        (
            PlanStats(
                heading_aligned=True,
                clearance_margin_m=0.15,
                turn_swing_m=0.0,
                outer_room_lost_m=0.4,
            ),
            "keeps no room for the body's swing in its first turn",
        ),
        (
            PlanStats(
                heading_aligned=True,
                clearance_margin_m=0.15,
                turn_swing_m=0.0,
                outer_room_lost_m=1.6,
            ),
            "keeps no room for the body's swing in its first turn",
        ),
        # lost in a turn far ahead: backing up would not change it
        (
            PlanStats(
                heading_aligned=True,
                clearance_margin_m=0.15,
                turn_swing_m=0.0,
                outer_room_lost_m=3.0,
            ),
            "",
        ),
        (
            PlanStats(
                heading_aligned=True,
                clearance_margin_m=0.15,
                turn_swing_m=0.15,
                outer_room_lost_m=math.inf,
            ),
            "",
        ),
    ],
)
def test_a_squeezed_plan_is_named_with_its_reason(stats: PlanStats, why: str) -> None:
    assert squeezed(stats, turn_swing_m=0.15, body_length_m=1.65) == why


@pytest.mark.parametrize(
    ("occupied", "backs_up"),
    [
        ((-1.75, 0.0), False),  # the tail's end is 1.65 m back, plus the 0.15 m step
        ((-1.0, 0.15), False),  # beside the body, within its clearance
        ((-2.1, 0.0), True),  # beyond the step and the clearance
        ((-1.0, 0.3), True),  # beside, outside the clearance
        ((0.1, 0.0), True),  # ahead of the head: what it backs away from
    ],
)
def test_backing_up_needs_the_strip_behind_the_body_clear(
    occupied: tuple[float, float], backs_up: bool
) -> None:
    decision = _decide(squeezable_plan(aligned=False), room(occupied))
    if backs_up:
        assert decision == BackUp("cannot leave along the heading", 0.15)
    else:
        assert decision is None


def test_no_back_up_for_a_plan_that_is_not_squeezed() -> None:
    assert _decide(squeezable_plan(aligned=True), room()) is None
    assert _decide(squeezable_plan(aligned=True, margin_m=-0.1), room()) is not None


def test_no_back_up_without_a_map_with_the_body_bent_or_when_disabled() -> None:
    plan = squeezable_plan(aligned=False)
    assert _decide(plan, room()) is not None
    assert _decide(plan, None) is None
    assert _decide(plan, room(), steering_rad=math.radians(2.5)) is None
    assert _decide(plan, room(), steering_rad=math.radians(-1.5)) is not None
    assert _decide(plan, room(), params=NavigatorParams(backup_step_m=0.0)) is None
    assert _decide(plan, room(), planner=PlannerParams(heading_lead_in=False)) is None


def test_backing_up_stops_at_the_most_for_one_goal() -> None:
    plan = squeezable_plan(aligned=False)
    params = NavigatorParams(backup_step_m=0.2, backup_max_m=0.4)
    assert _decide(plan, room(), params=params, backed=0.2) == BackUp(
        "cannot leave along the heading", 0.2
    )
    assert _decide(plan, room(), params=params, backed=0.4) is None


def test_the_back_up_says_what_it_does_and_why() -> None:
    plan = squeezable_plan(aligned=False)
    message = BackUp("cannot leave along the heading", 0.15).message(plan)
    assert message.startswith(f"the path found ({plan.describe()}) cannot leave along the")
    assert "backing up 0.15 m, tail first" in message


def test_backed_is_measured_straight_back_along_the_start_heading() -> None:
    start = Pose2D(1.0, 1.0, math.pi / 2)  # facing +y
    assert backed_m(start, Pose2D(1.0, 0.7, 0.3)) == pytest.approx(0.3)
    assert backed_m(start, Pose2D(1.4, 1.0, 0.0)) == pytest.approx(0.0, abs=1e-12)  # sideways
    assert backed_m(start, Pose2D(1.0, 1.2, 0.0)) == pytest.approx(-0.2)  # crept forwards
    assert backed_m(None, Pose2D(5.0, 5.0, 0.0)) == 0.0


def test_a_back_up_is_over_once_it_covered_its_step_or_ran_out_of_time() -> None:
    params = NavigatorParams(backup_step_m=0.15, backup_timeout_s=30.0)
    assert back_up_over(0.1, 29.9, params) is None
    assert back_up_over(0.15, 1.0, params) == "done"
    assert back_up_over(0.0, 30.0, params) == "time limit reached"
    assert back_up_over(0.2, 40.0, params) == "done"


def test_the_strip_still_to_back_into_shrinks_as_the_back_up_goes() -> None:
    view = room((-1.93, 0.0))  # a cell centred 1.925 m behind the head
    assert not room_to_back(view, HERE, 0.0, P, STRIP)  # 1.65 + 0.15 m + the clearance
    assert room_to_back(view, HERE, 0.15, P, STRIP)  # the step done: 1.65 m + the clearance
    assert room_to_back(view, HERE, 0.3, P, STRIP)


def test_backing_away_checks_the_strip_behind_the_tail_along_the_track() -> None:
    head = Pose2D(2.0, 0.0, 0.0)
    view = room((1.02, 0.0))  # under the body's middle: where the body lies now
    trail = [(float(x), 0.0) for x in np.arange(0.0, 2.05, 0.1)]
    # the tail is at 0.35 m: what lies ahead of it is the body's own place
    assert back_away_clear(view, head, trail, P, STRIP)
    # before the head has come a body length the strip is checked from the head
    assert not back_away_clear(view, head, trail[-3:], P, STRIP)
    assert not back_away_clear(room((0.12, 0.0)), head, trail, P, STRIP)  # behind the tail
