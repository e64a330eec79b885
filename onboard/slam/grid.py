"""One level of the log-odds occupancy grid.

Cells are indexed ``[iy, ix]``; cell ``(ix, iy)`` covers world ``[ox + ix·r, ox + (ix+1)·r) ×
[oy + iy·r, oy + (iy+1)·r)`` (r = resolution in metres, (ox, oy) the world position of the grid's
lower-left corner), as in :class:`onboard.datatypes.OccupancyView`. A cell holds the log-odds of
being occupied, 0 = unknown. Beside it the grid keeps the occupancy probability of every cell
(float32), which the scan matcher interpolates, updated only where cells change.

Update rule (hector_slam's ``GridMapLogOdds``): within one scan a cell is updated at most once,
as free (log-odds += l_free) or, taking priority, as occupied (+= l_occ); values are clamped to
±``limit`` so that a wall that moves can be cleared again.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN
from onboard.slam.raycast import IntArray, trace_rays

FloatArray = npt.NDArray[np.float64]


class LogOddsGrid:
    """A log-odds occupancy grid of one resolution; see the module docstring for the frame."""

    def __init__(
        self,
        resolution_m: float,
        *,
        origin_x_m: float,
        origin_y_m: float,
        width: int,
        height: int,
        log_odds_free: float,
        log_odds_occupied: float,
        limit: float,
    ) -> None:
        if width < 2 or height < 2:
            raise ValueError("a grid needs at least 2 x 2 cells")
        self.resolution_m = float(resolution_m)
        self.origin_x_m = float(origin_x_m)
        self.origin_y_m = float(origin_y_m)
        self.log_odds_free = float(log_odds_free)
        self.log_odds_occupied = float(log_odds_occupied)
        self.limit = float(limit)
        self.log_odds = np.zeros((height, width), dtype=np.float32)
        self.prob = np.full((height, width), 0.5, dtype=np.float32)
        self._mark = np.zeros((height, width), dtype=np.int32)
        self._stamp = 0

    @property
    def width(self) -> int:
        return int(self.log_odds.shape[1])

    @property
    def height(self) -> int:
        return int(self.log_odds.shape[0])

    def world_to_cell(self, xy_m: FloatArray) -> IntArray:
        """(n, 2) world points (metres) to (n, 2) integer (ix, iy) cells (may lie outside)."""
        ix = np.floor((xy_m[:, 0] - self.origin_x_m) / self.resolution_m)
        iy = np.floor((xy_m[:, 1] - self.origin_y_m) / self.resolution_m)
        return np.stack([ix, iy], axis=1).astype(np.int64)

    def update_scan(self, origin_xy_m: tuple[float, float], ends_xy_m: FloatArray) -> IntArray:
        """Integrate the beams from ``origin_xy_m`` to every end point (world metres).

        Returns the flat indices of the cells touched (with repeats), for change tracking.
        """
        start = self.world_to_cell(np.array([origin_xy_m], dtype=np.float64))[0]
        ends = self.world_to_cell(ends_xy_m)
        free, occ = trace_rays((int(start[0]), int(start[1])), ends, self.width, self.height)
        self._stamp += 1
        if self._stamp >= np.iinfo(np.int32).max:
            self._mark[:] = 0
            self._stamp = 1
        mark = self._mark.reshape(-1)
        lo = self.log_odds.reshape(-1)
        mark[occ] = self._stamp
        free = free[mark[free] != self._stamp]
        # Fancy-index += applies once per distinct index: one update per cell per scan.
        lo[free] = np.maximum(lo[free] + np.float32(self.log_odds_free), -self.limit)
        lo[occ] = np.minimum(lo[occ] + np.float32(self.log_odds_occupied), self.limit)
        touched = np.concatenate([free, occ])
        self.refresh_probability(touched)
        return touched

    def refresh_probability(self, flat_indices: IntArray | None = None) -> None:
        """Recompute the probability cache from the log-odds (all cells when None)."""
        if flat_indices is None:
            self.prob[:] = 1.0 / (1.0 + np.exp(-self.log_odds))
            return
        lo = self.log_odds.reshape(-1)[flat_indices]
        self.prob.reshape(-1)[flat_indices] = 1.0 / (1.0 + np.exp(-lo))

    def classes(self) -> npt.NDArray[np.int8]:
        """The cells as ROS occupancy values: occupied (> 0), free (< 0) or unknown (0)."""
        out = np.full(self.log_odds.shape, CELL_UNKNOWN, dtype=np.int8)
        out[self.log_odds < 0.0] = CELL_FREE
        out[self.log_odds > 0.0] = CELL_OCCUPIED
        return out

    def set_classes(self, cells: npt.NDArray[np.int8], strength: float) -> None:
        """Overwrite the grid from ROS occupancy values, ± ``strength`` log-odds."""
        if cells.shape != self.log_odds.shape:
            raise ValueError("cells must have the grid's shape")
        self.log_odds[:] = 0.0
        self.log_odds[cells == CELL_FREE] = -strength
        self.log_odds[cells == CELL_OCCUPIED] = strength
        self.refresh_probability()

    def embed(self, offset_x: int, offset_y: int, width: int, height: int) -> None:
        """Grow to ``width`` × ``height`` cells, the old cells moving to (offset_x, offset_y)."""
        if offset_x < 0 or offset_y < 0:
            raise ValueError("offsets must be non-negative")
        if offset_x + self.width > width or offset_y + self.height > height:
            raise ValueError("the new grid must contain the old one")
        rows = slice(offset_y, offset_y + self.height)
        cols = slice(offset_x, offset_x + self.width)
        lo = np.zeros((height, width), dtype=np.float32)
        lo[rows, cols] = self.log_odds
        prob = np.full((height, width), 0.5, dtype=np.float32)
        prob[rows, cols] = self.prob
        mark = np.zeros((height, width), dtype=np.int32)
        mark[rows, cols] = self._mark
        self.log_odds, self.prob, self._mark = lo, prob, mark
        self.origin_x_m -= offset_x * self.resolution_m
        self.origin_y_m -= offset_y * self.resolution_m
