"""The planner's costmap: which cells the body's centre line may cross.

Built from an ``OccupancyView`` (DESIGN §6 "Planning": inflate by the body half-width plus a
margin). Obstacles are the occupied cells, plus the unknown cells when ``unknown_is_free`` is
off. A cell is blocked when its centre is closer than the inflation radius to an obstacle
cell's centre (Euclidean distance transform, ``scipy.ndimage.distance_transform_edt``); on a
0.05 m grid that leaves any point of a free cell at least ``inflation - 0.06 m`` from the
obstacle's edge.

Start and goal often sit inside the inflated band (the robot drove close to a wall): a disc
around them is *carved* free, keeping only cells that are at least the endpoint's own
clearance from an obstacle, so the path can leave the band instead of failing.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from onboard.datatypes import CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.planning.collision import GridChecker


@dataclass(frozen=True, slots=True)
class Carve:
    """A disc (world frame, metres) made free where cells are at least ``min_clearance_m`` clear."""

    x_m: float
    y_m: float
    radius_m: float
    min_clearance_m: float


class Costmap:
    """Obstacle distances of one occupancy view and the grid checkers derived from it."""

    def __init__(self, view: OccupancyView, *, unknown_is_free: bool) -> None:
        cells = np.asarray(view.cells)
        obstacle = cells == CELL_OCCUPIED
        if not unknown_is_free:
            obstacle |= cells == CELL_UNKNOWN
        # Anything that is neither free nor unknown (bad values) counts as an obstacle.
        obstacle |= ~np.isin(cells, (CELL_UNKNOWN, 0, CELL_OCCUPIED))
        self.view = view
        self.resolution_m = float(view.resolution_m)
        self.origin_x_m = float(view.origin_x_m)
        self.origin_y_m = float(view.origin_y_m)
        self.height, self.width = view.shape
        if np.any(obstacle):
            dist = ndimage.distance_transform_edt(~obstacle)
            self.obstacle_distance_m = np.asarray(dist, dtype=np.float64) * self.resolution_m
        else:
            self.obstacle_distance_m = np.full(obstacle.shape, np.inf)

    # ------------------------------------------------------------------ frames
    def to_cell(self, x_m: float, y_m: float) -> tuple[float, float]:
        """World metres to continuous cell units (grid corner at 0, 0)."""
        return (
            (x_m - self.origin_x_m) / self.resolution_m,
            (y_m - self.origin_y_m) / self.resolution_m,
        )

    def to_world(self, u: float, v: float) -> tuple[float, float]:
        """Continuous cell units to world metres."""
        return (
            self.origin_x_m + u * self.resolution_m,
            self.origin_y_m + v * self.resolution_m,
        )

    def contains(self, x_m: float, y_m: float) -> bool:
        u, v = self.to_cell(x_m, y_m)
        return 0.0 <= u < self.width and 0.0 <= v < self.height

    def clearance_at(self, x_m: float, y_m: float) -> float:
        """Distance (m) from the cell holding the point to the nearest obstacle cell; 0 outside."""
        u, v = self.to_cell(x_m, y_m)
        if not (math.isfinite(u) and math.isfinite(v)):
            return 0.0
        ix, iy = math.floor(u), math.floor(v)
        if not (0 <= ix < self.width and 0 <= iy < self.height):
            return 0.0
        return float(self.obstacle_distance_m[iy, ix])

    # ---------------------------------------------------------------- checkers
    def blocked(self, inflation_m: float, carves: Sequence[Carve] = ()) -> npt.NDArray[np.bool_]:
        """Cells closer than ``inflation_m`` to an obstacle, minus the carved discs."""
        blocked = np.asarray(self.obstacle_distance_m < inflation_m)
        for c in carves:
            self._carve(blocked, c)
        return blocked

    def checker(self, inflation_m: float, carves: Sequence[Carve] = ()) -> GridChecker:
        return GridChecker(self.blocked(inflation_m, carves))

    def _carve(self, blocked: npt.NDArray[np.bool_], c: Carve) -> None:
        u, v = self.to_cell(c.x_m, c.y_m)
        r = c.radius_m / self.resolution_m
        x0, x1 = max(0, math.floor(u - r)), min(self.width, math.ceil(u + r) + 1)
        y0, y1 = max(0, math.floor(v - r)), min(self.height, math.ceil(v + r) + 1)
        if x0 >= x1 or y0 >= y1:
            return
        ys, xs = np.mgrid[y0:y1, x0:x1]
        near = (xs + 0.5 - u) ** 2 + (ys + 0.5 - v) ** 2 <= r * r
        clear = self.obstacle_distance_m[y0:y1, x0:x1] >= c.min_clearance_m
        window = blocked[y0:y1, x0:x1]
        window[near & clear] = False
