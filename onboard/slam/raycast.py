"""Vectorised Bresenham ray tracing on a grid, for the occupancy update.

A beam from the laser's cell to its end cell marks every cell on the way as seen free and the end
cell as seen occupied (hector_slam's ``updateLineBresenhami``). Here all beams of a scan are traced
at once: each beam takes ``n = max(|dx|, |dy|)`` steps of one cell along its major axis and the
minor coordinate is rounded, which visits the same cells as Bresenham's algorithm (the symmetric
DDA form of it). No per-beam Python loop: the samples of all beams are laid out in one flat array
with ``np.repeat``, so the work happens inside numpy (which releases the GIL).

Shared starts are traced once. Near the laser neighbouring beams of a dense scan (1600 beams,
0.225° apart) cross the same cells: at step k a beam's minor coordinate is rint(k·s) with s its
slope, which is monotone in s for beams that share a major axis and direction. So if beams ``lo``
and ``hi`` bracket beam ``i`` in slope and k·(s_hi − s_lo) < 1, beam i's cell at step k is one of
theirs. Beams are sorted by (octant pair, slope); beam ``i`` at rank r within its group takes as
brackets the ranks r − b and r + b (b the lowest set bit of r), whose own brackets lie on coarser
ranks, and starts tracing at the first step the brackets no longer cover (nor reach). The union
of the cells is exactly that of tracing every beam from its start, with 3-4 times fewer samples.
"""

from __future__ import annotations

import itertools
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

# Bracketing margin: k·(s_hi − s_lo) ≤ 1 − _SPREAD_MARGIN keeps float rounding of k·s harmless.
_SPREAD_MARGIN = 1e-6


def _shared_start_offsets(dx: IntArray, dy: IntArray, steps: IntArray) -> IntArray:
    """Per beam, the first step whose cell the bracketing beams do not already visit.

    ``dx``, ``dy`` are the end cells relative to the start cell, ``steps = max(|dx|, |dy|)``.
    """
    n = dx.shape[0]
    xmajor = np.abs(dx) >= np.abs(dy)
    octant = np.where(xmajor, np.where(dx >= 0, 0, 1), np.where(dy > 0, 2, 3))
    octant[steps == 0] = 4
    safe = np.maximum(steps, 1).astype(np.float64)
    slope = np.where(xmajor, dy / safe, dx / safe)  # the minor coordinate per step, in [-1, 1]
    order = np.argsort(octant * 4.0 + slope, kind="stable")
    oct_sorted = octant[order]
    s_sorted = slope[order]
    st_sorted = steps[order]
    # Rank within the octant pair and the pair's size, for every sorted position.
    first = np.searchsorted(oct_sorted, oct_sorted, side="left")
    last = np.searchsorted(oct_sorted, oct_sorted, side="right") - 1
    pos = np.arange(n, dtype=np.int64)
    rank = pos - first
    low_bit = rank & -rank
    lo = pos - low_bit
    hi = np.minimum(pos + low_bit, last)
    spread = s_sorted[hi] - s_sorted[lo]
    with np.errstate(divide="ignore"):
        covered = np.where(
            spread > 0.0,
            np.floor((1.0 - _SPREAD_MARGIN) / np.maximum(spread, 1e-300)),
            np.inf,
        )
    reach = np.minimum(st_sorted[lo], st_sorted[hi]).astype(np.float64)
    k0_sorted = np.minimum(covered, reach)
    k0_sorted[(low_bit == 0) | (hi == pos) | (oct_sorted == 4)] = 0.0
    k0 = np.empty(n, dtype=np.int64)
    k0[order] = k0_sorted.astype(np.int64)
    return k0


def _groups(count: IntArray, max_samples: int) -> list[slice]:
    """Consecutive beams in groups of about ``max_samples`` samples (``count`` per beam); a
    group holds at most ``max_samples`` plus one beam's samples, and whole beams only."""
    cum = np.cumsum(count)
    total = int(cum[-1]) if cum.size else 0
    if total <= max_samples:
        return [slice(0, count.shape[0])]
    bounds = np.searchsorted(cum, np.arange(max_samples, total, max_samples), side="left") + 1
    edges = [0, *np.unique(bounds).tolist()]
    if edges[-1] < count.shape[0]:
        edges.append(count.shape[0])
    return [slice(a, b) for a, b in itertools.pairwise(edges) if b > a]


def _samples(
    start: tuple[int, int],
    dx: IntArray,
    dy: IntArray,
    steps: IntArray,
    k_from: IntArray,
    k_to: IntArray,
) -> tuple[IntArray, IntArray]:
    """Cells (iy, ix) of steps k_from ≤ k < k_to of every beam, beam after beam (for beams
    that stay inside the grid)."""
    count = np.maximum(k_to - k_from, 0)
    total = int(count.sum())
    if total == 0:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    ray = np.repeat(np.arange(dx.shape[0], dtype=np.int64), count)
    shift = (k_from - (np.cumsum(count) - count)).astype(np.float64)
    k = np.arange(total, dtype=np.float64)
    k += shift.take(ray)
    safe = np.maximum(steps, 1).astype(np.float64)
    fx = (dx / safe).take(ray)
    fx *= k
    np.rint(fx, out=fx)
    fy = (dy / safe).take(ray)
    fy *= k
    np.rint(fy, out=fy)
    rows = fy.astype(np.int64)
    rows += start[1]
    cols = fx.astype(np.int64)
    cols += start[0]
    return rows, cols


def _clip_steps(
    start: tuple[int, int], width: int, height: int, dx: IntArray, dy: IntArray, steps: IntArray
) -> tuple[IntArray, IntArray]:
    """(k_from, k_to): the steps of each beam whose major coordinate lies in the grid (at most
    max(width, height) steps, whatever the end point)."""
    sx, sy = start
    xmajor = np.abs(dx) >= np.abs(dy)
    s0 = np.where(xmajor, sx, sy)
    size = np.where(xmajor, width, height)
    ahead = np.where(xmajor, dx, dy) >= 0
    # Major coordinate s0 ± k must lie in [0, size).
    k_lo = np.where(ahead, -s0, s0 - (size - 1))
    k_hi = np.where(ahead, size - 1 - s0, s0) + 1
    k_from = np.clip(k_lo, 0, steps)
    k_to = np.clip(k_hi, k_from, steps)
    return k_from, k_to


def _clipped_samples(
    start: tuple[int, int],
    width: int,
    height: int,
    dx: IntArray,
    dy: IntArray,
    steps: IntArray,
    k_from: IntArray,
    k_to: IntArray,
) -> tuple[IntArray, IntArray]:
    """Cells (iy, ix) of steps k_from ≤ k < k_to of beams that may leave the grid (or start
    outside it), tested cell by cell, outside cells dropped."""
    sx, sy = start
    count = k_to - k_from
    total = int(count.sum())
    if total == 0:
        return np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64)
    ray = np.repeat(np.arange(dx.shape[0], dtype=np.int64), count)
    k = np.arange(total, dtype=np.int64) + (k_from - (np.cumsum(count) - count))[ray]
    safe = np.maximum(steps, 1).astype(np.float64)
    xs = np.rint((dx / safe)[ray] * k).astype(np.int64) + sx
    ys = np.rint((dy / safe)[ray] * k).astype(np.int64) + sy
    ok = (xs >= 0) & (xs < width) & (ys >= 0) & (ys < height)
    return ys[ok], xs[ok]


def trace_ray_chunks(
    start_cell: tuple[int, int],
    end_cells: IntArray,
    width: int,
    height: int,
    max_samples: int,
) -> tuple[Iterator[tuple[IntArray, IntArray]], IntArray]:
    """:func:`trace_rays` in pieces: (the free cells as (iy, ix) arrays of about
    ``max_samples`` samples each, whole beams only, made as they are iterated; the occupied
    end cells, flat).

    The pieces together list what :func:`trace_rays` lists, so a scan's work arrays stay the
    size of one piece, not of the scan.
    """
    if max_samples < 1:
        raise ValueError("max_samples must be positive")
    ends = np.asarray(end_cells, dtype=np.int64).reshape(-1, 2)
    sx, sy = int(start_cell[0]), int(start_cell[1])
    ex, ey = ends[:, 0], ends[:, 1]
    inside_end = (ex >= 0) & (ex < width) & (ey >= 0) & (ey < height)
    occupied = (ey * width + ex)[inside_end]
    dx = ex - sx
    dy = ey - sy
    steps = np.maximum(np.abs(dx), np.abs(dy))
    start_inside = 0 <= sx < width and 0 <= sy < height
    # From a start inside the grid a beam to an end inside stays inside (the cells run
    # monotonically from start to end), so those beams need no per-cell test.
    fast = inside_end if start_inside else np.zeros(ends.shape[0], dtype=bool)

    def pieces() -> Iterator[tuple[IntArray, IntArray]]:
        if fast.any():
            fdx, fdy, fsteps = dx[fast], dy[fast], steps[fast]
            k0 = _shared_start_offsets(fdx, fdy, fsteps)
            for g in _groups(np.maximum(fsteps - k0, 0), max_samples):
                yield _samples((sx, sy), fdx[g], fdy[g], fsteps[g], k0[g], fsteps[g])
        slow = ~fast
        if slow.any():
            sdx, sdy, ssteps = dx[slow], dy[slow], steps[slow]
            k_from, k_to = _clip_steps((sx, sy), width, height, sdx, sdy, ssteps)
            for g in _groups(k_to - k_from, max_samples):
                yield _clipped_samples(
                    (sx, sy), width, height, sdx[g], sdy[g], ssteps[g], k_from[g], k_to[g]
                )

    return pieces(), occupied


def trace_rays(
    start_cell: tuple[int, int], end_cells: IntArray, width: int, height: int
) -> tuple[IntArray, IntArray]:
    """Cells seen free and cells seen occupied by beams from one start cell.

    ``start_cell`` is (ix, iy); ``end_cells`` an (n, 2) integer array of (ix, iy) end cells; the
    grid is ``width`` × ``height`` cells. Returns the flat indices (``iy * width + ix``) of the
    free cells and of the occupied end cells (one per beam whose end lies in the grid). As a set,
    the free cells are the start cell and every cell of every beam up to, not including, its end
    cell; cells shared by several beams may be listed more than once, and a beam alone is listed
    cell by cell from its start. Cells outside the grid are dropped.
    """
    chunks, occupied = trace_ray_chunks(start_cell, end_cells, width, height, 1 << 62)
    parts = [rows * width + cols for rows, cols in chunks]
    if not parts:
        return np.empty(0, dtype=np.int64), occupied
    free = parts[0] if len(parts) == 1 else np.concatenate(parts)
    return free, occupied
