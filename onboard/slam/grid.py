"""One level of the log-odds occupancy grid.

Cells are indexed ``[iy, ix]``; cell ``(ix, iy)`` covers world ``[ox + ix·r, ox + (ix+1)·r) ×
[oy + iy·r, oy + (iy+1)·r)`` (r = resolution in metres, (ox, oy) the world position of the grid's
lower-left corner), as in :class:`onboard.datatypes.OccupancyView`. A cell holds the log-odds of
being occupied, 0 = unknown. Beside it the grid keeps the occupancy probability of every cell
(float32), which the scan matcher interpolates, updated only where cells change.
Coarser levels of the map are pooled from the finer ones (:meth:`LogOddsGrid.pool_from`) rather
than ray-traced again, which costs a few percent of the tracing.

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


def _rows_cols(flat: IntArray, width: int) -> tuple[IntArray, IntArray]:
    """(iy, ix) of flat cell indices (floor division by a scalar is fast, modulo is not)."""
    rows = flat // width
    cols = flat - rows * width
    return rows, cols


def _probability(log_odds: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
    """Occupancy probability 1 / (1 + e^-l) of log-odds ``l`` (a new array)."""
    p = np.negative(log_odds)
    np.exp(p, out=p)
    p += np.float32(1.0)
    np.reciprocal(p, out=p)
    return p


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
        self._mark = np.zeros((height, width), dtype=np.int32)  # scratch for _unique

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

        Returns the flat indices of the cells changed, each once, for the coarser levels and
        change tracking.
        """
        start = self.world_to_cell(np.array([origin_xy_m], dtype=np.float64))[0]
        ends = self.world_to_cell(ends_xy_m)
        free, occ = trace_rays((int(start[0]), int(start[1])), ends, self.width, self.height)
        occ = self._unique(occ, exclude=None)
        free = self._unique(free, exclude=occ)
        lo = self.log_odds.reshape(-1)
        prob = self.prob.reshape(-1)
        for cells, add in ((free, self.log_odds_free), (occ, self.log_odds_occupied)):
            values = lo.take(cells)
            values += np.float32(add)
            np.clip(values, np.float32(-self.limit), np.float32(self.limit), out=values)
            lo[cells] = values
            prob[cells] = _probability(values)
        return np.concatenate([free, occ])

    def _unique(self, flat: IntArray, exclude: IntArray | None) -> IntArray:
        """``flat`` without repeats and without the cells of ``exclude`` (order kept).

        Each sample writes its position into the scratch grid; the sample that reads its own
        position back is the one kept for its cell (last writer wins), in O(n) without sorting.
        """
        n = flat.shape[0]
        if n == 0:
            return flat
        ids = np.arange(n, dtype=np.int32)
        mark = self._mark.reshape(-1)
        mark[flat] = ids
        if exclude is not None and exclude.size:
            mark[exclude] = -1
        kept: IntArray = flat[mark.take(flat) == ids]
        return kept

    def pool_from(self, finer: LogOddsGrid, fine_flat: IntArray) -> IntArray:
        """Recompute the cells above the changed cells ``fine_flat`` of the level below.

        A cell holds the largest log-odds of its 2 × 2 finer cells if one of them is occupied
        (so a thin wall survives), else the smallest (free if any was seen free), the rule by
        which a loaded map's coarser levels are built. ``finer`` must have twice this grid's
        width and height and the same origin. Returns this grid's changed cells, each once.
        """
        if finer.width != 2 * self.width or finer.height != 2 * self.height:
            raise ValueError("the finer grid must have twice the cells on each side")
        fw, w = finer.width, self.width
        fy, fx = _rows_cols(fine_flat, fw)
        fy >>= 1
        fx >>= 1
        fy *= w
        fy += fx
        parent = self._unique(fy, exclude=None)
        py, px = _rows_cols(parent, w)
        child = py * (2 * fw)
        child += 2 * px
        flo = finer.log_odds.reshape(-1)
        a, b = flo.take(child), flo.take(child + 1)
        child += fw
        c, d = flo.take(child), flo.take(child + 1)
        high = np.maximum(a, b)
        np.maximum(high, c, out=high)
        np.maximum(high, d, out=high)
        low = np.minimum(a, b)
        np.minimum(low, c, out=low)
        np.minimum(low, d, out=low)
        values = np.where(high > 0.0, high, low)
        self.log_odds.reshape(-1)[parent] = values
        self.prob.reshape(-1)[parent] = _probability(values)
        return parent

    def refresh_probability(self, flat_indices: IntArray | None = None) -> None:
        """Recompute the probability cache from the log-odds (all cells when None)."""
        if flat_indices is None:
            self.prob[:] = 1.0 / (1.0 + np.exp(-self.log_odds))
            return
        values = self.log_odds.reshape(-1).take(flat_indices)
        self.prob.reshape(-1)[flat_indices] = _probability(values)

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
