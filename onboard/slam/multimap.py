"""The multi-resolution map: one log-odds grid per level, each coarser level doubling the cell size.

All levels share the world position of their lower-left corner, and the finest grid's size is a
multiple of the coarsest cell, so a coarse cell covers exactly 2^k fine cells on a side. The map
grows in steps as the robot explores (up to a configured size) and keeps, per block of 16 × 16
fine cells, the map version at which the block last changed, for the uplink's tile export.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, MapChanges, OccupancyView
from onboard.slam.grid import FloatArray, LogOddsCodes, LogOddsGrid, Scratch, parent_box
from onboard.slam.params import SlamParams

BLOCK_CELLS = 16
"""Side of the change-tracking block, fine cells; tile sizes must be multiples of it."""

STORAGE_TILE_CELLS = 64
"""Side of a storage tile of the finest level, cells (level k: 64 / 2^k, at least 2)."""


@dataclass(frozen=True, slots=True)
class MapTile:
    """A square piece of the finest map that changed, for the uplink.

    ``cells`` int8 ``[iy, ix]`` ROS values (-1 unknown, 0 free, 100 occupied), lower-left corner at
    world ``(origin_x_m, origin_y_m)`` metres; ``tile_ix``, ``tile_iy`` its index in the tiling of
    the current grid (tiles of ``tile_cells`` fine cells from the grid's lower-left corner);
    ``version`` the map version at which it last changed. Edge tiles may be smaller.
    """

    tile_ix: int
    tile_iy: int
    origin_x_m: float
    origin_y_m: float
    resolution_m: float
    cells: npt.NDArray[np.int8]
    version: int


@dataclass(frozen=True, slots=True)
class ChangedBlocks:
    """Which blocks of ``BLOCK_CELLS`` × ``BLOCK_CELLS`` finest cells changed between two map
    versions: block (bx, by) covers world ``[origin_x_m + bx·block_m, + block_m) ×
    [origin_y_m + by·block_m, + block_m)``. ``bx``, ``by`` index the changed blocks (each
    once); ``since_version`` and ``version`` the map versions compared."""

    bx: npt.NDArray[np.intp]
    by: npt.NDArray[np.intp]
    block_m: float
    origin_x_m: float
    origin_y_m: float
    since_version: int
    version: int


def _downsample_classes(cells: npt.NDArray[np.int8], factor: int) -> npt.NDArray[np.int8]:
    """Coarser ROS cells: occupied if any sub-cell is, else free if any is, else unknown."""
    h, w = cells.shape
    hh, ww = math.ceil(h / factor), math.ceil(w / factor)
    padded = np.full((hh * factor, ww * factor), CELL_UNKNOWN, dtype=np.int8)
    padded[:h, :w] = cells
    blocks = padded.reshape(hh, factor, ww, factor)
    occ = (blocks == CELL_OCCUPIED).any(axis=(1, 3))
    free = (blocks == CELL_FREE).any(axis=(1, 3))
    out = np.full((hh, ww), CELL_UNKNOWN, dtype=np.int8)
    out[free] = CELL_FREE
    out[occ] = CELL_OCCUPIED
    return out


class MultiLevelMap:
    """The SLAM's map: ``levels[0]`` is the finest grid."""

    def __init__(self, params: SlamParams, center_x_m: float, center_y_m: float) -> None:
        self.params = params
        self._align = self._alignment_cells(params.levels)
        res = params.map_resolution_m
        width = self._round_up(math.ceil(params.map_size_m[0] / res))
        height = self._round_up(math.ceil(params.map_size_m[1] / res))
        coarse = res * (1 << (params.levels - 1))
        ox = math.floor((center_x_m - width * res / 2.0) / coarse) * coarse
        oy = math.floor((center_y_m - height * res / 2.0) / coarse) * coarse
        codes = LogOddsCodes(params.log_odds_free, params.log_odds_occupied, params.log_odds_limit)
        # Tile storage is reserved for the largest map the SLAM may grow to (pages are only
        # mapped when a tile is written; see onboard.slam.grid).
        max_cells = max(width, height)
        if params.map_grows:
            max_cells = max(max_cells, math.floor(params.map_max_size_m / res + 1e-9))
        scratch = Scratch()  # one mark array for every level's update
        self.levels: list[LogOddsGrid] = []
        for k in range(params.levels):
            f = 1 << k
            tile = max(2, STORAGE_TILE_CELLS >> k)
            per_side = math.ceil(max_cells / f / tile)
            self.levels.append(
                LogOddsGrid(
                    res * f,
                    origin_x_m=ox,
                    origin_y_m=oy,
                    width=width // f,
                    height=height // f,
                    log_odds_free=params.log_odds_free,
                    log_odds_occupied=params.log_odds_occupied,
                    limit=params.log_odds_limit,
                    tile_cells=tile,
                    capacity_tiles=per_side * per_side,
                    codes=codes,
                    scratch=scratch,
                )
            )
        self.version = 0
        self.updates = 0
        self._source = object()  # names this map in its views' MapChanges
        self._block_version = np.zeros(
            (height // BLOCK_CELLS, width // BLOCK_CELLS), dtype=np.int64
        )

    @staticmethod
    def _alignment_cells(levels: int) -> int:
        return math.lcm(BLOCK_CELLS * 4, STORAGE_TILE_CELLS, 1 << (levels - 1))

    @property
    def nbytes(self) -> int:
        """Bytes the map's levels hold in tiles (see :attr:`LogOddsGrid.nbytes`)."""
        return sum(grid.nbytes for grid in self.levels) + int(self._block_version.nbytes)

    @property
    def scratch_bytes(self) -> int:
        """Bytes of the levels' shared work arrays (a box around one scan's reach)."""
        return self.fine.scratch_bytes

    def _round_up(self, cells: int) -> int:
        return max(self._align, math.ceil(cells / self._align) * self._align)

    @property
    def fine(self) -> LogOddsGrid:
        return self.levels[0]

    @property
    def is_empty(self) -> bool:
        """True until the first scan has been integrated (or a map loaded)."""
        return self.updates == 0

    def ensure_contains(self, xmin: float, ymin: float, xmax: float, ymax: float) -> bool:
        """Grow (if allowed) so the world box lies inside; False if it still does not fit."""
        g = self.fine
        res = g.resolution_m
        x0, y0 = g.origin_x_m, g.origin_y_m
        x1, y1 = x0 + g.width * res, y0 + g.height * res
        if xmin >= x0 and ymin >= y0 and xmax < x1 and ymax < y1:
            return True
        if not self.params.map_grows:
            return False
        step = self._round_up(math.ceil(self.params.map_growth_step_m / res))
        add_l = step * math.ceil((x0 - xmin) / (step * res)) if xmin < x0 else 0
        add_b = step * math.ceil((y0 - ymin) / (step * res)) if ymin < y0 else 0
        add_r = step * math.ceil((xmax - x1) / (step * res)) if xmax >= x1 else 0
        add_t = step * math.ceil((ymax - y1) / (step * res)) if ymax >= y1 else 0
        new_w = g.width + add_l + add_r
        new_h = g.height + add_b + add_t
        max_cells = self.params.map_max_size_m / res
        if new_w > max_cells or new_h > max_cells:
            return False
        for k, grid in enumerate(self.levels):
            f = 1 << k
            grid.embed(add_l // f, add_b // f, new_w // f, new_h // f)
        blocks = np.zeros((new_h // BLOCK_CELLS, new_w // BLOCK_CELLS), dtype=np.int64)
        bx, by = add_l // BLOCK_CELLS, add_b // BLOCK_CELLS
        old = self._block_version
        blocks[by : by + old.shape[0], bx : bx + old.shape[1]] = old
        self._block_version = blocks
        return True

    def contains_mask(self, xy_m: FloatArray) -> npt.NDArray[np.bool_]:
        """Which world points (n, 2) lie inside the finest grid."""
        g = self.fine
        u = (xy_m[:, 0] - g.origin_x_m) / g.resolution_m
        v = (xy_m[:, 1] - g.origin_y_m) / g.resolution_m
        return np.asarray((u >= 0) & (u < g.width) & (v >= 0) & (v < g.height))

    def integrate(self, origin_xy_m: tuple[float, float], ends_xy_m: FloatArray) -> None:
        """Ray-update the finest level with one scan's end points (world metres), then pool the
        changed cells up through the coarser levels (:meth:`LogOddsGrid.pool_from`)."""
        changed, box = self.fine.update_scan_in_box(origin_xy_m, ends_xy_m)
        # Blocks are marked from the coarsest level whose cells still fit in one block: every
        # changed fine cell has its changed parent there, and there are far fewer of them.
        block_level, block_changed = 0, changed
        for k, (finer, coarser) in enumerate(zip(self.levels, self.levels[1:], strict=False)):
            changed = coarser.pool_pieces(finer, changed, box)
            box = parent_box(box)
            if (1 << (k + 1)) <= BLOCK_CELLS:
                block_level, block_changed = k + 1, changed
        self.version += 1
        self.updates += 1
        per_block = BLOCK_CELLS >> block_level  # cells of that level per block side
        bw = self._block_version.shape[1]
        for rows, cols in block_changed:
            blocks = np.floor_divide(rows, per_block, dtype=np.intp)
            blocks *= bw
            blocks += np.floor_divide(cols, per_block, dtype=np.intp)
            self._block_version.reshape(-1)[blocks] = self.version

    def load_classes(self, view: OccupancyView, strength: float) -> None:
        """Replace the map by a loaded one (ROS cells), building the coarser levels from it."""
        g = self.fine
        if abs(view.resolution_m - g.resolution_m) > 1e-9 * g.resolution_m:
            raise ValueError(
                f"map resolution {view.resolution_m} m differs from the SLAM's {g.resolution_m} m"
            )
        res = g.resolution_m
        x1 = view.origin_x_m + view.shape[1] * res
        y1 = view.origin_y_m + view.shape[0] * res
        if not self.ensure_contains(view.origin_x_m, view.origin_y_m, x1 - 1e-9, y1 - 1e-9):
            raise ValueError("the loaded map does not fit in the SLAM's maximum map size")
        g = self.fine
        cells = np.full((g.height, g.width), CELL_UNKNOWN, dtype=np.int8)
        ix0 = round((view.origin_x_m - g.origin_x_m) / res)
        iy0 = round((view.origin_y_m - g.origin_y_m) / res)
        rows, cols = view.shape
        # Clip at the grid's edges (a sub-cell misalignment of the loaded origin is absorbed).
        sx0, sy0 = max(0, -ix0), max(0, -iy0)
        dx0, dy0 = max(0, ix0), max(0, iy0)
        n_x = min(cols - sx0, g.width - dx0)
        n_y = min(rows - sy0, g.height - dy0)
        cells[dy0 : dy0 + n_y, dx0 : dx0 + n_x] = view.cells[sy0 : sy0 + n_y, sx0 : sx0 + n_x]
        for k, grid in enumerate(self.levels):
            sub = cells if k == 0 else _downsample_classes(cells, 1 << k)
            grid.set_classes(sub[: grid.height, : grid.width], strength)
        self.version += 1
        self.updates += 1
        self._block_version[:] = self.version

    def view(self, resolution_m: float | None = None) -> OccupancyView:
        """The map as ROS cells at the finest resolution or an integer multiple of it."""
        g = self.fine
        res = g.resolution_m
        factor = 1
        if resolution_m is not None:
            factor = round(resolution_m / res)
            if factor < 1 or abs(factor * res - resolution_m) > 1e-6 * resolution_m:
                raise ValueError(
                    f"resolution_m must be a positive integer multiple of {res} m, "
                    f"got {resolution_m}"
                )
        level = factor.bit_length() - 1
        if factor == 1 << level and level < len(self.levels):
            # A pooled level's classes are the downsampled classes of the finest (its cells
            # take the largest log-odds of their children if one is occupied, else the
            # smallest), at a 4^level-th of the cost.
            cells = self.levels[level].classes()
        else:
            cells = _downsample_classes(g.classes(), factor)
        res = res * factor
        changes = None
        block = BLOCK_CELLS // factor
        if block * factor == BLOCK_CELLS and not (cells.shape[0] % block or cells.shape[1] % block):
            changes = MapChanges(self._block_version.copy(), block, self._source)
        return OccupancyView(
            cells=cells,
            resolution_m=res,
            origin_x_m=g.origin_x_m,
            origin_y_m=g.origin_y_m,
            version=self.version,
            changes=changes,
        )

    def changed_blocks(self, since_version: int) -> ChangedBlocks:
        """The blocks that changed after ``since_version`` (a pass over the block versions,
        a 256th of the cells)."""
        by, bx = np.nonzero(self._block_version > since_version)
        g = self.fine
        return ChangedBlocks(
            bx=bx,
            by=by,
            block_m=g.resolution_m * BLOCK_CELLS,
            origin_x_m=g.origin_x_m,
            origin_y_m=g.origin_y_m,
            since_version=since_version,
            version=self.version,
        )

    def changed_tiles(self, since_version: int, tile_cells: int = 64) -> list[MapTile]:
        """Tiles of the finest map that changed after ``since_version``."""
        if tile_cells <= 0 or tile_cells % BLOCK_CELLS:
            raise ValueError(f"tile_cells must be a positive multiple of {BLOCK_CELLS}")
        f = tile_cells // BLOCK_CELLS
        bv = self._block_version
        bh, bw = bv.shape
        th, tw = math.ceil(bh / f), math.ceil(bw / f)
        padded = np.zeros((th * f, tw * f), dtype=np.int64)
        padded[:bh, :bw] = bv
        tile_version = padded.reshape(th, f, tw, f).max(axis=(1, 3))
        g = self.fine
        out: list[MapTile] = []
        tys, txs = np.nonzero(tile_version > since_version)
        if tys.size == 0:
            return out
        classes = g.classes()
        res = g.resolution_m
        for ty, tx in zip(tys.tolist(), txs.tolist(), strict=True):
            y0, x0 = ty * tile_cells, tx * tile_cells
            out.append(
                MapTile(
                    tile_ix=tx,
                    tile_iy=ty,
                    origin_x_m=g.origin_x_m + x0 * res,
                    origin_y_m=g.origin_y_m + y0 * res,
                    resolution_m=res,
                    cells=classes[y0 : y0 + tile_cells, x0 : x0 + tile_cells].copy(),
                    version=int(tile_version[ty, tx]),
                )
            )
        return out
