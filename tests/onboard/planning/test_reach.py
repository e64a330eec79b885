"""onboard.planning.reach: the map's own verdict on a goal, before any planning."""

from __future__ import annotations

import numpy as np

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.planning.reach import reachable

RES = 0.05
HALF_WIDTH = 0.045


def room(width: int = 120, height: int = 80) -> np.ndarray:
    """A walled room of free cells in a sea of unknown, 0.05 m cells, lower-left at (0, 0)."""
    cells = np.full((height + 40, width + 40), CELL_UNKNOWN, dtype=np.int8)
    cells[20 : 20 + height, 20 : 20 + width] = CELL_FREE
    cells[20, 20 : 20 + width] = CELL_OCCUPIED
    cells[20 + height - 1, 20 : 20 + width] = CELL_OCCUPIED
    cells[20 : 20 + height, 20] = CELL_OCCUPIED
    cells[20 : 20 + height, 20 + width - 1] = CELL_OCCUPIED
    return cells


def view(cells: np.ndarray) -> OccupancyView:
    return OccupancyView(cells, RES, origin_x_m=0.0, origin_y_m=0.0)


def judge(cells: np.ndarray, start: tuple[float, float], goal: tuple[float, float], **kw: bool):
    return reachable(
        view(cells),
        start,
        goal,
        body_half_width_m=HALF_WIDTH,
        unknown_is_free=kw.get("unknown_is_free", True),
    )


def test_inside_the_same_room_is_reachable_and_outside_a_closed_room_is_not() -> None:
    cells = room()
    inside = (2.0, 2.0)
    assert judge(cells, inside, (6.0, 4.0)) is True
    assert judge(cells, inside, (0.5, 0.5)) is False  # in the unknown beyond the closed walls
    assert judge(cells, (0.5, 0.5), (7.9, 0.4)) is True  # round the room through the unknown


def test_a_wall_across_the_room_closes_off_its_far_side_until_a_door_opens() -> None:
    cells = room()
    cells[20:100, 80] = CELL_OCCUPIED  # a wall at x = 4.0 m from floor to ceiling
    assert judge(cells, (2.0, 2.0), (5.5, 2.0)) is False
    cells[50:53, 80] = CELL_FREE  # a 0.15 m door: the body (0.09 m) fits
    assert judge(cells, (2.0, 2.0), (5.5, 2.0)) is True
    cells[50:53, 80] = CELL_OCCUPIED
    cells[51, 80] = CELL_FREE  # a one-cell crack: the body does not fit
    assert judge(cells, (2.0, 2.0), (5.5, 2.0)) is False


def test_unknown_space_blocks_when_the_planner_treats_it_as_an_obstacle() -> None:
    cells = room()
    cells[20:100, 80] = CELL_UNKNOWN  # an unseen strip across the room
    assert judge(cells, (2.0, 2.0), (5.5, 2.0), unknown_is_free=True) is True
    assert judge(cells, (2.0, 2.0), (5.5, 2.0), unknown_is_free=False) is False


def test_no_judgement_when_the_robot_itself_has_no_room_or_a_point_is_off_the_map() -> None:
    cells = room()
    assert judge(cells, (1.01, 2.0), (4.0, 2.0)) is None  # the robot's cell touches the wall
    assert judge(cells, (2.0, 2.0), (40.0, 2.0)) is None
    assert judge(cells, (2.0, 2.0), (1.01, 2.0)) is False  # the goal's cell is the wall's


def test_an_unmapped_view_holds_nothing_in_the_way() -> None:
    cells = np.full((50, 50), CELL_UNKNOWN, dtype=np.int8)
    assert judge(cells, (0.5, 0.5), (2.0, 2.0)) is True
