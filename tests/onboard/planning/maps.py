"""Small occupancy views for the planning tests."""

from __future__ import annotations

import numpy as np

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, OccupancyView

RES = 0.05


def two_walls() -> OccupancyView:
    """15 m x 10 m with two staggered walls: the route must zig-zag."""
    cells = np.full((200, 300), CELL_FREE, dtype=np.int8)
    cells[0:140, 100:104] = CELL_OCCUPIED
    cells[60:200, 200:204] = CELL_OCCUPIED
    return OccupancyView(cells, RES, origin_x_m=-2.0, origin_y_m=1.0)


def boxes(seed: int) -> OccupancyView:
    rng = np.random.default_rng(seed)
    cells = np.full((160, 160), CELL_FREE, dtype=np.int8)
    for _ in range(14):
        x, y = rng.integers(10, 140, 2)
        w, h = rng.integers(4, 24, 2)
        cells[y : y + h, x : x + w] = CELL_OCCUPIED
    cells[0:12, 0:12] = CELL_FREE
    cells[-12:, -12:] = CELL_FREE
    return OccupancyView(cells, RES)


def enclosed_goal() -> OccupancyView:
    cells = np.full((100, 100), CELL_FREE, dtype=np.int8)
    cells[60:90, 60:62] = cells[60:90, 88:90] = CELL_OCCUPIED
    cells[60:62, 60:90] = cells[88:90, 60:90] = CELL_OCCUPIED
    return OccupancyView(cells, RES)


def folded_lanes(lane_m: float, opening_m: float = 0.9) -> OccupancyView:
    """A 6 m arena of two lanes ``lane_m`` wide, one above the other, split by a 0.12 m wall
    from x = 0 to ``opening_m`` short of the far end: a U-turn round the wall's end."""
    length, wall = 6.0, 0.12
    return _walled_room(
        length, 2.0 * lane_m + wall, [(0.0, lane_m, length - opening_m, lane_m + wall)]
    )


def fin_beside_wall() -> OccupancyView:
    """A 4 m x 3 m walled room with a 0.14 m fin from the bottom wall up to y = 1.9 m at
    x = 1.45 m: a robot between the fin and the left wall, facing down, whose goal is past the
    fin must turn round in a space 1.45 m wide (a hold-out's layout, random-15-4)."""
    return _walled_room(4.0, 3.0, [(1.45, 0.0, 1.6, 1.9)])


def _walled_room(
    width: float, height: float, boxes: list[tuple[float, float, float, float]]
) -> OccupancyView:
    """A room from (0, 0) to (width, height) m with 0.1 m walls round it and the ``boxes``
    (x0, y0, x1, y1, m) occupied, on a map padded 0.2 m beyond the room."""
    pad = 0.2
    cells = np.full((round((height + 2 * pad) / RES), round((width + 2 * pad) / RES)), CELL_FREE)
    cells = cells.astype(np.int8)
    walls = [
        (-0.1, -0.1, width + 0.1, 0.0),
        (-0.1, height, width + 0.1, height + 0.1),
        (-0.1, -0.1, 0.0, height + 0.1),
        (width, -0.1, width + 0.1, height + 0.1),
    ]
    for x0, y0, x1, y1 in walls + boxes:
        iy0, iy1 = round((y0 + pad) / RES), round((y1 + pad) / RES)
        ix0, ix1 = round((x0 + pad) / RES), round((x1 + pad) / RES)
        cells[iy0:iy1, ix0:ix1] = CELL_OCCUPIED
    return OccupancyView(cells, RES, origin_x_m=-pad, origin_y_m=-pad)
