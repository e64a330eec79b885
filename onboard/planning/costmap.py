"""The planner's costmap: which cells the body's centre line may cross.

Built from an ``OccupancyView`` (DESIGN §6 "Planning": inflate by the body half-width plus a
margin). Obstacles are the occupied cells, plus the unknown cells when ``unknown_is_free`` is
off. A cell is blocked when its centre is closer than the inflation radius to an obstacle
cell's centre (Euclidean distance transform, ``scipy.ndimage.distance_transform_edt``); on a
0.05 m grid that leaves any point of a free cell at least ``inflation - 0.06 m`` from the
obstacle's edge.

Window: a SLAM map is mostly unknown space (the default map is 51 m square, the robot has seen
a few metres of it), so the costmap covers only a window of the view: the bounding box of the
known (not unknown) cells and of the points the caller needs (start, goal, a path), grown by
``pad_m`` and clipped to the view. Outside the window lies only unknown space, so with
``unknown_is_free`` a route round the known region stays inside a pad wider than the inflation
(the shortest route never leaves the box of the obstacles and its end points), and with unknown
as obstacle nothing outside is passable anyway; the window's edge counts as blocked, as the
grid's edge does.

Caching: the distance transform is computed once per costmap; the checker of each inflation
radius is derived from it with a few array operations (its jump bound is the obstacle distance
minus the inflation, see ``GridChecker``) and kept, so repeated plans and path checks on one
map version run no transform at all.

Start and goal often sit inside the inflated band (the robot drove close to a wall): a disc
around them is *carved* free, keeping only cells that are at least the endpoint's own
clearance from an obstacle, so the path can leave the band instead of failing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from onboard.datatypes import CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.planning.collision import GridChecker, border_cells
from onboard.planning.lattice import Lattice, lattice_factor

_BOUND_EPS_CELLS = 1e-6  # keeps the derived jump bound strictly below the true distance

Window = tuple[int, int, int, int]  # (iy0, iy1, ix0, ix1) of the view, half-open


@dataclass(frozen=True, slots=True)
class Carve:
    """A disc (world frame, metres) made free where cells are at least ``min_clearance_m`` clear."""

    x_m: float
    y_m: float
    radius_m: float
    min_clearance_m: float


def known_box(view: OccupancyView) -> Window | None:
    """Bounding box (view cells, half-open) of every cell that is not unknown; None if none."""
    known = np.asarray(view.cells) != CELL_UNKNOWN
    rows = np.flatnonzero(known.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(known.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def window_for(
    view: OccupancyView,
    known: Window | None,
    points_m: Iterable[tuple[float, float]],
    pad_m: float,
) -> Window:
    """The view's cells within ``pad_m`` of the known box and of ``points_m`` (world, m)."""
    h, w = view.shape
    boxes = [] if known is None else [known]
    for x, y in points_m:
        if math.isfinite(x) and math.isfinite(y):
            ix, iy = view.world_to_cell(x, y)
            boxes.append((iy, iy + 1, ix, ix + 1))
    if not boxes:
        return 0, h, 0, w
    pad = max(0, math.ceil(pad_m / view.resolution_m))
    y0 = max(0, min(b[0] for b in boxes) - pad)
    y1 = min(h, max(b[1] for b in boxes) + pad)
    x0 = max(0, min(b[2] for b in boxes) - pad)
    x1 = min(w, max(b[3] for b in boxes) + pad)
    if y0 >= y1 or x0 >= x1:
        return 0, h, 0, w
    return y0, y1, x0, x1


def covers(outer: Window, inner: Window) -> bool:
    return (
        outer[0] <= inner[0]
        and outer[1] >= inner[1]
        and outer[2] <= inner[2]
        and (outer[3] >= inner[3])
    )


def union(a: Window, b: Window) -> Window:
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


class Costmap:
    """Obstacle distances of one window of an occupancy view, and the checkers derived from it.

    Cell units of the checkers count from the window's lower-left corner, which lies at world
    ``(origin_x_m, origin_y_m)``.
    """

    def __init__(
        self, view: OccupancyView, *, unknown_is_free: bool, window: Window | None = None
    ) -> None:
        h, w = view.shape
        self.window = (0, h, 0, w) if window is None else window
        y0, y1, x0, x1 = self.window
        if not (0 <= y0 < y1 <= h and 0 <= x0 < x1 <= w):
            raise ValueError(f"window {self.window} is not inside a {h} x {w} view")
        cells = np.asarray(view.cells)[y0:y1, x0:x1]
        obstacle = cells == CELL_OCCUPIED
        if not unknown_is_free:
            obstacle |= cells == CELL_UNKNOWN
        # Anything that is neither free nor unknown (bad values) counts as an obstacle.
        obstacle |= ~((cells == CELL_UNKNOWN) | (cells == 0) | (cells == CELL_OCCUPIED))
        self.view = view
        self.resolution_m = float(view.resolution_m)
        self.origin_x_m = float(view.origin_x_m) + x0 * self.resolution_m
        self.origin_y_m = float(view.origin_y_m) + y0 * self.resolution_m
        self.height, self.width = y1 - y0, x1 - x0
        if np.any(obstacle):
            dist = ndimage.distance_transform_edt(~obstacle)
            self.obstacle_distance_cells = np.asarray(dist, dtype=np.float64)
        else:
            self.obstacle_distance_cells = np.full(obstacle.shape, np.inf)
        self.obstacle_distance_m = self.obstacle_distance_cells * self.resolution_m
        self._border = border_cells(self.height, self.width)
        self._checkers: dict[float, GridChecker] = {}
        self._lattices: dict[tuple[float, float], Lattice] = {}

    # ------------------------------------------------------------------ frames
    def to_cell(self, x_m: float, y_m: float) -> tuple[float, float]:
        """World metres to continuous cell units (window corner at 0, 0)."""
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
        """Whether the world point lies in the window."""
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
            window = self._carve_window(c)
            if window is not None:
                (y0, y1, x0, x1), free = window
                blocked[y0:y1, x0:x1] &= ~free
        return blocked

    def checker(self, inflation_m: float, carves: Sequence[Carve] = ()) -> GridChecker:
        """The checker of ``blocked(inflation_m, carves)`` (the uncarved one is cached)."""
        key = float(inflation_m)
        base = self._checkers.get(key)
        if base is None:
            blocked = np.asarray(self.obstacle_distance_m < inflation_m)
            # |x - b| >= d(x) - d(b) > d(x) - inflation for every blocked cell b (triangle
            # inequality on the obstacle distance d), so this bounds the distance to the
            # blocked set from below; the window's outside is bounded by ``border_cells``.
            bound = np.floor(
                self.obstacle_distance_cells - inflation_m / self.resolution_m - _BOUND_EPS_CELLS
            )
            base = GridChecker(blocked, np.minimum(bound, self._border))
            self._checkers[key] = base
        if not carves:
            return base
        freed = np.zeros((self.height, self.width), dtype=bool)
        for c in carves:
            window = self._carve_window(c)
            if window is not None:
                (y0, y1, x0, x1), free = window
                freed[y0:y1, x0:x1] |= free
        return base.freed(freed) if freed.any() else base

    def lattice(self, inflation_m: float, cell_m: float) -> Lattice:
        """The coarse lattice (cells about ``cell_m`` wide) of the uncarved ``blocked(inflation_m)``
        (cached); it serves every carved checker of that inflation, which blocks fewer cells."""
        key = (float(inflation_m), float(cell_m))
        lat = self._lattices.get(key)
        if lat is None:
            factor = lattice_factor(self.height, self.width, self.resolution_m, cell_m)
            lat = Lattice(self.checker(inflation_m).blocked, factor)
            self._lattices[key] = lat
        return lat

    def _carve_window(self, c: Carve) -> tuple[Window, npt.NDArray[np.bool_]] | None:
        """The carve's cell box and, inside it, the cells it frees."""
        u, v = self.to_cell(c.x_m, c.y_m)
        r = c.radius_m / self.resolution_m
        if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(r)):
            return None
        x0, x1 = max(0, math.floor(u - r)), min(self.width, math.ceil(u + r) + 1)
        y0, y1 = max(0, math.floor(v - r)), min(self.height, math.ceil(v + r) + 1)
        if x0 >= x1 or y0 >= y1:
            return None
        ys, xs = np.mgrid[y0:y1, x0:x1]
        near = (xs + 0.5 - u) ** 2 + (ys + 0.5 - v) ** 2 <= r * r
        clear = self.obstacle_distance_m[y0:y1, x0:x1] >= c.min_clearance_m
        return (y0, y1, x0, x1), near & clear
