"""One level of the log-odds occupancy grid, stored in tiles allocated where scans reach.

Cells are indexed ``[iy, ix]``; cell ``(ix, iy)`` covers world ``[ox + ix·r, ox + (ix+1)·r) ×
[oy + iy·r, oy + (iy+1)·r)`` (r = resolution in metres, (ox, oy) the world position of the grid's
lower-left corner), as in :class:`onboard.datatypes.OccupancyView`. A cell holds the log-odds of
being occupied, 0 = unknown. Coarser levels of the map are pooled from the finer ones
(:meth:`LogOddsGrid.pool_from`) rather than ray-traced again, which costs a few percent of the
tracing.

Update rule (hector_slam's ``GridMapLogOdds``): within one scan a cell is updated at most once,
as free (log-odds += l_free) or, taking priority, as occupied (+= l_occ); values are clamped to
±``limit`` so that a wall that moves can be cleared again.

Storage. The grid (``width`` × ``height`` cells, the area the map spans) is cut into square
tiles of ``tile_cells`` cells; a table holds, per tile, where its slot begins in a pool of tile
storage, or 0, the start of slot 0, a tile that stays unknown, when no scan has reached it. A
tile is allocated the first time one of its cells is written, so memory follows the seen area.
The pool is one array reserved for the largest map (``capacity_tiles``) with ``np.zeros``: the
operating system maps its pages only when a tile is first written, and growing the map moves no
cell, it only re-indexes the small table. Each slot holds the tile's cells plus one column and
one row of the tiles to its right and above (the *apron*, kept in step on every write), so the
matcher's bilinear 2 × 2 neighbourhood always lies in one slot: one table look-up per point.

A cell stores a 16-bit code of its log-odds value (:class:`LogOddsCodes`, shared by a map's
levels): a map holds few distinct values (sums of l_free and l_occ, clamped), and a code's
float32 log-odds, occupancy probability (which the matcher interpolates) and ROS class are looked
up in small tables. So a cell costs 2 bytes instead of 8 for float32 log-odds and probability,
and the numbers are the same float32 values, computed by the same operations, as on a dense
float32 grid.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN
from onboard.slam.raycast import IntArray, trace_ray_chunks

FloatArray = npt.NDArray[np.float64]
Codes = npt.NDArray[np.uint16]

MAX_CODES = 1 << 16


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


class LogOddsCodes:
    """The distinct log-odds values of a map, each with a 16-bit code; code 0 is 0.0 (unknown).

    ``values`` (float32), ``prob`` (float32 occupancy probability), ``classes`` (int8 ROS
    values) and ``rank`` (the code's place when the codes are ordered by value; the values are
    distinct) are indexed by code, ``by_rank`` is the code of each place. The next code after a
    free or occupied update is kept per code, so that an update maps codes to codes in one array
    look-up. Should a map ever hold 65,536 distinct values, a new value takes the code of the
    nearest known one (a change of less than the spacing of the known values).
    """

    def __init__(self, log_odds_free: float, log_odds_occupied: float, limit: float) -> None:
        self.log_odds_free = float(log_odds_free)
        self.log_odds_occupied = float(log_odds_occupied)
        self.limit = float(limit)
        self.values = np.zeros(1, dtype=np.float32)
        self.prob = _probability(self.values)
        self.classes = np.array([CELL_UNKNOWN], dtype=np.int8)
        self._index: dict[float, int] = {0.0: 0}
        self._sorted_values = self.values.copy()
        self._sorted_codes = np.zeros(1, dtype=np.uint16)
        self.rank = np.zeros(1, dtype=np.uint16)
        self._next = {
            True: np.full(1, -1, dtype=np.int32),
            False: np.full(1, -1, dtype=np.int32),
        }

    def __len__(self) -> int:
        return int(self.values.shape[0])

    @property
    def by_rank(self) -> Codes:
        """The codes ordered by their values (the inverse of :attr:`rank`)."""
        return self._sorted_codes

    def intern(self, values: npt.NDArray[np.float32]) -> Codes:
        """The codes of float32 log-odds ``values`` (new values get new codes)."""
        flat = np.asarray(values, dtype=np.float32).reshape(-1)
        uniq, inverse = np.unique(flat, return_inverse=True)
        codes = np.empty(uniq.shape[0], dtype=np.uint16)
        new: list[float] = []
        for k, v in enumerate(uniq.tolist()):
            code = self._index.get(v)
            if code is None:
                if len(self) + len(new) >= MAX_CODES:
                    code = self._nearest(v)
                else:
                    code = len(self) + len(new)
                    self._index[v] = code
                    new.append(v)
            codes[k] = code
        if new:
            self._add(np.array(new, dtype=np.float32))
        out: Codes = codes[inverse].reshape(np.shape(values))
        return out

    def lookup(self, values: npt.NDArray[np.float32]) -> Codes:
        """The codes of values the map already holds (pooled cells copy a child's value)."""
        pos = np.searchsorted(self._sorted_values, values)
        np.minimum(pos, self._sorted_values.shape[0] - 1, out=pos)
        out: Codes = self._sorted_codes.take(pos)
        return out

    def after(self, codes: Codes, occupied: bool) -> Codes:
        """The codes after one free (``occupied`` False) or occupied update of cells ``codes``."""
        table = self._next[occupied]
        nxt = table.take(codes)
        missing = nxt < 0
        if missing.any():
            todo = np.unique(codes[missing])
            values = self.values.take(todo)
            values += np.float32(self.log_odds_occupied if occupied else self.log_odds_free)
            np.clip(values, np.float32(-self.limit), np.float32(self.limit), out=values)
            new_codes = self.intern(values)
            table = self._next[occupied]  # intern may have grown the tables
            table[todo] = new_codes
            nxt = table.take(codes)
        out: Codes = nxt.astype(np.uint16)
        return out

    def _nearest(self, v: float) -> int:
        pos = int(np.searchsorted(self._sorted_values, v))
        lo, hi = max(0, pos - 1), min(pos, self._sorted_values.shape[0] - 1)
        best = lo if abs(self._sorted_values[lo] - v) <= abs(self._sorted_values[hi] - v) else hi
        return int(self._sorted_codes[best])

    def _add(self, new: npt.NDArray[np.float32]) -> None:
        self.values = np.concatenate([self.values, new])
        self.prob = np.concatenate([self.prob, _probability(new)])
        cls = np.full(new.shape[0], CELL_UNKNOWN, dtype=np.int8)
        cls[new < 0.0] = CELL_FREE
        cls[new > 0.0] = CELL_OCCUPIED
        self.classes = np.concatenate([self.classes, cls])
        order = np.argsort(self.values, kind="stable")
        self._sorted_values = self.values[order]
        self._sorted_codes = order.astype(np.uint16)
        self.rank = np.empty(order.shape[0], dtype=np.uint16)
        self.rank[order] = np.arange(order.shape[0], dtype=np.uint16)
        pad = np.full(new.shape[0], -1, dtype=np.int32)
        for key in (True, False):
            self._next[key] = np.concatenate([self._next[key], pad])


class Scratch:
    """Reusable work arrays over a box around one scan's reach, shared by a map's levels (they
    use them one after the other, and each clears what it set): a one-byte mark per cell of
    the finest level (which cells this scan already updated, so that each cell is updated once
    and an occupied cell never as free), and an int32 sample index per cell of the coarser
    levels (which of a cell's repeated parents to keep), 2 bytes per fine cell of the box in
    all, not per cell of the map."""

    def __init__(self) -> None:
        self._marks = np.zeros(0, dtype=np.uint8)
        self._ids = np.zeros(0, dtype=np.int32)

    @property
    def nbytes(self) -> int:
        return int(self._marks.nbytes + self._ids.nbytes)

    def marks(self, size: int) -> npt.NDArray[np.uint8]:
        """At least ``size`` zero bytes; set them back to zero after use."""
        if self._marks.shape[0] < size:
            self._marks = np.zeros(size, dtype=np.uint8)
        return self._marks

    def ids(self, size: int) -> npt.NDArray[np.int32]:
        """At least ``size`` int32 of -1; set them back to -1 after use."""
        if self._ids.shape[0] < size:
            self._ids = np.full(size, -1, dtype=np.int32)
        return self._ids


Box = tuple[int, int, int, int]
"""(row0, col0, rows, cols) of a rectangle of a grid's cells."""

CellIndex = npt.NDArray[np.signedinteger[Any]]
Cells = tuple[CellIndex, CellIndex]
"""(iy, ix) of cells: two integer arrays of one length (int16 where the grid allows)."""

CHUNK_SAMPLES = 1 << 14
"""Samples (cells along beams) updated per step of the ray update: the work arrays are the size
of one step, not of the scan, so the allocator keeps no scan-sized buffers (a 25 m scan at
0.025 m is up to 500,000 samples)."""


def parent_box(box: Box) -> Box:
    """The box of the cells one level coarser that hold the cells of ``box``."""
    r0, c0, rows, cols = box
    pr, pc = r0 >> 1, c0 >> 1
    return pr, pc, ((r0 + rows - 1) >> 1) - pr + 1, ((c0 + cols - 1) >> 1) - pc + 1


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
        tile_cells: int = 64,
        capacity_tiles: int | None = None,
        codes: LogOddsCodes | None = None,
        scratch: Scratch | None = None,
    ) -> None:
        if width < 2 or height < 2:
            raise ValueError("a grid needs at least 2 x 2 cells")
        if tile_cells < 2 or tile_cells & (tile_cells - 1):
            raise ValueError("tile_cells must be a power of two of at least 2")
        self.resolution_m = float(resolution_m)
        self.origin_x_m = float(origin_x_m)
        self.origin_y_m = float(origin_y_m)
        self.codes = codes or LogOddsCodes(log_odds_free, log_odds_occupied, limit)
        self.width = int(width)
        self.height = int(height)
        self.tile_cells = tile_cells
        self.tile_shift = tile_cells.bit_length() - 1
        self.stride = tile_cells + 1  # a slot's row length: the tile's cells and the apron
        self.slot_cells = self.stride * self.stride
        self.tiles_x = math.ceil(self.width / tile_cells)
        self.tiles_y = math.ceil(self.height / tile_cells)
        if capacity_tiles is None:
            capacity_tiles = self.tiles_x * self.tiles_y
        self.capacity_tiles = max(int(capacity_tiles), self.tiles_x * self.tiles_y)
        # Slot 0 is the unknown tile every unallocated table entry points to; never written.
        self.pool: Codes = np.zeros((self.capacity_tiles + 1) * self.slot_cells, dtype=np.uint16)
        self.table = np.zeros(self.tiles_y * self.tiles_x, dtype=np.intp)
        self.tiles_allocated = 0
        self._scratch = scratch or Scratch()  # marks of the cells a scan updated

    @property
    def log_odds_free(self) -> float:
        return self.codes.log_odds_free

    @property
    def log_odds_occupied(self) -> float:
        return self.codes.log_odds_occupied

    @property
    def limit(self) -> float:
        return self.codes.limit

    @property
    def nbytes(self) -> int:
        """Bytes of tile storage in use (allocated tiles, the table)."""
        return int((self.tiles_allocated + 1) * self.slot_cells * 2 + self.table.nbytes)

    @property
    def scratch_bytes(self) -> int:
        """Bytes of the work arrays of the ray update (shared with the map's other levels)."""
        return self._scratch.nbytes

    # ----- addressing ----------------------------------------------------------------------

    def world_to_cell(self, xy_m: FloatArray) -> IntArray:
        """(n, 2) world points (metres) to (n, 2) integer (ix, iy) cells (may lie outside)."""
        ix = np.floor((xy_m[:, 0] - self.origin_x_m) / self.resolution_m)
        iy = np.floor((xy_m[:, 1] - self.origin_y_m) / self.resolution_m)
        return np.stack([ix, iy], axis=1).astype(np.int64)

    def _addresses(self, rows: IntArray, cols: IntArray) -> IntArray:
        """Pool positions of cells (inside the grid) in their own tiles (slot 0 if none)."""
        sh, m = self.tile_shift, self.tile_cells - 1
        tile = (rows >> sh) * self.tiles_x
        tile += cols >> sh
        addr: IntArray = self.table.take(tile)
        addr += (rows & m) * self.stride
        addr += cols & m
        return addr

    def codes_at(self, ix: IntArray, iy: IntArray) -> Codes:
        """The codes of cells (ix, iy), which must lie inside the grid."""
        out: Codes = self.pool.take(self._addresses(iy, ix))
        return out

    def log_odds_at(self, ix: IntArray, iy: IntArray) -> npt.NDArray[np.float32]:
        """Log-odds of cells (ix, iy), which must lie inside the grid."""
        out: npt.NDArray[np.float32] = self.codes.values.take(self.codes_at(ix, iy))
        return out

    def _allocate(self, tiles: IntArray) -> None:
        """Give the tiles (table indices) slots, their aprons copied from their neighbours."""
        tiles = np.unique(tiles)
        n = tiles.shape[0]
        if self.tiles_allocated + n > self.capacity_tiles:
            raise ValueError("the map's tile storage is full")  # prevented by map_max_size_m
        slots = np.arange(self.tiles_allocated + 1, self.tiles_allocated + 1 + n)
        ss = self.slot_cells
        self.table[tiles] = slots * ss
        self.tiles_allocated += n
        t, s = self.tile_cells, self.stride
        view = self.pool.reshape(-1, s, s)
        table = self.table
        for tile, slot in zip(tiles.tolist(), slots.tolist(), strict=True):
            ty, tx = divmod(tile, self.tiles_x)
            right = tx + 1 < self.tiles_x
            up = ty + 1 < self.tiles_y
            if right and table[tile + 1]:
                view[slot, :t, t] = view[table[tile + 1] // ss, :t, 0]
            if up and table[tile + self.tiles_x]:
                view[slot, t, :t] = view[table[tile + self.tiles_x] // ss, 0, :t]
            if right and up and table[tile + self.tiles_x + 1]:
                view[slot, t, t] = view[table[tile + self.tiles_x + 1] // ss, 0, 0]

    def _write(
        self,
        flat: IntArray | None,
        codes: Codes | None = None,
        occupied: bool = False,
        rows_cols: tuple[IntArray, IntArray] | None = None,
    ) -> None:
        """Set cells (flat ``iy * width + ix``, inside the grid) to ``codes``, or (``codes``
        None) apply one free or occupied update to them; allocate their tiles and keep the
        aprons of the tiles left of and below them in step. ``rows_cols``: the cells' (iy, ix)
        if known (then ``flat`` may be None; they are overwritten). A cell listed twice must
        get the same code twice, as an update gives it: both read the same old code."""
        if rows_cols is None:
            assert flat is not None
            rows_cols = _rows_cols(flat, self.width)
        rows, cols = rows_cols
        if rows.shape[0] == 0:
            return
        sh, m, tw = self.tile_shift, self.tile_cells - 1, self.tiles_x
        tile = rows >> sh
        tile *= tw
        tile += cols >> sh
        rows &= m  # local row and column in the tile from here on
        cols &= m
        table = self.table
        slots = table.take(tile)
        if not slots.all():
            self._allocate(tile[slots == 0])
            slots = table.take(tile)
        t, s = self.tile_cells, self.stride
        addr = slots + rows * s  # the slots' dtype (intp), whatever the rows'
        addr += cols
        pool = self.pool
        if codes is None:
            codes = self.codes.after(pool.take(addr), occupied)
        pool[addr] = codes
        # Cells on a tile's left or bottom edge are also the apron of the tile beside it.
        left = np.flatnonzero(cols == 0)
        left = left[tile.take(left) % tw > 0]
        below = np.flatnonzero(rows == 0)
        below = below[tile.take(below) >= tw]
        if left.size == 0 and below.size == 0:
            return
        # On both edges of a tile with tiles left of and below it: in both lists.
        corner = left[(rows.take(left) == 0) & (tile.take(left) >= tw)]
        for idx, step, offset in (
            (left, 1, rows.take(left) * s + t if left.size else None),
            (below, tw, t * s + cols.take(below) if below.size else None),
            (corner, tw + 1, np.full(corner.size, t * s + t)),
        ):
            if idx.size == 0 or offset is None:
                continue
            beside = tile.take(idx) - step
            their = table.take(beside)
            if not their.all():
                self._allocate(beside[their == 0])
                their = table.take(beside)
            pool[their + offset] = codes.take(idx)

    # ----- updates -------------------------------------------------------------------------

    def update_scan(self, origin_xy_m: tuple[float, float], ends_xy_m: FloatArray) -> IntArray:
        """Integrate the beams from ``origin_xy_m`` to every end point (world metres).

        Returns the flat indices of the cells changed (a cell may be listed more than once),
        for the coarser levels and change tracking.
        """
        return self._flat(self.update_scan_in_box(origin_xy_m, ends_xy_m)[0])

    def _flat(self, pieces: Sequence[Cells]) -> IntArray:
        """Flat indices ``iy * width + ix`` of the cells of ``pieces``, in one array."""
        out: IntArray = np.concatenate(
            [rows.astype(np.int64) * self.width + cols for rows, cols in pieces]
        )
        return out

    def update_scan_in_box(
        self, origin_xy_m: tuple[float, float], ends_xy_m: FloatArray
    ) -> tuple[list[Cells], Box]:
        """:meth:`update_scan` with the changed cells in pieces (of at most about
        ``CHUNK_SAMPLES``: no scan-sized array), and a box that holds them all (for
        :meth:`pool_pieces`).

        The beams are traced and written in steps of about ``CHUNK_SAMPLES`` samples. A byte
        mark per cell of the scan's reach says which cells this scan updated: the occupied
        end cells are marked first, so no free sample updates them, and a free sample on a
        cell an earlier step updated is dropped. Samples of one step that share a cell read
        the same old code and write the same new one, so every cell is updated once.
        """
        start = self.world_to_cell(np.array([origin_xy_m], dtype=np.float64))[0]
        ends = self.world_to_cell(ends_xy_m)
        free_chunks, occ = trace_ray_chunks(
            (int(start[0]), int(start[1])), ends, self.width, self.height, CHUNK_SAMPLES
        )
        # The rays stay within the range of the scan's end points from the laser.
        reach = np.concatenate([ends, start[None, :]])
        lo = np.maximum(reach.min(axis=0), 0)
        hi = np.minimum(reach.max(axis=0), (self.width - 1, self.height - 1))
        box = (
            int(lo[1]),
            int(lo[0]),
            max(0, int(hi[1] - lo[1]) + 1),
            max(0, int(hi[0] - lo[0]) + 1),
        )
        r0, c0, bh, bw = box
        small = self._small_cells()
        rows_o, cols_o = _rows_cols(occ, self.width)
        changed: list[Cells] = [(rows_o.astype(small), cols_o.astype(small))]
        mark = self._scratch.marks(bh * bw)
        try:
            pos_o = (rows_o - r0) * bw + (cols_o - c0)
            mark[pos_o] = 1
            for piece in free_chunks:
                rows, cols = piece
                pos = rows - r0
                pos *= bw
                pos += cols
                pos -= c0
                fresh = mark.take(pos) == 0
                mark[pos] = 1
                if not fresh.all():
                    keep = np.flatnonzero(fresh)
                    rows, cols = rows.take(keep), cols.take(keep)
                changed.append((rows.astype(small), cols.astype(small)))  # copies: _write
                self._write(None, occupied=False, rows_cols=(rows, cols))
            self._write(None, occupied=True, rows_cols=(rows_o, cols_o))
        finally:
            mark[: bh * bw] = 0
        return changed, box

    def _small_cells(self) -> Any:
        """The dtype the changed cells' rows and columns are kept in between levels: int16
        while they fit (a 400 m map at 0.025 m has 16,000 cells a side), a quarter of two
        int64. They are widened again (to intp) before any arithmetic."""
        return np.int16 if max(self.width, self.height) < 1 << 15 else np.int32

    def _box(self, flat: IntArray) -> Box:
        """(row0, col0, rows, cols) of the bounding box of cells ``flat``."""
        lo, hi = int(flat.min()), int(flat.max())
        r0, r1 = lo // self.width, hi // self.width
        if r0 == r1:
            return r0, lo - r0 * self.width, 1, hi - lo + 1
        return r0, 0, r1 - r0 + 1, self.width

    def pool_from(
        self, finer: LogOddsGrid, fine_flat: IntArray, fine_box: Box | None = None
    ) -> IntArray:
        """Recompute the cells above the changed cells ``fine_flat`` of the level below.

        A cell holds the largest log-odds of its 2 × 2 finer cells if one of them is occupied
        (so a thin wall survives), else the smallest (free if any was seen free), the rule by
        which a loaded map's coarser levels are built. ``finer`` must have twice this grid's
        width and height, the same origin and the same codes; ``fine_box`` (if known) holds
        every cell of ``fine_flat``. Returns this grid's changed cells (a cell may be listed
        more than once).

        The cells are pooled in steps of ``CHUNK_SAMPLES`` changed cells, each parent once
        (the scratch's sample index per parent). The children are compared by the rank of
        their codes' values (:attr:`LogOddsCodes.rank`), which picks the same child as
        comparing the float32 values: a map's codes have distinct values.
        """
        if fine_flat.size == 0:
            self._check_finer(finer)
            return fine_flat
        box = fine_box if fine_box is not None else finer._box(fine_flat)
        return self._flat(self.pool_pieces(finer, [_rows_cols(fine_flat, finer.width)], box))

    def _check_finer(self, finer: LogOddsGrid) -> None:
        if finer.width != 2 * self.width or finer.height != 2 * self.height:
            raise ValueError("the finer grid must have twice the cells on each side")

    def pool_pieces(
        self, finer: LogOddsGrid, pieces: Sequence[Cells], fine_box: Box
    ) -> list[Cells]:
        """:meth:`pool_from` over the changed cells ``pieces`` (cells of ``finer``, all in
        ``fine_box``); returns this grid's changed cells in pieces of at most
        ``CHUNK_SAMPLES``."""
        self._check_finer(finer)
        r0, c0, bh, bw = parent_box(fine_box)
        rank, by_rank = finer.codes.rank, finer.codes.by_rank
        unknown = rank[0]  # code 0 is log-odds 0.0
        pool, stride = finer.pool, finer.stride
        small = self._small_cells()
        changed: list[Cells] = []
        seen = self._scratch.ids(bh * bw)
        steps: list[tuple[int, CellIndex, CellIndex]] = []  # (first cell's index, cells): views
        at = 0
        for rows, cols in pieces:
            steps += [
                (at + k, rows[k : k + CHUNK_SAMPLES], cols[k : k + CHUNK_SAMPLES])
                for k in range(0, rows.shape[0], CHUNK_SAMPLES)
            ]
            at += rows.shape[0]
        try:
            for at, rows, cols in steps:
                py = np.right_shift(rows, 1, dtype=np.intp)
                px = np.right_shift(cols, 1, dtype=np.intp)
                pos = py - r0
                pos *= bw
                pos += px
                pos -= c0
                # Keep a parent no earlier step pooled, once: the last of its repeats here.
                ids = np.arange(at, at + pos.shape[0], dtype=np.int32)
                fresh = seen.take(pos) < 0
                seen[pos] = ids
                fresh &= seen.take(pos) == ids
                keep = np.flatnonzero(fresh)
                py, px = py.take(keep), px.take(keep)
                changed.append((py.astype(small), px.astype(small)))  # copies: _write
                # A finer tile has an even side, so the 2 x 2 children lie in one slot.
                addr = finer._addresses(py << 1, px << 1)
                # Codes ordered by value: the largest and smallest child by rank, no floats.
                ra = rank.take(pool.take(addr))
                rb = rank.take(pool.take(addr + 1))
                addr += stride
                rc = rank.take(pool.take(addr))
                rd = rank.take(pool.take(addr + 1))
                high = np.maximum(ra, rb)
                np.maximum(high, rc, out=high)
                np.maximum(high, rd, out=high)
                low = np.minimum(ra, rb)
                np.minimum(low, rc, out=low)
                np.minimum(low, rd, out=low)
                codes = by_rank.take(np.where(high > unknown, high, low))
                self._write(None, codes, rows_cols=(py, px))
        finally:
            seen[: bh * bw] = -1
        return changed

    # ----- whole-grid access ---------------------------------------------------------------

    def dense_codes(self) -> Codes:
        """Every cell's code as one ``[iy, ix]`` array (a new array; unknown tiles are 0)."""
        return self._dense(None, np.dtype(np.uint16), 0)

    def _dense(
        self, table: npt.NDArray[Any] | None, dtype: np.dtype[Any], fill: int
    ) -> npt.NDArray[Any]:
        """Every cell's code, or ``table[code]`` when a table is given, as one ``[iy, ix]``
        array; cells of unallocated tiles are ``fill``. Only allocated tiles are looked up."""
        t = self.tile_cells
        th, tw = self.tiles_y, self.tiles_x
        out = np.full((th * t, tw * t), fill, dtype=dtype)
        filled = np.flatnonzero(self.table)
        if filled.size:
            slots = self.pool.reshape(-1, self.stride, self.stride)
            tiles = out.reshape(th, t, tw, t).transpose(0, 2, 1, 3)
            ty, tx = np.divmod(filled, tw)
            data = slots[self.table[filled] // self.slot_cells, :t, :t]
            tiles[ty, tx] = data if table is None else table.take(data)
        return out[: self.height, : self.width]

    @property
    def log_odds(self) -> npt.NDArray[np.float32]:
        """A dense copy of the log-odds, ``[iy, ix]`` (for tests and small maps)."""
        out: npt.NDArray[np.float32] = self.codes.values.take(self.dense_codes())
        return out

    @property
    def prob(self) -> npt.NDArray[np.float32]:
        """A dense copy of the occupancy probabilities, ``[iy, ix]`` (0.5 = unknown)."""
        out: npt.NDArray[np.float32] = self.codes.prob.take(self.dense_codes())
        return out

    def classes(self) -> npt.NDArray[np.int8]:
        """The cells as ROS occupancy values: occupied (> 0), free (< 0) or unknown (0)."""
        out: npt.NDArray[np.int8] = self._dense(self.codes.classes, np.dtype(np.int8), CELL_UNKNOWN)
        return out

    def set_classes(self, cells: npt.NDArray[np.int8], strength: float) -> None:
        """Overwrite the grid from ROS occupancy values, ± ``strength`` log-odds."""
        if cells.shape != (self.height, self.width):
            raise ValueError("cells must have the grid's shape")
        free_code, occ_code = self.codes.intern(np.array([-strength, strength], dtype=np.float32))
        # Every allocated cell is rewritten (unknown ones back to 0), then the known ones set.
        flat = np.flatnonzero(self.dense_codes() != 0)
        self._write(flat, np.zeros(flat.shape[0], dtype=np.uint16))
        for value, code in ((CELL_FREE, free_code), (CELL_OCCUPIED, occ_code)):
            flat = np.flatnonzero(cells.reshape(-1) == value)
            self._write(flat, np.full(flat.shape[0], code, dtype=np.uint16))

    def embed(self, offset_x: int, offset_y: int, width: int, height: int) -> None:
        """Grow to ``width`` × ``height`` cells, the old cells moving to (offset_x, offset_y).

        Offsets must be whole tiles: the tiles keep their slots, only the table is re-indexed.
        """
        if offset_x < 0 or offset_y < 0:
            raise ValueError("offsets must be non-negative")
        if offset_x + self.width > width or offset_y + self.height > height:
            raise ValueError("the new grid must contain the old one")
        t = self.tile_cells
        if offset_x % t or offset_y % t:
            raise ValueError(f"offsets must be whole tiles of {t} cells")
        if self.width % t or self.height % t:
            raise ValueError(f"only a grid of whole tiles of {t} cells can grow")
        tiles_x, tiles_y = math.ceil(width / t), math.ceil(height / t)
        if tiles_x * tiles_y > self.capacity_tiles:
            raise ValueError("the grown grid exceeds the tile storage reserved for it")
        table = np.zeros((tiles_y, tiles_x), dtype=np.intp)
        bx, by = offset_x // t, offset_y // t
        table[by : by + self.tiles_y, bx : bx + self.tiles_x] = self.table.reshape(
            self.tiles_y, self.tiles_x
        )
        self.table = table.reshape(-1)
        self.tiles_x, self.tiles_y = tiles_x, tiles_y
        self.width, self.height = int(width), int(height)
        self.origin_x_m -= offset_x * self.resolution_m
        self.origin_y_m -= offset_y * self.resolution_m
