"""The robot's map as a host rebuilds it from ``map`` messages and their binary tile frames.

Cells are ROS values (-1 unknown, 0 free, 100 occupied) indexed ``[iy, ix]``; cell [0, 0] has
its lower-left corner at the world point (origin_x_m, origin_y_m), metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from protocol.uplink import ErrorCode, MapMessage, UplinkError, decode_map_tile, tile_bounds

_BAD = ErrorCode.MALFORMED


@dataclass(frozen=True, slots=True)
class MapSnapshot:
    """A copy of the assembled map at one version."""

    cells: npt.NDArray[np.int8]
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    version: int


class MapAssembler:
    """Applies map messages and tile frames in arrival order.

    ``apply_message`` starts a version (a full map resets the grid to unknown); each
    ``apply_frame`` writes one tile of it. A frame that does not belong to the announced
    version, or a diff whose geometry does not match the grid, raises ``UplinkError``.
    """

    def __init__(self) -> None:
        self._meta: MapMessage | None = None
        self._cells: npt.NDArray[np.int8] | None = None
        self._expected: set[int] = set()

    @property
    def complete(self) -> bool:
        """A map is held and every tile of its latest version has arrived."""
        return self._cells is not None and not self._expected

    def apply_message(self, msg: MapMessage) -> None:
        if msg.full or self._cells is None or self._meta is None:
            if not msg.full:
                raise UplinkError(_BAD, "a map diff arrived before any full map")
            self._cells = np.full((msg.height, msg.width), -1, dtype=np.int8)
        elif (msg.width, msg.height, msg.tile_size_cells) != (
            self._meta.width,
            self._meta.height,
            self._meta.tile_size_cells,
        ):
            raise UplinkError(_BAD, "a map diff does not match the grid it updates")
        self._meta = msg
        self._expected = set(msg.tiles)

    def apply_frame(self, data: bytes) -> None:
        tile = decode_map_tile(data)
        meta = self._meta
        if meta is None or self._cells is None:
            raise UplinkError(_BAD, "a map tile arrived before its map message")
        if tile.version != meta.version or tile.index not in self._expected:
            raise UplinkError(
                _BAD, f"map tile {tile.index} of version {tile.version} was not announced"
            )
        bounds = tile_bounds(tile.index, meta.width, meta.height, meta.tile_size_cells)
        if bounds != (tile.ix0, tile.iy0, tile.width, tile.height):
            raise UplinkError(_BAD, f"map tile {tile.index} has the wrong bounds")
        self._cells[tile.iy0 : tile.iy0 + tile.height, tile.ix0 : tile.ix0 + tile.width] = (
            tile.cells
        )
        self._expected.discard(tile.index)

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
