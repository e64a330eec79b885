import math

import numpy as np
import pytest
from scipy import ndimage

from onboard.datatypes import CELL_OCCUPIED, CELL_UNKNOWN, MapChanges, OccupancyView, Path, Pose2D
from onboard.planning import Planner, PlannerParams, PlanStatus, ReplanReason
from tests.onboard.planning.exact import polyline_hits
from tests.onboard.planning.maps import boxes, enclosed_goal, two_walls


def _params(**changes: object) -> PlannerParams:
    """The planner's parameters with a wall-clock budget no loaded machine reaches: the budget
    is a safety net that cuts a search short, and these tests assert what the search finds."""
    return PlannerParams.model_validate({"time_budget_s": 60.0, **changes})


def _cells(view: OccupancyView, pts: np.ndarray) -> list[tuple[float, float]]:
    c = (pts - np.array([view.origin_x_m, view.origin_y_m])) / view.resolution_m
    return [(float(u), float(v)) for u, v in c]


def _min_clearance_m(view: OccupancyView, pts: np.ndarray) -> float:
    """Exact distance from the curve samples to the nearest occupied cell square (brute force)."""
    iy, ix = np.nonzero(view.cells == CELL_OCCUPIED)
    lo = np.stack([ix, iy], axis=1) * view.resolution_m + [view.origin_x_m, view.origin_y_m]
    hi = lo + view.resolution_m
    best = math.inf
    for p in pts[::3]:
        d = np.maximum(np.maximum(lo - p, p - hi), 0.0)
        best = min(best, float(np.min(np.hypot(d[:, 0], d[:, 1]))))
    return best


def _inflated(view: OccupancyView, inflation_m: float) -> np.ndarray:
    dist = ndimage.distance_transform_edt(view.cells != CELL_OCCUPIED) * view.resolution_m
    return dist < inflation_m


def _inflated_with_carves(
    view: OccupancyView, params: PlannerParams, inflation_m: float, start, goal
) -> np.ndarray:
    """``_inflated``, except that within the carve radius of start and goal (inflation plus
    two cells) only cells nearer than the body half-width / goal clearance are blocked."""
    out = _inflated(view, inflation_m)
    h, w = out.shape
    ys, xs = np.mgrid[0:h, 0:w]
    cx = view.origin_x_m + (xs + 0.5) * view.resolution_m
    cy = view.origin_y_m + (ys + 0.5) * view.resolution_m
    radius = inflation_m + 2.0 * view.resolution_m
    for (x, y), keep in ((start, params.body_half_width_m), (goal, params.goal_clearance_m)):
        near = np.hypot(cx - x, cy - y) <= radius
        out[near] = _inflated(view, keep)[near]
    return out


@pytest.mark.parametrize("algorithm", ["lattice", "rrt_connect", "rrt"])
@pytest.mark.parametrize("yaw", [0.0, math.pi / 2, -2.5])
def test_paths_are_free_smooth_and_keep_clearance(algorithm, yaw):
    params = _params(algorithm=algorithm)
    view = two_walls()
    start, goal = Pose2D(-1.0, 2.0, yaw), (12.0, 10.0)
    r = Planner(params).plan(view, start, goal)
    assert r.ok, r.describe()
    path = r.path
    assert path is not None and path.curvature_per_m is not None
    np.testing.assert_allclose(path.curve[0], [start.x_m, start.y_m], atol=1e-9)
    np.testing.assert_allclose(path.curve[-1], goal, atol=1e-9)
    # independent checks: against the inflated grid, the curvature bound, the clearance
    assert not polyline_hits(_inflated(view, params.inflation_m), _cells(view, path.curve))
    assert np.max(np.abs(path.curvature_per_m)) <= 1.0 / params.min_turning_radius_floor_m + 1e-9
    steps = np.hypot(*np.diff(path.curve, axis=0).T)
    assert np.max(steps) <= params.curve_spacing_m + 1e-9
    turn = np.abs(np.diff(np.unwrap(np.arctan2(*np.diff(path.curve, axis=0).T[::-1]))))
    assert np.max(turn / steps[1:]) <= 1.0 / params.min_turning_radius_floor_m * 1.05
    assert _min_clearance_m(view, path.curve) >= params.inflation_m - 0.06
    # it leaves the start along the heading
    d = path.curve[1] - path.curve[0]
    assert abs(math.remainder(math.atan2(d[1], d[0]) - yaw, math.tau)) < 0.05
    assert r.stats.heading_aligned


def test_the_same_seed_gives_the_same_path_and_seeds_differ():
    view = boxes(3)
    planner = Planner(_params())
    a = planner.plan(view, Pose2D(0.2, 0.2, 0.0), (7.8, 7.8), seed=5)
    b = Planner(_params()).plan(view, Pose2D(0.2, 0.2, 0.0), (7.8, 7.8), seed=5)
    assert a.ok and b.ok and a.path is not None and b.path is not None
    np.testing.assert_array_equal(a.path.curve, b.path.curve)
    assert a.stats.iterations == b.stats.iterations


@pytest.mark.parametrize("seed", range(6))
def test_random_boxes_paths_are_collision_free(seed):
    view = boxes(seed)
    params = _params()
    r = Planner(params).plan(view, Pose2D(0.3, 0.3, 0.7), (7.7, 7.7), seed=seed)
    assert r.ok, r.describe()
    assert r.path is not None
    inflation = params.inflation_m + min(0.0, r.stats.clearance_margin_m)
    assert inflation >= params.body_half_width_m + params.margin_m / 2.0 - 1e-9
    # Start and goal may lie in the inflation band; the planner carves a disc round them.
    grid = _inflated_with_carves(view, params, inflation, (0.3, 0.3), (7.7, 7.7))
    assert not polyline_hits(grid, _cells(view, r.path.curve))


def test_failure_cases_are_typed():
    planner = Planner(_params())
    view = two_walls()
    on_wall = (-2.0 + 101 * 0.05, 3.0)
    cases = {
        PlanStatus.START_OUTSIDE_MAP: (Pose2D(-5.0, 2.0, 0.0), (12.0, 10.0)),
        PlanStatus.GOAL_OUTSIDE_MAP: (Pose2D(-1.0, 2.0, 0.0), (12.0, 30.0)),
        PlanStatus.START_IN_OBSTACLE: (Pose2D(*on_wall, 0.0), (12.0, 10.0)),
        PlanStatus.GOAL_IN_OBSTACLE: (Pose2D(-1.0, 2.0, 0.0), on_wall),
        PlanStatus.INVALID_INPUT: (Pose2D(math.nan, 2.0, 0.0), (12.0, 10.0)),
    }
    for status, (start, goal) in cases.items():
        r = planner.plan(view, start, goal)
        assert r.status is status, (status, r.describe())
        assert r.path is None and not r.ok and status.value in r.describe()


def test_no_route_when_the_goal_is_walled_in():
    params = _params(max_iterations=300)
    r = Planner(params).plan(enclosed_goal(), Pose2D(0.5, 0.5, 0.0), (3.75, 3.75))
    assert r.status is PlanStatus.NO_ROUTE
    assert r.stats.iterations >= 300 and not r.stats.timed_out


def test_time_budget_is_a_safety_net():
    params = _params(max_iterations=10_000_000, time_budget_s=0.05)
    r = Planner(params).plan(enclosed_goal(), Pose2D(0.5, 0.5, 0.0), (3.75, 3.75))
    assert r.status is PlanStatus.NO_ROUTE and r.stats.timed_out


def test_cannot_smooth_when_no_arc_fits():
    # A 0.5 m wide corridor with a right-angle bend; the floor radius asked for is 3 m.
    cells = np.full((120, 120), CELL_OCCUPIED, dtype=np.int8)
    cells[10:20, 10:110] = 0
    cells[10:110, 100:110] = 0
    view = OccupancyView(cells, 0.05)
    params = _params(
        body_half_width_m=0.02,
        margin_m=0.0,
        min_turning_radius_m=3.0,
        min_turning_radius_floor_m=3.0,
        smoothing_margin_m=0.0,
    )
    r = Planner(params).plan(view, Pose2D(0.75, 0.75, 0.0), (5.25, 5.0))
    assert r.status is PlanStatus.CANNOT_SMOOTH, r.describe()
    ok = Planner(params.model_copy(update={"min_turning_radius_floor_m": 0.1})).plan(
        view, Pose2D(0.75, 0.75, 0.0), (5.25, 5.0)
    )
    assert ok.ok, ok.describe()


def test_unknown_space_is_free_or_not_by_configuration():
    cells = np.zeros((80, 160), dtype=np.int8)
    cells[:, 70:90] = CELL_UNKNOWN
    view = OccupancyView(cells, 0.05)
    start, goal = Pose2D(1.0, 2.0, 0.0), (7.0, 2.0)
    assert Planner(_params()).plan(view, start, goal).ok
    r = Planner(_params(unknown_is_free=False, max_iterations=200)).plan(view, start, goal)
    assert r.status is PlanStatus.NO_ROUTE


def test_check_path_blocked_deviated_new_goal():
    view = two_walls()
    planner = Planner(_params())
    r = planner.plan(view, Pose2D(-1.0, 2.0, 0.0), (12.0, 10.0))
    assert r.path is not None
    path: Path = r.path
    i = path.curve.shape[0] // 2
    here = (float(path.curve[i, 0]), float(path.curve[i, 1]))
    assert planner.check_path(view, path, here, i) is None
    assert planner.check_path(view, path, (here[0] + 2.0, here[1]), i) is ReplanReason.DEVIATED
    assert planner.check_path(view, path, here, i, goal=(3.0, 3.0)) is ReplanReason.NEW_GOAL
    # an obstacle appears on the remaining path
    j = (i + path.curve.shape[0]) // 2
    ix, iy = view.world_to_cell(*path.curve[j])
    cells = view.cells.copy()
    cells[iy - 1 : iy + 2, ix - 1 : ix + 2] = CELL_OCCUPIED
    new = OccupancyView(cells, view.resolution_m, view.origin_x_m, view.origin_y_m, version=1)
    assert planner.check_path(new, path, here, i) is ReplanReason.BLOCKED
    # where: the first blocked segment starts before the obstacle, within the inflation of it
    verdict, at = planner.check_path_at(new, path, here, i)
    assert verdict is ReplanReason.BLOCKED and at is not None and i < at < j
    assert at == planner.first_blocked(new, path, i)
    dist = float(np.hypot(*(path.curve[at] - path.curve[j])))
    assert dist < _params().inflation_m + 0.1
    assert planner.check_path_at(view, path, here, i) == (None, None)
    # ... but not once the robot is past it
    assert planner.check_path(new, path, tuple(path.curve[-5]), path.curve.shape[0] - 5) is None
    # and the replan goes round it
    again = planner.plan(new, Pose2D(*here, 0.0), path.goal)
    assert again.ok and again.path is not None
    assert planner.check_path(new, again.path, here, 0) is None


def test_start_inside_the_inflation_band_can_leave_it():
    cells = np.zeros((100, 100), dtype=np.int8)
    cells[:, 40:42] = CELL_OCCUPIED
    cells[0:60, 40:42] = CELL_OCCUPIED
    cells[60:, 40:42] = 0
    view = OccupancyView(cells, 0.05)
    start = Pose2D(40 * 0.05 - 0.08, 1.0, math.pi)  # 8 cm from the wall, inflation is 20 cm
    r = Planner(_params()).plan(view, start, (0.5, 1.0))
    assert r.ok, r.describe()


@pytest.mark.parametrize("yaw", [0.0, 0.3, -0.3])
def test_a_start_facing_away_with_room_keeps_the_configured_radius(yaw):
    # The route's first corner (the top of a short wall behind the robot) is 0.7 m from the
    # start, inside any 1 m turning circle: an arc to it would have to be tight. There is room
    # to turn at 1 m and join the route further on.
    cells = np.zeros((200, 200), dtype=np.int8)
    cells[72:108, 44:48] = CELL_OCCUPIED  # x 2.2-2.4 m, y 3.6-5.4 m
    view = OccupancyView(cells, 0.05)
    params = _params()
    start, goal = Pose2D(3.0, 5.0, yaw), (1.0, 5.0)
    r = Planner(params).plan(view, start, goal)
    assert r.ok, r.describe()
    assert r.path is not None and r.path.curvature_per_m is not None
    assert r.stats.heading_aligned
    assert r.stats.lead_in_radius_m >= params.min_turning_radius_m - 1e-9
    assert r.stats.min_radius_m >= params.min_turning_radius_m - 1e-9
    assert abs(r.path.curvature_per_m[0]) == pytest.approx(1.0 / params.min_turning_radius_m)
    d = r.path.curve[1] - r.path.curve[0]
    assert abs(math.remainder(math.atan2(d[1], d[0]) - yaw, math.tau)) < 0.05
    assert not polyline_hits(_inflated(view, params.inflation_m), _cells(view, r.path.curve))
    assert _min_clearance_m(view, r.path.curve) >= params.inflation_m - 0.06


def test_no_room_for_a_wide_lead_in_runs_straight_first():
    # Heading north with the wall 0.6-0.8 m to the left and the goal behind it: a 1 m arc to
    # the left meets the wall, and any lead-in that reaches the route forces a tight corner
    # after it. Running straight along the heading first gives the one turn room.
    cells = np.zeros((200, 200), dtype=np.int8)
    cells[72:108, 44:48] = CELL_OCCUPIED
    view = OccupancyView(cells, 0.05)
    params = _params()
    r = Planner(params).plan(view, Pose2D(3.0, 5.0, math.pi / 2), (1.0, 5.0))
    assert r.ok and r.stats.heading_aligned, r.describe()
    assert r.path is not None and r.path.curvature_per_m is not None
    assert r.path.curvature_per_m[0] == 0.0 and math.isinf(r.stats.lead_in_radius_m)
    assert r.stats.min_radius_m >= 0.75
    d = r.path.curve[1] - r.path.curve[0]
    assert abs(math.remainder(math.atan2(d[1], d[0]) - math.pi / 2, math.tau)) < 0.05
    assert not polyline_hits(_inflated(view, params.inflation_m), _cells(view, r.path.curve))


def _facing_a_wall(wall_x_m: float) -> OccupancyView:
    """A 6 x 4 m room; a wall from y = 0.5 to 3.5 m whose west face is at ``wall_x_m``."""
    cells = np.zeros((80, 120), dtype=np.int8)
    cells[[0, -1], :] = CELL_OCCUPIED
    cells[:, [0, -1]] = CELL_OCCUPIED
    i = round(wall_x_m / 0.05)
    cells[10:70, i : i + 2] = CELL_OCCUPIED
    return OccupancyView(cells, 0.05)


def test_arcs_keep_room_on_their_outer_side_for_the_body():
    # Facing a wall 0.8 m ahead with the goal behind: the turn-around's outer side faces the
    # wall, and the body runs up to 0.2 m outside the head's path there (a 4 cm gap in
    # pybullet without this room: four contacts). The arc keeps turn_swing_m beyond the
    # inflation between its outer side and the wall.
    params = _params()
    assert params.turn_swing_m > 0.0
    view = _facing_a_wall(4.8)
    r = Planner(params).plan(view, Pose2D(4.0, 2.0, 0.0), (1.0, 2.4))
    assert r.ok and r.stats.heading_aligned, r.describe()
    assert r.path is not None
    assert r.stats.turn_swing_m == params.turn_swing_m
    reach = float(r.path.curve[:, 0].max())
    assert reach <= 4.8 - params.inflation_m - params.turn_swing_m + 0.05
    # without it the same query turns wider, into the room the body needs
    bare = Planner(params.model_copy(update={"turn_swing_m": 0.0})).plan(
        view, Pose2D(4.0, 2.0, 0.0), (1.0, 2.4)
    )
    assert bare.ok and bare.path is not None
    assert float(bare.path.curve[:, 0].max()) > reach + 0.05


@pytest.mark.parametrize("wall_x_m", [4.5, 4.55])
def test_the_floor_radius_itself_is_tried_for_a_turn_around(wall_x_m: float):
    # 0.5-0.55 m to the wall: 0.42 m (the radius before the floor in the 1 m, 0.75, 0.56, ...
    # shrink) plus the inflation does not fit, the 0.35 m floor does. The robot, which cannot
    # turn on the spot, must not be handed a curve that leaves along its first edge.
    params = _params()
    view = _facing_a_wall(wall_x_m)
    r = Planner(params).plan(view, Pose2D(4.0, 2.0, 0.0), (1.0, 2.4))
    assert r.ok and r.stats.heading_aligned, r.describe()
    assert r.stats.lead_in_radius_m == pytest.approx(params.min_turning_radius_floor_m)
    assert r.path is not None
    assert not polyline_hits(_inflated(view, params.inflation_m), _cells(view, r.path.curve))


def test_half_the_margin_is_given_up_before_the_heading():
    # 0.36 m short of a box, heading into it, the goal behind to the west: no arc leaves
    # along the heading with the full inflation, so the first tiers' curves leave along their
    # first edge. A later tier's curve, using half of the margin, turns along the heading;
    # that one is taken (the robot would swing up to a turning diameter wide of the other).
    cells = np.zeros((80, 120), dtype=np.int8)
    cells[[0, -1], :] = CELL_OCCUPIED
    cells[:, [0, -1]] = CELL_OCCUPIED
    cells[30:50, 50:70] = CELL_OCCUPIED  # a 1 x 1 m box, its south face at y = 1.5 m
    view = OccupancyView(cells, 0.05)
    params = _params()
    r = Planner(params).plan(view, Pose2D(2.983, 1.142, 1.2066), (0.461, 1.016))
    assert r.ok and r.stats.heading_aligned, r.describe()
    assert r.stats.clearance_margin_m == pytest.approx(-params.margin_m / 2.0)
    assert r.path is not None
    relaxed = _inflated(view, params.inflation_m - params.margin_m / 2.0)
    assert not polyline_hits(relaxed, _cells(view, r.path.curve))


def test_where_no_arc_has_the_room_it_is_given_up_not_the_turn():
    # 0.62 m to the wall: the floor radius (0.35 m) plus the inflation fits, the swing does not.
    # The plan still leaves along the heading, without the outer room.
    params = _params()
    view = _facing_a_wall(4.62)
    r = Planner(params).plan(view, Pose2D(4.0, 2.0, 0.0), (1.0, 2.4))
    assert r.ok and r.stats.heading_aligned, r.describe()
    assert r.path is not None
    assert r.stats.turn_swing_m == 0.0
    assert not polyline_hits(_inflated(view, params.inflation_m), _cells(view, r.path.curve))


class _Versions:
    """Successive views of one map that say which blocks changed (as the SLAM's do)."""

    def __init__(self, view: OccupancyView, block: int = 8) -> None:
        h, w = view.shape
        self.cells = np.zeros((-(-h // block) * block, -(-w // block) * block), np.int8)
        self.cells[:] = CELL_UNKNOWN
        self.cells[:h, :w] = view.cells
        self.base, self.block, self.version = view, block, 1
        self.blocks = np.ones((self.cells.shape[0] // block, self.cells.shape[1] // block), int)
        self.source = object()

    def edit(self, iy: int, ix: int, value: int, size: int = 1) -> OccupancyView:
        self.version += 1
        self.cells[iy : iy + size, ix : ix + size] = value
        b = self.block
        self.blocks[iy // b : (iy + size - 1) // b + 1, ix // b : (ix + size - 1) // b + 1] = (
            self.version
        )
        return self.view()

    def view(self) -> OccupancyView:
        v = self.base
        changes = MapChanges(self.blocks.copy(), self.block, self.source)
        return OccupancyView(
            self.cells.copy(), v.resolution_m, v.origin_x_m, v.origin_y_m, self.version, changes
        )


def _tracked_path(planner: Planner, view: OccupancyView) -> Path:
    r = planner.plan(view, Pose2D(-1.0, 2.0, 0.0), (12.0, 10.0))
    assert r.path is not None
    return r.path


def test_a_change_far_from_the_path_does_not_check_it_again_one_on_it_does():
    maps = _Versions(two_walls())
    planner = Planner(_params())
    path = _tracked_path(planner, maps.view())
    i = 10
    assert planner.first_blocked(maps.view(), path, i) is None
    assert planner.checked_segments == path.curve.shape[0] - 1 - i
    # far from the path (5 m off its every sample): nothing is tested again
    far = maps.view()
    for iy, ix in np.ndindex(*far.shape):
        x, y = far.cell_center(ix, iy)
        if far.cells[iy, ix] != CELL_OCCUPIED and np.min(np.hypot(*(path.curve - (x, y)).T)) > 5.0:
            break
    else:
        raise AssertionError("no cell far from the path")
    assert planner.first_blocked(maps.edit(iy, ix, CELL_OCCUPIED), path, i) is None
    assert planner.checked_segments == 0
    # on the path: the few segments near it are tested, and the answer is a full check's
    j = (i + path.curve.shape[0]) // 2
    jx, jy = maps.view().world_to_cell(*path.curve[j])
    new = maps.edit(jy - 1, jx - 1, CELL_OCCUPIED, size=3)
    at = planner.first_blocked(new, path, i)
    assert at is not None and i < at < j
    assert 0 < planner.checked_segments < (path.curve.shape[0] - i) // 4
    assert at == Planner(_params()).first_blocked(new, path, i)
    # cleared again: free once more, as a full check says
    clear = maps.edit(jy - 1, jx - 1, 0, size=3)
    assert planner.first_blocked(clear, path, i) is None
    assert Planner(_params()).first_blocked(clear, path, i) is None


def test_the_incremental_path_check_agrees_with_a_full_one_over_random_edits():
    rng = np.random.default_rng(7)
    maps = _Versions(two_walls())
    planner = Planner(_params())
    path = _tracked_path(planner, maps.view())
    n = path.curve.shape[0]
    progress = 0
    for _ in range(40):
        k = int(rng.integers(progress, n))
        ix, iy = maps.view().world_to_cell(*path.curve[k])
        ix, iy = ix + int(rng.integers(-8, 9)), iy + int(rng.integers(-8, 9))
        h, w = maps.cells.shape
        ix, iy = min(max(ix, 0), w - 3), min(max(iy, 0), h - 3)
        value = int(rng.choice([0, CELL_OCCUPIED, CELL_UNKNOWN]))
        view = maps.edit(iy, ix, value, size=int(rng.integers(1, 3)))
        progress = min(n - 1, progress + int(rng.integers(0, 15)))
        want = Planner(_params()).first_blocked(view, path, progress)
        assert planner.first_blocked(view, path, progress) == want


def _past_a_wall_end() -> OccupancyView:
    """A 3.2 x 5.4 m room; a partition at y = 2.95-3.05 m from the west wall to its end at
    x = 2.0 m, a store room north of it open to the east (tests/simbackend/scenes/
    uturn_wallend.toml)."""
    cells = np.zeros((108, 64), dtype=np.int8)
    cells[[0, -1], :] = CELL_OCCUPIED
    cells[:, [0, -1]] = CELL_OCCUPIED
    cells[59:61, :40] = CELL_OCCUPIED
    return OccupancyView(cells, 0.05)


def _room_behind_arcs_m(view: OccupancyView, path: Path, swing_m: float, behind_m: float) -> float:
    """Independently: the least distance to an occupied cell of the curve's samples within
    ``behind_m`` before each arc's start, moved ``swing_m`` to that arc's outer side."""
    dist = ndimage.distance_transform_edt(view.cells != CELL_OCCUPIED) * view.resolution_m
    pts, k = path.curve, path.curvature_per_m
    assert k is not None
    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
    least = math.inf
    for i in range(1, len(pts)):
        if k[i] == 0.0 or np.sign(k[i]) == np.sign(k[i - 1]):
            continue  # not where an arc starts
        for j in range(i - 1, 0, -1):
            if s[i - 1] - s[j] > behind_m:
                break
            if np.sign(k[j]) == np.sign(k[i]):
                continue
            t = (pts[j] - pts[j - 1]) / max(1e-12, float(np.hypot(*(pts[j] - pts[j - 1]))))
            right = np.array([t[1], -t[0]])
            q = pts[j] + (swing_m if k[i] > 0.0 else -swing_m) * right
            ix, iy = int(q[0] / view.resolution_m), int(q[1] / view.resolution_m)
            least = min(least, float(dist[iy, ix]))
    return least


def test_a_turn_round_past_a_wall_end_keeps_room_for_the_body_still_beside_it():
    # The robot stands 0.24 m east of a partition's end, heading north-north-west into the
    # store room, its goal south-west behind the partition. Turning round at once swings the
    # body still lying beside the wall's end out onto it (pybullet: 25 contacts, links 10-12,
    # as bench/long/explore_building.toml did at 1263 s); the curve goes on for more than
    # turn_swing_behind_m first, so the stretch before the turn keeps the outer room too.
    params = _params()
    view = _past_a_wall_end()
    start, goal = Pose2D(2.235, 3.028, 1.917), (0.6, 1.6)
    r = Planner(params).plan(view, start, goal)
    assert r.ok and r.stats.heading_aligned, r.describe()
    assert r.path is not None
    assert r.stats.turn_swing_m == params.turn_swing_m
    assert r.stats.outer_room_lost_m == math.inf
    swing, behind = params.turn_swing_m, params.turn_swing_behind_m
    assert _room_behind_arcs_m(view, r.path, swing, behind) >= params.inflation_m - 0.05
    # without the stretch the curve turns round at once, the body's room beside the wall's
    # end not kept
    bare = Planner(params.model_copy(update={"turn_swing_behind_m": 0.0})).plan(view, start, goal)
    assert bare.ok and bare.path is not None
    assert _room_behind_arcs_m(view, bare.path, swing, behind) < params.inflation_m - 0.05
