"""Vectorised Bresenham ray tracing on a grid, for the occupancy update.

A beam from the laser's cell to its end cell marks every cell on the way as seen free and the end
cell as seen occupied (hector_slam's ``updateLineBresenhami``). Here all beams of a scan are traced
at once: each beam takes ``n = max(|dx|, |dy|)`` steps of one cell along its major axis and the
minor coordinate is rounded, which visits the same cells as Bresenham's algorithm (the symmetric
DDA form of it). No per-beam Python loop: the samples of all beams are laid out in one flat array
with ``np.repeat``, so the work happens inside numpy.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]


def trace_rays(
    start_cell: tuple[int, int], end_cells: IntArray, width: int, height: int
) -> tuple[IntArray, IntArray]:
    """Cells seen free and cells seen occupied by beams from one start cell.

    ``start_cell`` is (ix, iy); ``end_cells`` an (n, 2) integer array of (ix, iy) end cells; the
    grid is ``width`` × ``height`` cells. Returns the flat indices (``iy * width + ix``) of the free
    cells (the start cell and every cell up to, not including, each end cell; duplicates kept)
    and of the occupied end cells. Cells outside the grid are dropped.
    """
    ends = np.asarray(end_cells, dtype=np.int64).reshape(-1, 2)
    sx, sy = int(start_cell[0]), int(start_cell[1])
    dx = ends[:, 0] - sx
    dy = ends[:, 1] - sy
    steps = np.maximum(np.abs(dx), np.abs(dy))
    total = int(steps.sum())
    if total > 0:
        ray = np.repeat(np.arange(ends.shape[0], dtype=np.int64), steps)
        first = np.cumsum(steps) - steps
        k = np.arange(total, dtype=np.int64) - first[ray]
        safe = np.maximum(steps, 1).astype(np.float64)
        fx = (dx / safe)[ray] * k
        fy = (dy / safe)[ray] * k
        xs = np.rint(fx).astype(np.int64) + sx
        ys = np.rint(fy).astype(np.int64) + sy
        inside = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
        free = (ys * width + xs)[inside]
    else:
        free = np.empty(0, dtype=np.int64)
    ex, ey = ends[:, 0], ends[:, 1]
    inside_end = (ex >= 0) & (ex < width) & (ey >= 0) & (ey < height)
    occupied = (ey * width + ex)[inside_end]
    return free, occupied
