"""The exploration task: the explorer's decisions and the navigator's explore mode."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.datatypes import CELL_FREE, CELL_UNKNOWN, OccupancyView, Path, Pose2D
from onboard.errors import InvalidState
from onboard.navigator import Mode, NavigatorParams
from onboard.navigator.explore import ExplorePhase, Explorer, ExplorerParams
from onboard.planning import PlanResult, PlanStatus
from onboard.planning.frontiers import ExploreParams, Frontier, FrontierChoice, find_frontiers
from tests.onboard.navigator.test_navigator import make_nav, plan_ok, run_ticks


def _frontier(x: float, y: float, utility: float = 1.0) -> Frontier:
    return Frontier((x, y), (x, y), 1.0, 5.0, 2.0, 0.1, utility)


def _choice(*goals: tuple[float, float]) -> FrontierChoice:
    if not goals:
        return FrontierChoice((), "no_frontier")
    return FrontierChoice(tuple(_frontier(x, y, -i) for i, (x, y) in enumerate(goals)), "")


def test_the_explorer_goes_frontier_after_frontier_and_then_home() -> None:
    e = Explorer(ExplorerParams(), (0.0, 0.0), 0.0)
    assert e.wants_decision(0.0)
    e.taken(0.0)
    act = e.on_choice(_choice((3.0, 0.0), (0.0, 4.0)), 0.0, 10.0)
    assert act.goal == (3.0, 0.0) and not act.done and "frontier at (3.00, 0.00)" in act.message
    assert e.phase is ExplorePhase.TRAVELLING and not e.wants_decision(5.0)
    assert e.wants_decision(10.0)  # looks again while travelling
    e.taken(10.0)
    assert e.on_choice(_choice((3.1, 0.2)), 10.0, 12.0).goal is None  # its frontier is there
    assert e.on_arrived(40.0) is None and e.wants_decision(40.0)
    # a frontier reached is done with: what is left of it is put aside, or the robot would be
    # sent to where it stands again and again (explore_closed chose one 16,311 times)
    assert e.excluded == [(3.0, 0.0)]
    e.taken(40.0)
    assert e.on_choice(_choice((0.0, 4.0)), 40.0, 20.0).goal == (0.0, 4.0)
    e.on_arrived(80.0)
    e.taken(80.0)
    home = e.on_choice(_choice(), 80.0, 30.0)
    assert home.goal == (0.0, 0.0) and "returning to the start" in home.message
    assert e.phase is ExplorePhase.RETURNING and not e.wants_decision(100.0)
    done = e.on_arrived(120.0)
    assert done is not None and done.done and "back at the start" in done.message
    assert e.done_s == 120.0 and len(e.chosen) == 2


def test_a_frontier_the_planner_fails_on_is_put_aside() -> None:
    e = Explorer(ExplorerParams(return_home=False), (0.0, 0.0), 0.0)
    e.taken(0.0)
    e.on_choice(_choice((3.0, 0.0)), 0.0, 1.0)
    assert e.on_plan_failed(1.0) is None
    assert e.excluded == [(3.0, 0.0)] and e.wants_decision(1.0)
    e.taken(1.0)
    act = e.on_choice(FrontierChoice((), "unreachable"), 1.0, 1.0)
    assert act.done and "no reachable frontier left" in act.message


@pytest.mark.parametrize(
    ("params", "t", "known", "why"),
    [
        (ExplorerParams(return_home=False, max_duration_s=100.0), 100.0, 0.0, "time limit"),
        (ExplorerParams(return_home=False, max_known_area_m2=50.0), 1.0, 60.0, "known area"),
    ],
)
def test_limits_end_the_exploration(
    params: ExplorerParams, t: float, known: float, why: str
) -> None:
    e = Explorer(params, (0.0, 0.0), 0.0)
    e.taken(0.0)
    act = e.on_choice(_choice((3.0, 0.0)), t, known)
    assert act.done and why in act.message


def test_too_many_failed_plans_end_it_and_a_home_that_cannot_be_reached_too() -> None:
    e = Explorer(ExplorerParams(max_plan_failures=2), (0.0, 0.0), 0.0)
    for k in range(2):
        e.taken(float(k))
        e.on_choice(_choice((3.0 + k, 0.0)), float(k), 1.0)
        e.on_plan_failed(float(k))
    e.taken(3.0)
    home = e.on_choice(_choice((9.0, 0.0)), 3.0, 1.0)
    assert home.goal == (0.0, 0.0) and "2 failed plans" in home.message
    fail = e.on_plan_failed(4.0)
    assert fail is not None and fail.done and "cannot be reached" in fail.message


def _unknown_beyond_view() -> OccupancyView:
    cells = np.full((120, 200), CELL_UNKNOWN, dtype=np.int8)
    cells[20:100, 0:100] = CELL_FREE  # known 5 m x 4 m from the robot, unknown to the east
    return OccupancyView(cells, 0.05, origin_x_m=-1.0, origin_y_m=-3.0)


def _straight_to(x: float, y: float) -> Path:
    n = 101
    curve = np.column_stack([np.linspace(0.0, x, n), np.linspace(0.0, y, n)])
    return Path(waypoints=np.array([[0.0, 0.0], [x, y]]), curve=curve)


def test_the_navigator_explores_plans_to_the_frontier_and_ends_on_stop() -> None:
    nav = make_nav(NavigatorParams())
    view = _unknown_beyond_view()
    nav.on_map(view, 0.0)
    assert nav.take_explore_request(0.0) is None  # not exploring
    nav.explore(0.0, return_home=True)
    assert nav.mode is Mode.PLANNING and nav.goal is None
    req = nav.take_explore_request(0.0)
    assert req is not None and nav.take_explore_request(0.0) is None  # one at a time
    choice = find_frontiers(req.view, (0.0, 0.0), 0.0, ExploreParams(), req.excluded)
    assert choice.best is not None
    nav.on_explore_result(req.request_id, choice, 20.0, 0.1)
    gx, gy = choice.best.goal
    assert nav.goal == (gx, gy)
    kinds = [e.kind for e in nav.drain_events()]
    assert "frontier_chosen" in kinds
    plan = nav.take_plan_request()
    assert plan is not None and plan.goal == (gx, gy)
    nav.on_plan_result(plan.request_id, plan_ok(_straight_to(gx, gy)), 0.2)
    assert nav.mode is Mode.TRACKING
    run_ticks(nav, 0.2, 10)
    nav.stop(1.0)
    e = nav.exploration
    assert e is not None and e.phase is ExplorePhase.DONE and "stopped" in e.done_reason
    assert any(ev.kind == "exploration_done" for ev in nav.drain_events())
    assert nav.take_explore_request(2.0) is None


def test_a_failed_plan_to_a_frontier_puts_it_aside_and_chooses_again() -> None:
    nav = make_nav(NavigatorParams())
    nav.on_map(_unknown_beyond_view(), 0.0)
    nav.explore(0.0, return_home=False)
    req = nav.take_explore_request(0.0)
    assert req is not None
    nav.on_explore_result(req.request_id, _choice((3.0, 0.0), (0.0, 1.5)), 20.0, 0.1)
    plan = nav.take_plan_request()
    assert plan is not None
    nav.on_plan_result(plan.request_id, PlanResult(PlanStatus.NO_ROUTE), 0.2)
    assert nav.mode is Mode.STOPPED
    again = nav.take_explore_request(0.3)
    assert again is not None and again.excluded == ((3.0, 0.0),)
    nav.on_explore_result(again.request_id, _choice((0.0, 1.5)), 20.0, 0.4)
    assert nav.mode is Mode.PLANNING and nav.goal == (0.0, 1.5)


def test_a_stale_decision_is_dropped_and_explore_is_refused_while_estopped() -> None:
    nav = make_nav(NavigatorParams())
    nav.on_map(_unknown_beyond_view(), 0.0)
    nav.explore(0.0)
    req = nav.take_explore_request(0.0)
    assert req is not None
    nav.estop(0.1)
    nav.on_explore_result(req.request_id, _choice((3.0, 0.0)), 1.0, 0.2)
    assert nav.mode is Mode.ESTOP and nav.goal is None
    with pytest.raises(InvalidState):
        nav.explore(0.3)
    nav.release_estop(0.4)
    assert nav.take_explore_request(0.5) is None  # a released e-stop never moves the robot


def test_an_operator_goal_ends_the_exploration() -> None:
    nav = make_nav(NavigatorParams())
    nav.on_map(_unknown_beyond_view(), 0.0)
    nav.explore(0.0)
    nav.set_goal(1.0, 0.0, None, 0.1)
    e = nav.exploration
    assert e is not None and e.phase is ExplorePhase.DONE
    assert nav.goal == (1.0, 0.0)
    assert Pose2D(0.0, 0.0, 0.0) == nav.pose
