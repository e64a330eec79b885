import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView, Path, Pose2D
from onboard.planning import Planner, PlannerParams
from onboard.planning.costmap import Carve, Costmap, covers, known_box, window_for
from tests.onboard.planning.exact import polyline_hits, segment_hits


def _random_view(seed: int, n: int = 40) -> OccupancyView:
    rng = np.random.default_rng(seed)
    cells = np.where(rng.random((n, n)) < 0.04, CELL_OCCUPIED, CELL_FREE).astype(np.int8)
    return OccupancyView(cells, 0.05, origin_x_m=-0.3, origin_y_m=0.7)


coord = st.floats(0.0, 40.0, allow_nan=False, exclude_max=True)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 30), st.sampled_from([0.05, 0.12, 0.2, 0.31]), coord, coord, coord, coord)
def test_costmap_checker_is_exact_by_the_independent_check(seed, inflation, x0, y0, x1, y1):
    # The jump bound derived from the obstacle EDT must never let a segment through a blocked
    # cell, nor refuse one that clearly misses every blocked cell (touching is ambiguous).
    cm = Costmap(_random_view(seed), unknown_is_free=True)
    blocked = cm.blocked(inflation)
    free = cm.checker(inflation).segment_free(x0, y0, x1, y1)
    if free:
        assert not segment_hits(blocked, (x0, y0), (x1, y1))
    if segment_hits(blocked, (x0, y0), (x1, y1), tol=1e-3):
        assert not free


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 30), coord, coord, coord, coord, coord, coord)
def test_carved_checker_is_exact_by_the_independent_check(seed, cx, cy, x0, y0, x1, y1):
    cm = Costmap(_random_view(seed), unknown_is_free=True)
    carves = [Carve(*cm.to_world(cx, cy), 0.3, 0.045)]
    blocked = cm.blocked(0.2, carves)
    checker = cm.checker(0.2, carves)
    np.testing.assert_array_equal(checker.blocked, blocked)
    free = checker.segment_free(x0, y0, x1, y1)
    if free:
        assert not segment_hits(blocked, (x0, y0), (x1, y1))
    if segment_hits(blocked, (x0, y0), (x1, y1), tol=1e-3):
        assert not free


def test_the_cached_checker_is_reused_and_carving_does_not_touch_it():
    cm = Costmap(_random_view(1), unknown_is_free=True)
    a = cm.checker(0.2)
    assert cm.checker(0.2) is a
    before = a.blocked.copy()
    carved = cm.checker(0.2, [Carve(*cm.to_world(20.0, 20.0), 0.5, 0.0)])
    np.testing.assert_array_equal(a.blocked, before)
    assert carved.blocked.sum() < before.sum() or not before.any()


def _mostly_unknown() -> OccupancyView:
    """A 20 m x 20 m view with a known 5.5 m x 5.5 m patch and a wall across half of it."""
    cells = np.full((400, 400), CELL_UNKNOWN, dtype=np.int8)
    cells[190:300, 190:300] = CELL_FREE
    cells[190:250, 230:232] = CELL_OCCUPIED
    return OccupancyView(cells, 0.05, origin_x_m=-10.0, origin_y_m=-10.0, version=3)


def test_window_is_the_known_box_and_points_grown_by_the_pad():
    view = _mostly_unknown()
    assert known_box(view) == (190, 300, 190, 300)
    win = window_for(view, known_box(view), [(5.0, -0.875)], pad_m=1.0)
    assert win == (162, 320, 170, 321)  # the point's cell (ix 300, iy 182) grown by 20 cells
    assert known_box(OccupancyView(np.full((5, 5), CELL_UNKNOWN, dtype=np.int8), 0.05)) is None
    cm = Costmap(view, unknown_is_free=True, window=win)
    assert (cm.height, cm.width) == (158, 151)
    assert math.isclose(cm.origin_x_m, -10.0 + 170 * 0.05)
    with pytest.raises(ValueError):
        Costmap(view, unknown_is_free=True, window=(0, 500, 0, 10))


@pytest.mark.parametrize("unknown_is_free", [True, False])
def test_windowed_plan_is_free_on_the_whole_view(unknown_is_free):
    view = _mostly_unknown()
    params = PlannerParams(unknown_is_free=unknown_is_free)
    start, goal = Pose2D(0.5, 0.5, 0.0), (2.5, 0.5)  # either side of the wall
    r = Planner(params).plan(view, start, goal)
    assert r.ok, r.describe()
    assert r.path is not None
    whole = Costmap(view, unknown_is_free=unknown_is_free)
    blocked = whole.blocked(params.inflation_m, [Carve(0.5, 0.5, 0.5, 0.045)])
    cells = [whole.to_cell(float(x), float(y)) for x, y in r.path.curve]
    assert not polyline_hits(blocked, cells)


def test_check_path_grows_the_cached_window_for_a_path_outside_it():
    view = _mostly_unknown()
    planner = Planner(PlannerParams())
    r = planner.plan(view, Pose2D(0.5, 0.5, 0.0), (2.5, 0.5))
    assert r.path is not None
    small = planner.costmap(view).window
    # A path found on another robot's map, far out in the unknown space of this one.
    shift = np.array([6.0, 6.0])
    far = Path(waypoints=r.path.waypoints + shift, curve=r.path.curve + shift)
    assert planner.check_path(view, far, (6.5, 6.5), 0) is None
    grown = planner.costmap(view).window
    assert grown != small and grown[0] <= small[0] and grown[3] >= small[3]
    # the original path still checks; the window only ever grows on one view
    assert planner.check_path(view, r.path, (0.5, 0.5), 0) is None
    assert covers(planner.costmap(view).window, grown)


def test_whole_view_mode_and_pad_validation():
    view = _mostly_unknown()
    planner = Planner(PlannerParams(window_pad_m=None))
    assert planner.plan(view, Pose2D(0.5, 0.5, 0.0), (2.5, 0.5)).ok
    assert planner.costmap(view).window == (0, 400, 0, 400)
    with pytest.raises(ValueError):
        PlannerParams(window_pad_m=0.1)
