"""The robot's map as a host rebuilds it from ``map`` messages and their binary tile frames.

Cells are ROS values (-1 unknown, 0 free, 100 occupied) indexed ``[iy, ix]``; cell [0, 0] has
its lower-left corner at the world point (origin_x_m, origin_y_m), metres. Tiles sit on a
lattice fixed in the world (docs/protocol-uplink.md §6): a diff whose grid is larger than the
one held grows it (the cells held keep their world position), then its tiles are applied.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.uplink import ErrorCode, MapMessage, UplinkError, decode_map_tile, grid_offset_cells

_BAD = ErrorCode.MALFORMED


@dataclass(frozen=True, slots=True)
class MapSnapshot:
    """A copy of the assembled map at one version."""

    cells: npt.NDArray[np.int8]
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    version: int


def _lattice(msg: MapMessage) -> tuple[float, int, float, float]:
    return (msg.resolution_m, msg.tile_size_cells, msg.tile_origin_x_m, msg.tile_origin_y_m)


class MapAssembler:
    """Applies map messages and tile frames in arrival order.

    ``apply_message`` starts a version (a full map resets the grid to unknown, a diff grows it
    to the message's extent); each ``apply_frame`` writes one tile of it. A frame that does not
    belong to the announced version, or a diff whose lattice does not match the grid or which
    would shrink it, raises ``UplinkError`` and leaves the map as it was.
    """

    def __init__(self) -> None:
        self._meta: MapMessage | None = None
        self._cells: npt.NDArray[np.int8] | None = None
        self._offset = (0, 0)  # the grid's cell [0, 0] on the tile lattice
        self._expected: set[tuple[int, int]] = set()

    @property
    def complete(self) -> bool:
        """A map is held and every tile of its latest version has arrived."""
        return self._cells is not None and not self._expected

    def apply_message(self, msg: MapMessage) -> None:
        offset = grid_offset_cells(msg)  # validated with the message: cannot fail here
        meta, cells = self._meta, self._cells
        if msg.full or cells is None or meta is None:
            if not msg.full:
                raise UplinkError(_BAD, "a map diff arrived before any full map")
            cells = np.full((msg.height, msg.width), -1, dtype=np.int8)
        else:
            if _lattice(msg) != _lattice(meta):
                raise UplinkError(_BAD, "a map diff does not match the tiles of its grid")
            cells = self._grown(cells, offset, msg.width, msg.height)
        self._cells = cells
        self._meta = msg
        self._offset = offset
        self._expected = set(msg.tiles)

    def _grown(
        self, cells: npt.NDArray[np.int8], offset: tuple[int, int], width: int, height: int
    ) -> npt.NDArray[np.int8]:
        """The grid held, placed in a grid of ``width`` × ``height`` at lattice ``offset``."""
        dx, dy = self._offset[0] - offset[0], self._offset[1] - offset[1]
        rows, cols = cells.shape
        if dx < 0 or dy < 0 or dx + cols > width or dy + rows > height:
            raise UplinkError(_BAD, "a map diff would shrink the grid it updates")
        if (dx, dy, cols, rows) == (0, 0, width, height):
            return cells
        out = np.full((height, width), -1, dtype=np.int8)
        out[dy : dy + rows, dx : dx + cols] = cells
        return out

    def apply_frame(self, data: bytes) -> None:
        tile = decode_map_tile(data)
        meta, cells = self._meta, self._cells
        if meta is None or cells is None:
            raise UplinkError(_BAD, "a map tile arrived before its map message")
        key = (tile.tx, tile.ty)
        if tile.version > meta.version or key not in self._expected:
            raise UplinkError(
                _BAD, f"map tile {list(key)} of version {tile.version} was not announced"
            )
        t = meta.tile_size_cells
        if tile.size != t:
            raise UplinkError(_BAD, f"map tile {list(key)} is {tile.size} cells, not {t}")
        ix0, iy0 = tile.tx * t - self._offset[0], tile.ty * t - self._offset[1]
        rows, cols = cells.shape
        x0, y0 = max(0, ix0), max(0, iy0)
        x1, y1 = min(cols, ix0 + t), min(rows, iy0 + t)
        cells[y0:y1, x0:x1] = tile.cells[y0 - iy0 : y1 - iy0, x0 - ix0 : x1 - ix0]
        self._expected.discard(key)

    def snapshot(self) -> MapSnapshot | None:
        """A copy of the map (None before the first full map)."""
        if self._cells is None or self._meta is None:
            return None
        return MapSnapshot(
            cells=self._cells.copy(),
            resolution_m=self._meta.resolution_m,
            origin_x_m=self._meta.origin_x_m,
            origin_y_m=self._meta.origin_y_m,
            version=self._meta.version,
        )
