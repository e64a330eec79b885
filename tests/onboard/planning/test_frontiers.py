"""Frontiers on the map and the choice of the next one (onboard.planning.frontiers)."""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.planning.frontiers import ExploreParams, find_frontiers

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
