"""Exact segment-versus-grid collision checks.

Coordinates here are *cell units*: the grid's lower-left corner is (0, 0) and cell ``(ix, iy)``
is the closed square ``[ix, ix + 1] × [iy, iy + 1]``. A segment collides when it touches any
blocked cell or leaves the grid. The traversal is Amanatides & Woo's DDA ("A fast voxel
traversal algorithm", Eurographics 1987) made a supercover: where the segment crosses a cell
corner exactly, both side cells are tested too, so a segment can never slip between two
diagonal blocked cells. Nothing is point-sampled.

Speed-up without losing exactness: every cell stores a lower bound ``c`` of the Euclidean
distance from its centre to the nearest blocked cell's centre (the grid's outside counts as
blocked; whole cells, capped at 255; 0 = blocked, 1 = free with no bound). From a point in a
cell whose value is ``c``, every point closer than ``c - sqrt(2)`` is free, so the traversal
jumps over that stretch ("sphere tracing") and resumes the DDA beyond it. A bare grid gets the
bound from a chessboard distance transform; the planner's costmap passes a tighter one derived
from its obstacle distance transform (``Costmap``), so it never runs a transform per checker.
A segment shorter than its start cell's free disc (a curve's chords, mostly) is accepted from
that one lookup.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
from scipy import ndimage

_INF = math.inf
_EPS = 1e-10
_JUMP_MIN = 3  # jump only when it skips at least ~1.6 cells
_SQRT2 = math.sqrt(2.0) + 1e-9


def clearance_cells(blocked: npt.NDArray[np.bool_]) -> npt.NDArray[np.float64]:
    """Chessboard distance (cells, centre to centre) from every cell to the nearest blocked one.

    It never exceeds the Euclidean distance, so a disc of that radius holds no blocked centre.

    The grid's outside counts as blocked (a one-cell frame is added before the transform), so
    a free disc never reaches past the border. Blocked cells get 0.
    """
    padded = np.zeros((blocked.shape[0] + 2, blocked.shape[1] + 2), dtype=bool)
    padded[1:-1, 1:-1] = ~blocked
    dist = ndimage.distance_transform_cdt(padded, metric="chessboard")
    return np.asarray(dist[1:-1, 1:-1], dtype=np.float64)


def border_cells(height: int, width: int) -> npt.NDArray[np.float64]:
    """Distance (cells, centre to centre) from every cell to the nearest cell outside the grid."""
    iy = np.arange(height, dtype=np.float64)[:, None]
    ix = np.arange(width, dtype=np.float64)[None, :]
    return np.minimum(np.minimum(iy + 1.0, height - iy), np.minimum(ix + 1.0, width - ix))


def _quantised(
    blocked: npt.NDArray[np.bool_], clearance: npt.NDArray[np.float64]
) -> npt.NDArray[np.uint8]:
    """The checker's per-cell bytes: free cells hold their bound in whole cells, at least 1
    (free, no jump) and at most 255; blocked cells 0; NaN counts as no bound."""
    clear = np.clip(np.nan_to_num(clearance, nan=1.0, posinf=255.0), 1.0, 255.0)
    q = clear.astype(np.uint8)
    q[blocked] = 0
    return q


class GridChecker:
    """Collision queries on one blocked-cell grid (indexed ``[iy, ix]``), in cell units.

    ``clearance`` (optional, same shape, cells) must be a lower bound of the Euclidean distance
    from each cell's centre to the nearest blocked or outside cell's centre; without it one is
    computed (``clearance_cells``). Only free cells' values are used.
    """

    def __init__(
        self,
        blocked: npt.NDArray[np.bool_],
        clearance: npt.NDArray[np.float64] | None = None,
    ) -> None:
        if blocked.ndim != 2 or blocked.shape[0] < 1 or blocked.shape[1] < 1:
            raise ValueError("blocked must be a non-empty 2-D array")
        self.blocked = np.asarray(blocked, dtype=bool)
        self.height, self.width = (int(s) for s in self.blocked.shape)
        if clearance is None:
            clearance = clearance_cells(self.blocked)
        elif clearance.shape != self.blocked.shape:
            raise ValueError("clearance must have the shape of blocked")
        self._q = _quantised(self.blocked, clearance).tobytes()

    def freed(self, cells: npt.NDArray[np.bool_]) -> GridChecker:
        """A copy with the ``cells`` mask made free (their bound 1; all other bounds stay valid,
        since freeing cells only moves every blocked cell farther away)."""
        out = object.__new__(GridChecker)
        out.blocked = self.blocked & ~cells
        out.height, out.width = self.height, self.width
        q = np.frombuffer(self._q, dtype=np.uint8).reshape(self.blocked.shape).copy()
        q[cells & self.blocked] = 1
        out._q = q.tobytes()
        return out

    def patched(
        self,
        pieces: Sequence[
            tuple[tuple[int, int, int, int], npt.NDArray[np.bool_], npt.NDArray[np.float64]]
        ],
    ) -> GridChecker:
        """A copy with the cells of each piece's box (iy0, iy1, ix0, ix1, half-open) replaced
        by its ``blocked`` cells and ``clearance`` bound (of the box's shape; as for the
        constructor), so it equals a checker built on the whole grid with those cells."""
        out = object.__new__(GridChecker)
        out.blocked = self.blocked.copy()
        out.height, out.width = self.height, self.width
        q = bytearray(self._q)
        grid = np.frombuffer(q, dtype=np.uint8).reshape(self.blocked.shape)
        for (y0, y1, x0, x1), blocked, clearance in pieces:
            out.blocked[y0:y1, x0:x1] = blocked
            grid[y0:y1, x0:x1] = _quantised(np.asarray(blocked, dtype=bool), clearance)
        out._q = bytes(q)
        return out

    def point_free(self, x: float, y: float) -> bool:
        """Whether the cell holding (x, y) is free (points on a boundary: the upper cell)."""
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        ix, iy = math.floor(x), math.floor(y)
        if not (0 <= ix < self.width and 0 <= iy < self.height):
            return False
        return self._q[iy * self.width + ix] != 0

    def free_radius(self, x: float, y: float) -> float:
        """A radius (cells) around (x, y) that is certainly free; 0 when unknown or blocked."""
        ix, iy = math.floor(x), math.floor(y)
        if not (0 <= ix < self.width and 0 <= iy < self.height):
            return 0.0
        return max(0.0, self._q[iy * self.width + ix] - _SQRT2)

    def segment_free(self, x0: float, y0: float, x1: float, y1: float) -> bool:
        """Whether the closed segment touches no blocked cell and stays inside the grid."""
        return self.first_hit(x0, y0, x1, y1) == _INF

    def first_hit(self, x0: float, y0: float, x1: float, y1: float) -> float:
        """Parameter t in [0, 1] where the segment first touches a blocked cell, else ``inf``.

        Everything on the segment before ``t`` is free, so the point at ``t`` minus a little
        is a safe place to stop.
        """
        w, h, q = self.width, self.height, self._q
        if not (
            math.isfinite(x0) and math.isfinite(y0) and math.isfinite(x1) and math.isfinite(y1)
        ):
            return 0.0
        dx, dy = x1 - x0, y1 - y0
        length = math.hypot(dx, dy)
        if length == 0.0:
            return _INF if self.point_free(x0, y0) else 0.0
        ix, iy = math.floor(x0), math.floor(y0)
        if 0 <= ix < w and 0 <= iy < h and q[iy * w + ix] - _SQRT2 > length:
            return _INF  # short segment inside the start cell's free disc (curve chords)
        t = 0.0
        while True:
            hit, t = self._march(x0, y0, dx, dy, length, t)
            if hit:
                return t

    def _march(
        self, x0: float, y0: float, dx: float, dy: float, length: float, t: float
    ) -> tuple[bool, float]:
        """The DDA from parameter ``t`` on: (True, t of the first blocked touch or ``inf``
        when the end is reached free), or (False, t beyond a certified free disc to resume
        from)."""
        w, h, q = self.width, self.height, self._q
        px, py = x0 + dx * t, y0 + dy * t
        ix, iy = math.floor(px), math.floor(py)
        sx, tdx, tmx = _axis(px, ix, dx, t)
        sy, tdy, tmy = _axis(py, iy, dy, t)
        t_entry = t
        while True:
            if not (0 <= ix < w and 0 <= iy < h):
                return True, t_entry
            c = q[iy * w + ix]
            if c == 0:
                return True, t_entry
            if c >= _JUMP_MIN:
                # The disc of radius c - sqrt(2) around the entry point is free.
                t = t_entry + (c - _SQRT2) / length
                return (True, _INF) if t >= 1.0 else (False, t)
            if tmx < tmy - _EPS:
                if tmx > 1.0:
                    return True, _INF
                t_entry = tmx
                ix += sx
                tmx += tdx
            elif tmy < tmx - _EPS:
                if tmy > 1.0:
                    return True, _INF
                t_entry = tmy
                iy += sy
                tmy += tdy
            else:
                # Through a cell corner: the two side cells are touched as well.
                if tmx > 1.0:
                    return True, _INF
                t_entry = tmx
                if self._corner_blocked(ix, iy, sx, sy):
                    return True, t_entry
                ix += sx
                iy += sy
                tmx += tdx
                tmy += tdy

    def _corner_blocked(self, ix: int, iy: int, sx: int, sy: int) -> bool:
        """Whether a side cell of the corner between cell (ix, iy) and its diagonal
        neighbour (ix + sx, iy + sy) is blocked or outside."""
        w, h, q = self.width, self.height, self._q
        for cx, cy in ((ix + sx, iy), (ix, iy + sy)):
            if not (0 <= cx < w and 0 <= cy < h) or q[cy * w + cx] == 0:
                return True
        return False


def _axis(p: float, i: int, d: float, t: float) -> tuple[int, float, float]:
    """One axis of the DDA from coordinate ``p`` in cell ``i`` at parameter ``t`` moving by
    ``d`` per unit of t: the step (+1, -1, 0), t per cell and t at the next cell boundary."""
    if d > 0.0:
        return 1, 1.0 / d, t + (i + 1 - p) / d
    if d < 0.0:
        return -1, -1.0 / d, t + (i - p) / d
    return 0, _INF, _INF
