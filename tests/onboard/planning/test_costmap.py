import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.datatypes import (
    CELL_FREE,
    CELL_OCCUPIED,
    CELL_UNKNOWN,
    MapChanges,
    OccupancyView,
    Path,
    Pose2D,
)
from onboard.planning import Planner, PlannerParams
from onboard.planning.costmap import (
    Carve,
    Costmap,
    cell_changes,
    covers,
    known_box,
    known_box_after,
    window_for,
)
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


# ------------------------------------------------------------------ map updates
class _EditedMap:
    """A map whose views say which blocks changed, as the SLAM's do."""

    def __init__(self, cells, block=8):
        self.cells = cells.copy()
        self.block = block
        self.version = 1
        self.blocks = np.ones((cells.shape[0] // block, cells.shape[1] // block), np.int64)
        self.source = object()

    def edit(self, iy, ix, value):
        self.version += 1
        self.cells[iy, ix] = value
        self.blocks[iy // self.block, ix // self.block] = self.version

    def touch(self, iy, ix):
        """A block written with the values it had (as a ray through free cells does)."""
        self.version += 1
        self.blocks[iy // self.block, ix // self.block] = self.version

    def view(self):
        changes = MapChanges(self.blocks.copy(), self.block, self.source)
        return OccupancyView(
            self.cells.copy(),
            0.05,
            origin_x_m=-0.3,
            origin_y_m=0.7,
            version=self.version,
            changes=changes,
        )


def _assert_same_costmap(got, want, keys):
    assert got.window == want.window
    np.testing.assert_array_equal(got.obstacle_distance_cells, want.obstacle_distance_cells)
    for inflation, carves in keys:
        a, b = got.checker(inflation, carves), want.checker(inflation, carves)
        np.testing.assert_array_equal(a.blocked, b.blocked)
        assert a._q == b._q
    for x, y in [(0.0, 1.0), (1.0, 2.0), (2.5, 3.1)]:
        assert got.clearance_at(x, y) == want.clearance_at(x, y)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.booleans(), st.integers(1, 5))
def test_an_updated_costmap_equals_a_full_build_cell_for_cell(seed, unknown_is_free, rounds):
    rng = np.random.default_rng(seed)
    n = 64
    cells = np.where(rng.random((n, n)) < 0.03, CELL_OCCUPIED, CELL_FREE).astype(np.int8)
    cells[:, 48:] = CELL_UNKNOWN
    cells[rng.random((n, n)) < 0.02] = CELL_UNKNOWN
    world = _EditedMap(cells)
    window = (4, 60, 2, 62)
    carve = Carve(0.8, 2.1, 0.45, 0.045)
    keys = [(0.2, ()), (0.35, ()), (0.2, (carve,)), (0.125, (carve, Carve(1.5, 1.5, 0.3, 0.1)))]
    cm = Costmap(world.view(), unknown_is_free=unknown_is_free, window=window)
    for inflation, carves in keys[: rng.integers(0, len(keys) + 1)]:
        cm.checker(inflation, carves)  # cached ones are carried over, the others built later
    for _ in range(rounds):
        for _ in range(rng.integers(1, 6)):
            iy, ix = rng.integers(n), rng.integers(n)
            value = rng.choice([CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN])
            world.edit(iy, ix, value)
        world.touch(rng.integers(n), rng.integers(n))
        view = world.view()
        nxt = cm.updated(view, window)
        assert nxt is not None
        _assert_same_costmap(
            nxt, Costmap(view, unknown_is_free=unknown_is_free, window=window), keys
        )
        cm = nxt
    np.testing.assert_array_equal(
        cm.blocked(0.2),
        Costmap(world.view(), unknown_is_free=unknown_is_free, window=window).blocked(0.2),
    )


def test_a_costmap_is_not_carried_to_another_map_or_window():
    cells = np.full((32, 32), CELL_FREE, np.int8)
    cells[10, 10] = CELL_OCCUPIED
    a, b = _EditedMap(cells), _EditedMap(cells)
    cm = Costmap(a.view(), unknown_is_free=True, window=(0, 32, 0, 32))
    a.edit(3, 3, CELL_OCCUPIED)
    b.edit(3, 3, CELL_OCCUPIED)
    assert cm.updated(b.view(), (0, 32, 0, 32)) is None  # another map's versions
    assert cm.updated(a.view(), (0, 30, 0, 32)) is None  # another window
    assert cm.updated(a.view(), (0, 32, 0, 32)) is not None
    assert (
        cm.updated(OccupancyView(a.cells.copy(), 0.05, -0.3, 0.7, a.version), (0, 32, 0, 32))
        is None
    )


def test_the_planner_carries_its_costmap_and_the_known_box_over_versions():
    rng = np.random.default_rng(5)
    cells = np.full((200, 200), CELL_UNKNOWN, np.int8)
    cells[60:110, 60:110] = np.where(rng.random((50, 50)) < 0.03, CELL_OCCUPIED, CELL_FREE)
    world = _EditedMap(cells)
    planner = Planner(PlannerParams())
    first = planner.costmap(world.view())
    world.edit(80, 80, CELL_OCCUPIED)
    view = world.view()
    carried = planner.costmap(view)
    assert carried is not first and carried.changed_since(first) is not None
    fresh = Planner(PlannerParams()).costmap(view)
    _assert_same_costmap(carried, fresh, [(0.2, ())])
    world.edit(150, 150, CELL_FREE)  # the known area grows: a new window, built afresh
    view = world.view()
    grown = planner.costmap(view)
    assert grown.window == Planner(PlannerParams()).costmap(view).window
    assert grown.changed_since(carried) is None


def test_a_costmap_is_carried_across_a_map_that_grew():
    rng = np.random.default_rng(11)
    cells = np.where(rng.random((64, 64)) < 0.03, CELL_OCCUPIED, CELL_FREE).astype(np.int8)
    world = _EditedMap(cells)
    before = world.view()
    cm = Costmap(before, unknown_is_free=True, window=(4, 60, 2, 62))
    cm.checker(0.2)
    # The map grows by two blocks (16 cells) to the left and below, then a wall cell appears.
    grown = np.full((96, 96), CELL_UNKNOWN, np.int8)
    grown[16:80, 16:80] = world.cells
    blocks = np.zeros((12, 12), np.int64)
    blocks[2:10, 2:10] = world.blocks
    grown[40, 30] = CELL_OCCUPIED
    blocks[40 // 8, 30 // 8] = world.version + 1
    res = before.resolution_m
    after = OccupancyView(
        grown,
        res,
        before.origin_x_m - 16 * res,
        before.origin_y_m - 16 * res,
        world.version + 1,
        MapChanges(blocks, 8, world.source),
    )
    window = (20, 76, 18, 78)
    carried = cm.updated(after, window)
    assert carried is not None
    _assert_same_costmap(carried, Costmap(after, unknown_is_free=True, window=window), [(0.2, ())])
    assert known_box_after((0, 64, 0, 64), cell_changes(before, after), after) == known_box(after)
