"""Frontiers on the map and the choice of the next one (onboard.planning.frontiers)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.planning.frontiers import ExploreParams, Frontier, find_frontiers

RES = 0.05
PARAMS = ExploreParams()


def _view(cells: npt.NDArray[np.int8]) -> OccupancyView:
    return OccupancyView(cells=cells, resolution_m=RES)


def _room(size_m: float = 4.0, margin_m: float = 3.0) -> npt.NDArray[np.int8]:
    """A known square room with walls, inside a grid whose rest is unknown."""
    n = int((size_m + 2 * margin_m) / RES)
    cells = np.full((n, n), CELL_UNKNOWN, dtype=np.int8)
    a, b = int(margin_m / RES), int((margin_m + size_m) / RES)
    cells[a:b, a:b] = CELL_FREE
    cells[a:b, a] = cells[a:b, b - 1] = CELL_OCCUPIED
    cells[a, a:b] = cells[b - 1, a:b] = CELL_OCCUPIED
    return cells


def _cell(x_m: float) -> int:
    return int(x_m / RES)


def test_a_closed_room_has_no_frontier() -> None:
    choice = find_frontiers(_view(_room()), (5.0, 5.0), 0.0, PARAMS)
    assert choice.best is None
    assert choice.reason == "no_frontier"


def test_a_door_to_the_unknown_is_the_frontier_and_its_goal_is_inside() -> None:
    cells = _room()
    cells[_cell(4.6) : _cell(5.4), _cell(7.0) - 1] = CELL_FREE  # a 0.8 m door in the east wall
    choice = find_frontiers(_view(cells), (4.0, 5.0), 0.0, PARAMS)
    best = choice.best
    assert best is not None and choice.reason == ""
    assert len(choice.frontiers) == 1
    assert math.isclose(best.centroid[1], 5.0, abs_tol=0.15)
    assert 6.5 <= best.centroid[0] <= 7.1
    gx, gy = best.goal
    assert 6.0 <= gx <= 7.0 and abs(gy - 5.0) <= 0.3  # inside, keeping the clearance
    assert best.gain_m2 > 5.0  # the unknown beyond the door
    assert 2.0 <= best.route_m <= 3.5
    assert best.turn_rad < 0.3  # straight ahead


def test_a_gap_narrower_than_the_body_needs_is_unreachable() -> None:
    cells = _room()
    cells[_cell(4.95) : _cell(5.05), _cell(7.0) - 1] = CELL_FREE  # a 0.1 m slot
    choice = find_frontiers(_view(cells), (4.0, 5.0), 0.0, PARAMS)
    assert choice.best is None
    assert choice.reason in ("no_frontier", "unreachable")


def test_the_nearer_of_two_like_frontiers_wins_and_an_excluded_one_is_put_aside() -> None:
    cells = _room(size_m=6.0)
    wall_e, wall_w = _cell(9.0) - 1, _cell(3.0)
    cells[_cell(5.6) : _cell(6.4), wall_e] = CELL_FREE  # east door
    cells[_cell(5.6) : _cell(6.4), wall_w] = CELL_FREE  # west door
    robot = (7.5, 6.0)  # nearer the east door, facing north (no turn favours either)
    choice = find_frontiers(_view(cells), robot, math.pi / 2, PARAMS)
    assert len(choice.frontiers) == 2
    best = choice.best
    assert best is not None and best.goal[0] > 6.0
    again = find_frontiers(_view(cells), robot, math.pi / 2, PARAMS, excluded=[best.goal])
    assert again.best is not None and again.best.goal[0] < 6.0
    none = find_frontiers(
        _view(cells), robot, math.pi / 2, PARAMS, excluded=[best.goal, again.best.goal]
    )
    assert none.best is None and none.reason == "unreachable"


def test_the_turn_counts_against_a_frontier_behind_the_robot() -> None:
    cells = _room(size_m=6.0)
    cells[_cell(5.6) : _cell(6.4), _cell(9.0) - 1] = CELL_FREE
    cells[_cell(5.6) : _cell(6.4), _cell(3.0)] = CELL_FREE
    ahead = find_frontiers(_view(cells), (6.0, 6.0), 0.0, PARAMS).best  # facing east
    behind = find_frontiers(_view(cells), (6.0, 6.0), math.pi, PARAMS).best  # facing west
    assert ahead is not None and behind is not None
    assert ahead.goal[0] > 6.0 and behind.goal[0] < 6.0
    assert ahead.turn_rad < 0.3 and behind.turn_rad < 0.3


def test_a_robot_off_the_map_or_in_a_wall_has_no_choice() -> None:
    cells = _room()
    cells[_cell(4.6) : _cell(5.4), _cell(7.0) - 1] = CELL_FREE
    assert find_frontiers(_view(cells), (-3.0, 5.0), 0.0, PARAMS).reason == "robot_blocked"
    cells[:, :] = CELL_OCCUPIED
    assert find_frontiers(_view(cells), (5.0, 5.0), 0.0, PARAMS).reason in (
        "robot_blocked",
        "no_frontier",
    )


def test_a_frontier_shorter_than_the_minimum_is_noise() -> None:
    cells = _room()
    cells[_cell(5.0), _cell(7.0) - 1] = CELL_FREE  # one cell: no door at all
    cells[_cell(5.0), _cell(7.0) - 2] = CELL_FREE
    assert find_frontiers(_view(cells), (5.0, 5.0), 0.0, PARAMS).best is None


def _disc_m2(radius_m: float, res: float) -> float:
    """The area of the cells whose centres lie within ``radius_m`` of a cell's centre."""
    r = int(radius_m / res)
    yy, xx = np.mgrid[-r : r + 1, -r : r + 1]
    return float(np.count_nonzero(xx * xx + yy * yy <= r * r)) * res * res


def _nearest_x(frontiers: tuple[Frontier, ...], x_m: float) -> Frontier:
    """The frontier whose centroid lies nearest x = ``x_m``."""
    return min(frontiers, key=lambda f: abs(f.centroid[0] - x_m))


def test_a_frontier_facing_a_mapped_wall_counts_far_less_than_a_doorway() -> None:
    cells = _room(size_m=6.0)
    door = slice(_cell(5.6), _cell(6.4))
    cells[door, _cell(9.0) - 1] = CELL_FREE  # east door: an unknown room beyond it
    cells[door, _cell(3.0)] = CELL_FREE  # west door: a mapped wall 0.5 m beyond it
    cells[:, _cell(2.5)] = CELL_OCCUPIED
    robot = (4.5, 6.0)  # much nearer the west door, facing north
    choice = find_frontiers(_view(cells), robot, math.pi / 2, PARAMS)
    assert len(choice.frontiers) == 2
    east, west = _nearest_x(choice.frontiers, 9.0), _nearest_x(choice.frontiers, 3.0)
    # the 0.5 m strip between the walls, 4 m each way, is all the west door can show
    assert west.gain_m2 < 4.5
    assert east.gain_m2 > 20.0  # about half the 4 m disc
    assert west.gain_m2 < 0.25 * east.gain_m2
    best = choice.best
    assert best is not None and best.goal[0] > 6.0  # the doorway wins despite its route


def test_the_gain_in_open_unknown_space_is_the_discs_area() -> None:
    cells = np.full((200, 200), CELL_UNKNOWN, dtype=np.int8)
    cells[_cell(4.5) : _cell(5.5), _cell(4.5) : _cell(5.5)] = CELL_FREE  # 1 m² seen
    best = find_frontiers(_view(cells), (5.0, 5.0), 0.0, PARAMS).best
    assert best is not None
    # the disc less the seen square (which lies all within it)
    expected = _disc_m2(PARAMS.sensor_range_m, PARAMS.cell_m) - 1.0
    assert math.isclose(best.gain_m2, expected, rel_tol=0.02)


def _pocket() -> tuple[npt.NDArray[np.int8], float]:
    """The room with an east door into a triangular pocket (apex 2 m east of the door) whose
    two sides are one search cell thick, cells that touch only at their corners; and the
    pocket's unknown area (m²)."""
    cells = _room(size_m=4.0)
    k = round(PARAMS.cell_m / RES)  # a search cell in map cells
    east = _cell(7.0) - 1  # the room's east wall
    cells[_cell(4.6) : _cell(5.4), east] = CELL_FREE
    x0 = (east // k + 1) * k  # the first search cell east of the wall
    centre = _cell(5.0) // k * k
    n = round(2.0 / PARAMS.cell_m)
    for i in range(n + 1):
        for side in (-1, 1):
            y, x = centre + side * i * k, x0 + (n - i) * k
            cells[y : y + k, x : x + k] = CELL_OCCUPIED
    # the pocket: the unknown cells 4-connected to the one beyond the door
    labels, _ = ndimage.label(cells == CELL_UNKNOWN)
    inside = labels == labels[_cell(5.0), x0]
    return cells, float(np.count_nonzero(inside)) * RES * RES


def test_a_diagonal_wall_one_cell_thick_does_not_let_the_rays_through() -> None:
    cells, pocket_m2 = _pocket()
    assert 3.0 <= pocket_m2 <= 4.0
    choice = find_frontiers(_view(cells), (5.0, 5.0), 0.0, PARAMS)
    assert len(choice.frontiers) == 1
    gain = choice.frontiers[0].gain_m2
    # all of the pocket, or nearly, and nothing beyond its walls
    assert 0.9 * pocket_m2 <= gain <= pocket_m2 + 1e-9


def test_the_space_beyond_the_grids_edge_counts_as_unknown() -> None:
    cells = np.full((120, 80), CELL_UNKNOWN, dtype=np.int8)
    cells[_cell(2.0) : _cell(4.0), : _cell(2.0)] = CELL_FREE  # open to the grid's west edge
    cells[_cell(2.0) : _cell(4.0), _cell(2.0) :] = CELL_OCCUPIED  # a wall closes off the east
    cells[_cell(2.0) - 1, :] = cells[_cell(4.0), :] = CELL_OCCUPIED
    view = _view(cells)
    choice = find_frontiers(view, (1.0, 3.0), math.pi, PARAMS)
    best = choice.best
    assert best is not None and best.centroid[0] < 0.2
    # beyond the west edge: about half the disc, though none of it is in the grid
    half = _disc_m2(PARAMS.sensor_range_m, PARAMS.cell_m) / 2.0
    assert 0.8 * half <= best.gain_m2 <= 1.1 * half
    # the same place with that space in the grid, as unknown cells, counts the same
    wider = np.full((120, 80 + _cell(5.0)), CELL_UNKNOWN, dtype=np.int8)
    wider[:, _cell(5.0) :] = cells
    moved = find_frontiers(_view(wider), (6.0, 3.0), math.pi, PARAMS).best
    assert moved is not None
    assert math.isclose(moved.gain_m2, best.gain_m2, rel_tol=0.02)
