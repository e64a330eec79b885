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
