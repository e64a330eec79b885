"""The map as the uplink sends it: tiles, which changed since a client's version, their frames.

The grid is cut into square tiles of ``tile_cells`` cells numbered row by row from the origin
(``protocol.uplink.tile_bounds``). Each map change bumps the version and records, per tile, the
version at which it last changed; a client that has version ``v`` gets the tiles changed after
``v``. A change of size, origin or resolution makes every client take a full map. Cells are ROS
values (-1 unknown, 0 free, 100 occupied), ``[iy, ix]``.

A change is found in two halves so that the costly one stays off the event loop:
:meth:`MapTiles.diff` compares a new map with the last one it was given (a pass over the cells;
the service runs it in its SLAM worker, beside the view it comes from) and answers a
:class:`MapChange`; :meth:`MapTiles.apply` takes that change in the event loop's thread, which
costs a pass over the tile versions only. Each half keeps its own state, so a diff in a worker
may run while the loop builds messages from the applied map. :meth:`MapTiles.update` does both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_UNKNOWN, OccupancyView
from protocol.uplink import MapMessage, MapTile, encode_map_tile, tile_bounds, tile_grid_shape

_Geometry = tuple[int, int, float, float, float]  # width, height, resolution_m, origin x, y


@dataclass(frozen=True, slots=True)
class MapChange:
    """What a new map changed, from :meth:`MapTiles.diff`: its cells (not to be written to
    afterwards), its geometry, and the tiles that changed (None: a new geometry, all of them)."""

    cells: npt.NDArray[np.int8]
    geometry: _Geometry
    changed: npt.NDArray[np.bool_] | None

    @property
    def empty(self) -> bool:
        return self.changed is not None and not bool(self.changed.any())


class MapTiles:
    """The latest map, cut into tiles with per-tile change versions."""

    def __init__(self, tile_cells: int) -> None:
        self._tile = tile_cells
        # The applied map (the event loop's side).
        self._cells: npt.NDArray[np.int8] | None = None
        self._geometry: _Geometry | None = None
        self._tile_version: npt.NDArray[np.int64] = np.zeros((0, 0), dtype=np.int64)
        self._geometry_version = 0
        self.version = 0
        """0 before the first map; increases by one at every change."""
        # The last map handed to diff (the worker's side).
        self._diffed: npt.NDArray[np.int8] | None = None
        self._diffed_geometry: _Geometry | None = None

    @property
    def available(self) -> bool:
        return self._cells is not None

    def update(self, view: OccupancyView) -> bool:
        """Take a new map snapshot; returns whether anything changed."""
        return self.apply(self.diff(view))

    def diff(self, view: OccupancyView) -> MapChange:
        """Compare ``view`` with the map the previous call was given (any thread, one at a
        time). Raises ValueError for a map the uplink cannot send."""
        cells = np.array(view.cells, dtype=np.int8)  # a copy: the caller's array may change
        rows, cols = cells.shape
        if rows == 0 or cols == 0 or rows > 65535 or cols > 65535:
            raise ValueError(f"map of {cols} x {rows} cells cannot be sent (1..65535 a side)")
        geometry = (cols, rows, view.resolution_m, view.origin_x_m, view.origin_y_m)
        old = self._diffed
        self._diffed, same = cells, old is not None and geometry == self._diffed_geometry
        self._diffed_geometry = geometry
        if old is None or not same:
            return MapChange(cells, geometry, None)
        tiles_x, tiles_y = tile_grid_shape(cols, rows, self._tile)
        return MapChange(cells, geometry, self._changed_tiles(old, cells, tiles_x, tiles_y))

    def apply(self, change: MapChange) -> bool:
        """Take a change from :meth:`diff` (in the thread that builds messages); returns
        whether anything changed."""
        if change.changed is None or self._cells is None or change.geometry != self._geometry:
            cols, rows = change.geometry[0], change.geometry[1]
            tiles_x, tiles_y = tile_grid_shape(cols, rows, self._tile)
            self.version += 1
            self._geometry = change.geometry
            self._geometry_version = self.version
            self._tile_version = np.full((tiles_y, tiles_x), self.version, dtype=np.int64)
            self._cells = change.cells
            return True
        if change.empty:
            return False
        self.version += 1
        self._tile_version[change.changed] = self.version
        self._cells = change.cells
        return True

    def _changed_tiles(
        self, old: npt.NDArray[np.int8], new: npt.NDArray[np.int8], tiles_x: int, tiles_y: int
    ) -> npt.NDArray[np.bool_]:
        diff = old != new
        padded = np.zeros((tiles_y * self._tile, tiles_x * self._tile), dtype=np.bool_)
        padded[: diff.shape[0], : diff.shape[1]] = diff
        blocks = padded.reshape(tiles_y, self._tile, tiles_x, self._tile)
        return np.asarray(blocks.any(axis=(1, 3)))

    def build(self, since_version: int | None, stamp_s: float) -> tuple[MapMessage, list[bytes]]:
        """The map message and its tile frames for a client holding ``since_version`` (None:
        nothing, send the full map). A full map leaves out tiles that are entirely unknown."""
        if self._cells is None or self._geometry is None:
            raise ValueError("no map yet")
        width, height, resolution_m, origin_x_m, origin_y_m = self._geometry
        full = since_version is None or since_version < self._geometry_version
        flat_versions = self._tile_version.ravel()
        frames: list[bytes] = []
        indices: list[int] = []
        for index in range(flat_versions.shape[0]):
            if not full and flat_versions[index] <= (since_version or 0):
                continue
            ix0, iy0, w, h = tile_bounds(index, width, height, self._tile)
            cells = self._cells[iy0 : iy0 + h, ix0 : ix0 + w]
            if full and bool(np.all(cells == CELL_UNKNOWN)):
                continue
            indices.append(index)
            frames.append(encode_map_tile(MapTile(self.version, index, ix0, iy0, cells)))
        message = MapMessage(
            stamp_s=max(0.0, stamp_s),
            version=self.version,
            resolution_m=resolution_m,
            origin_x_m=origin_x_m,
            origin_y_m=origin_y_m,
            width=width,
            height=height,
            tile_size_cells=self._tile,
            full=full,
            tiles=indices,
        )
        return message, frames
