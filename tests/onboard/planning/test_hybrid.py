"""The curvature search (hybrid A*): where no route smooths, a curve is searched directly."""

import itertools
import math

import numpy as np
import pytest

from onboard.datatypes import Pose2D
from onboard.planning import Planner, PlannerParams, PlanStatus
from onboard.planning.collision import GridChecker
from onboard.planning.hybrid import curvature_search
from tests.onboard.planning.exact import polyline_hits
from tests.onboard.planning.maps import fin_beside_wall, folded_lanes
from tests.onboard.planning.test_planner import (
    _cells,
    _inflated,
    _inflated_with_carves,
    _min_clearance_m,
)

# A U-turn round a wall's end between lanes 0.85 m wide: the taut route hugs the wall's end on
# both sides and no arc of the 0.35 m floor fits between its corners.
LANE = 0.85
START = Pose2D(4.6, LANE / 2.0, 0.0)
GOAL = (1.0, LANE + 0.12 + LANE / 2.0)


def _params(**changes: object) -> PlannerParams:
    """The planner's parameters with a wall-clock budget no loaded machine reaches: the budget
    is a safety net that cuts a search short, and these tests assert what the search finds."""
    return PlannerParams.model_validate({"time_budget_s": 60.0, **changes})


def _search(
    checker: GridChecker,
    start: tuple[float, float],
    heading: float,
    goal: tuple[float, float],
    field: np.ndarray,
    radii: tuple[float, ...],
    max_expansions: int,
):
    """``curvature_search`` with 3-cell steps, 0.4-cell samples and 1-cell bins."""
    return curvature_search(
        checker,
        start,
        heading,
        goal,
        field,
        radii=radii,
        step=3.0,
        spacing=0.4,
        bin_cells=1.0,
        max_expansions=max_expansions,
        deadline=math.inf,
    )


def _plan(expansions: int = 20000):
    params = _params(curvature_search_expansions=expansions)
    return params, Planner(params).plan(folded_lanes(LANE), START, GOAL)


def test_a_u_turn_no_route_smooths_is_searched_as_a_curve() -> None:
    _, without = _plan(0)
    assert without.status is PlanStatus.CANNOT_SMOOTH  # the case the search is for
    params, r = _plan()
    assert r.ok, r.describe()
    path = r.path
    assert path is not None and path.curvature_per_m is not None
    view = folded_lanes(LANE)
    np.testing.assert_allclose(path.curve[0], [START.x_m, START.y_m], atol=1e-9)
    np.testing.assert_allclose(path.curve[-1], GOAL, atol=1e-9)
    # free of the inflated walls (independent check), the clearance kept
    grid = _inflated_with_carves(view, params, params.inflation_m, (START.x_m, START.y_m), GOAL)
    assert not polyline_hits(grid, _cells(view, path.curve))
    assert _min_clearance_m(view, path.curve) >= params.inflation_m - 0.06  # as test_planner
    # never tighter than the floor, sampled at the curve spacing, along the heading at first
    floor = params.min_turning_radius_floor_m
    assert np.max(np.abs(path.curvature_per_m)) <= 1.0 / floor + 1e-9
    steps = np.hypot(*np.diff(path.curve, axis=0).T)
    assert np.max(steps) <= params.curve_spacing_m + 1e-9
    turn = np.abs(np.diff(np.unwrap(np.arctan2(*np.diff(path.curve, axis=0).T[::-1]))))
    assert np.max(turn / steps[1:]) <= 1.0 / floor * 1.05
    d = path.curve[1] - path.curve[0]
    assert abs(math.atan2(d[1], d[0]) - START.yaw_rad) < 0.05
    assert r.stats.heading_aligned and r.stats.min_radius_m >= floor - 1e-9
    # it turns round: the far end of the wall is passed, the heading reversed
    assert path.curve[:, 0].max() > 6.0 - 0.9
    end = path.curve[-1] - path.curve[-2]
    assert end[0] < 0.0


@pytest.mark.parametrize("lane", [0.8, 0.85])
def test_the_curvature_search_prefers_wider_arcs_where_they_fit(lane: float) -> None:
    # The first curve found turns at 0.42 m; looking on a little finds one at 0.56 m (the
    # lanes allow up to ~0.7 m: 2 * lane + 0.12 - 2 * 0.2 across). With no outer room kept:
    # with it, 0.42 m is as wide as fits in 0.8 m lanes.
    r = Planner(_params(turn_swing_m=0.0)).plan(
        folded_lanes(lane), Pose2D(4.6, lane / 2.0, 0.0), (1.0, lane + 0.12 + lane / 2.0)
    )
    assert r.ok and r.stats.min_radius_m >= 0.56 - 1e-6, r.describe()


def test_the_curvature_search_is_deterministic() -> None:
    _, a = _plan()
    _, b = _plan()
    assert a.path is not None and b.path is not None
    np.testing.assert_array_equal(a.path.curve, b.path.curve)
    assert a.stats.iterations == b.stats.iterations > 0


def test_no_curve_where_no_turn_of_the_floor_radius_fits() -> None:
    # lanes 0.45 m wide: the head's centre keeps 0.2 m from the walls, so a U-turn from one
    # lane to the other spans at most 0.45 - 0.2 + 0.12 + 0.45 - 0.2 = 0.62 m, a radius of
    # 0.31 m, under the 0.35 m floor
    params = _params()
    view = folded_lanes(0.45)
    r = Planner(params).plan(view, Pose2D(4.0, 0.225, 0.0), (1.0, 0.45 + 0.12 + 0.225))
    assert r.status is PlanStatus.CANNOT_SMOOTH, r.describe()
    assert r.stats.iterations > 0  # the search ran, and found nothing


@pytest.mark.parametrize("heading", [0.0, math.pi / 2.0, -2.0])
def test_a_curve_in_open_space_leaves_along_the_heading_and_reaches_the_goal(heading) -> None:
    blocked = np.zeros((60, 80), dtype=bool)
    blocked[:, 0] = blocked[:, -1] = blocked[0, :] = blocked[-1, :] = True
    checker = GridChecker(blocked)
    field = np.full(blocked.shape, 0.0)
    ys, xs = np.mgrid[0:60, 0:80]
    goal = (60.0, 30.0)
    field = np.hypot(xs + 0.5 - goal[0], ys + 0.5 - goal[1])
    curve, spent = _search(checker, (20.0, 30.0), heading, goal, field, (7.0, 14.0, 20.0), 5000)
    assert curve is not None and spent >= 0  # a first shot may reach the goal at once
    pts = np.asarray(curve.points)
    np.testing.assert_allclose(pts[0], [20.0, 30.0])
    np.testing.assert_allclose(pts[-1], goal)
    d = pts[1] - pts[0]
    assert abs(math.remainder(math.atan2(d[1], d[0]) - heading, math.tau)) < 0.05
    assert curve.min_radius >= 7.0 - 1e-9 and curve.heading_aligned


def test_the_search_gives_up_within_its_expansions() -> None:
    blocked = np.zeros((40, 40), dtype=bool)
    blocked[:, 25:27] = True  # a wall across: the goal is not reachable
    checker = GridChecker(blocked)
    field = np.full(blocked.shape, 10.0)
    curve, spent = _search(checker, (10.0, 20.0), 0.0, (35.0, 20.0), field, (7.0,), 300)
    assert curve is None and spent <= 300


def test_the_search_leaves_a_start_carved_out_of_the_inflation_band() -> None:
    # The robot stands within the inflation of a wall below it: the planner carves a disc of
    # free cells round the start, which have no certified free disc of their own.
    blocked = np.zeros((60, 80), dtype=bool)
    blocked[:, 0] = blocked[:, -1] = blocked[-1, :] = True
    blocked[:6, :] = True  # the wall's inflation band, up to y = 6 cells
    carve = np.zeros_like(blocked)
    ys, xs = np.mgrid[0:60, 0:80]
    carve[np.hypot(xs + 0.5 - 20.0, ys + 0.5 - 4.0) <= 6.0] = True
    carve[:2, :] = False  # the wall itself stays
    blocked[:40, 40:43] = True  # a wall between start and goal: no Dubins word from the start
    checker = GridChecker(blocked).freed(carve)
    goal = (60.0, 10.0)
    field = np.hypot(xs + 0.5 - goal[0], ys + 0.5 - goal[1])
    curve, spent = _search(checker, (20.0, 4.0), 0.0, goal, field, (7.0,), 5000)
    assert curve is not None and spent > 1
    pts = np.asarray(curve.points)
    assert pts[:, 1].max() > 40.0  # over the wall
    assert not any(not checker.segment_free(*a, *b) for a, b in itertools.pairwise(pts))


def _outer_room_hit_at(view, params, path) -> np.ndarray:
    """Distances along ``path`` (m) of its arc samples whose point ``turn_swing_m`` out from
    the arc's centre is in the inflated grid (an independent check of the room the body's
    swing needs)."""
    curve, kappa = path.curve, path.curvature_per_m
    tangent = np.gradient(curve, axis=0)
    tangent /= np.hypot(tangent[:, 0], tangent[:, 1])[:, None]
    right = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)  # outward of a left turn
    arcs = np.abs(kappa) > 1e-9
    outer = curve[arcs] + params.turn_swing_m * np.sign(kappa[arcs])[:, None] * right[arcs]
    grid = _inflated(view, params.inflation_m)
    ij = np.floor((outer - [view.origin_x_m, view.origin_y_m]) / view.resolution_m).astype(int)
    along = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(curve, axis=0).T))])
    return along[arcs][grid[ij[:, 1], ij[:, 0]]]


def _outer_room_hits(view, params, path) -> int:
    return int(_outer_room_hit_at(view, params, path).size)


@pytest.mark.parametrize("yaw_deg", [-60.0, -73.0, -90.0, -100.0])
def test_a_turn_round_that_keeps_no_outer_room_is_searched_for_one_that_does(yaw_deg) -> None:
    # Between a wall and a fin 1.45 m apart, facing down, the goal past the fin: the tiers'
    # curves turn round next to the wall, where the body's swing reaches it (a random scene:
    # 2 contacts); the search finds a turn round that keeps the outer room.
    view = fin_beside_wall()
    start, goal = Pose2D(0.85, 1.8, math.radians(yaw_deg)), (2.2, 0.7)
    tiers = _params(curvature_search_expansions=0)
    before = Planner(tiers).plan(view, start, goal)
    assert before.ok and before.stats.turn_swing_m == 0.0
    hits = _outer_room_hit_at(view, tiers, before.path)
    assert hits.size > 0
    # where the room is first lost, as the statistics say (the navigator backs away from a
    # first turn without it)
    assert before.stats.outer_room_lost_m == pytest.approx(hits[0], abs=0.15)
    assert before.stats.outer_room_lost_m < 1.65
    params = _params()
    r = Planner(params).plan(view, start, goal)
    assert r.ok and r.path is not None, r.describe()
    assert r.stats.turn_swing_m == params.turn_swing_m and r.stats.heading_aligned
    assert _outer_room_hits(view, params, r.path) == 0
    assert r.stats.outer_room_lost_m == math.inf
    grid = _inflated_with_carves(view, params, params.inflation_m, (start.x_m, start.y_m), goal)
    assert not polyline_hits(grid, _cells(view, r.path.curve))
    assert r.path.length_m() <= 1.5 * before.path.length_m() + 1.0


def test_a_search_for_the_outer_room_that_finds_none_keeps_the_tiers_curve_and_counts() -> None:
    # Facing the wall 0.6 m away: the tiers turn round keeping no outer room, and no curve
    # keeps it; the answer is the tiers' curve, its statistics counting the search too.
    view = fin_beside_wall()
    start, goal = Pose2D(0.6, 1.4, math.pi), (2.2, 0.7)
    before = Planner(_params(curvature_search_expansions=0)).plan(view, start, goal)
    r = Planner(_params()).plan(view, start, goal)
    assert before.ok and r.ok and before.path is not None and r.path is not None
    assert r.stats.turn_swing_m == 0.0 and r.stats.heading_aligned
    np.testing.assert_array_equal(r.path.curve, before.path.curve)
    assert r.stats.attempts == before.stats.attempts + 1
    assert r.stats.iterations > before.stats.iterations
