"""The map as the uplink sends it: tiles on a lattice fixed in the world, and their frames.

Tiles of ``tile_cells`` square sit on a lattice anchored at the first map's origin (the *tile
origin*; ``protocol.uplink.MapMessage``), so a tile's frame does not depend on the map's extent:
when the map grows, the tiles it had keep their frames and the new area comes as new tiles. A
map whose origin is not a whole number of cells from the tile origin, or of another resolution,
starts a new lattice, and every client takes a full map. Cells are ROS values (-1 unknown, 0
free, 100 occupied), ``[iy, ix]``.

A change is found in two halves so that the costly one stays off the event loop:
:meth:`MapTiles.diff` (the service runs it in its SLAM worker, beside the view it comes from)
takes the SLAM's changed blocks since the map it last saw (``onboard.slam.ChangedBlocks``), cuts
the tiles they touch out of the new map, keeps those whose cells differ from the frame last made
for them, and encodes their frames; so its cost follows what the scan touched, not the map's
size. :meth:`MapTiles.apply` takes that :class:`MapChange` in the event loop's thread: a dict
update per changed tile. A client's map (:meth:`MapTiles.build`) is the stored frames of the
tiles changed after the version it holds, or, at connect, every known tile: no cell is looked
at or encoded in the loop's thread. Each half keeps its own state, so a diff in a worker may run
while the loop builds messages from the applied map. :meth:`MapTiles.update` does both.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_UNKNOWN, OccupancyView
from onboard.slam import ChangedBlocks
from protocol.uplink import (
    MAP_FRAME_HEADER,
    MapMessage,
    MapTile,
    encode_map_tile,
    tile_span,
)

_Geometry = tuple[int, int, float, float, float]  # width, height, resolution_m, origin x, y
_Key = tuple[int, int]  # (tx, ty) on the lattice
_EPS_CELLS = 1e-6
_HEADER = MAP_FRAME_HEADER.size


@dataclass(frozen=True, slots=True)
class _Lattice:
    resolution_m: float
    origin_x_m: float
    origin_y_m: float

    def offset_cells(self, view: OccupancyView) -> tuple[int, int] | None:
        """The view's cell [0, 0] on the lattice, or None if it is not on it."""
        if abs(view.resolution_m - self.resolution_m) > 1e-9 * self.resolution_m:
            return None
        out = []
        for origin, anchor in (
            (view.origin_x_m, self.origin_x_m),
            (view.origin_y_m, self.origin_y_m),
        ):
            cells = (origin - anchor) / self.resolution_m
            if abs(cells - round(cells)) > 1e-3:
                return None
            out.append(round(cells))
        return out[0], out[1]


@dataclass(frozen=True, slots=True)
class _Frame:
    version: int
    data: bytes
    known: bool  # not every cell unknown


@dataclass(frozen=True, slots=True)
class MapChange:
    """What a new map changed, from :meth:`MapTiles.diff`: the version it makes, the map's
    geometry and tile origin, the frames of the tiles that changed, and whether it starts a
    new lattice (every client then takes a full map)."""

    version: int
    geometry: _Geometry
    lattice: _Lattice
    new_lattice: bool
    frames: dict[_Key, _Frame]

    @property
    def empty(self) -> bool:
        return self.version == 0


class MapTiles:
    """The latest map as tile frames, each with the version at which it last changed."""

    def __init__(self, tile_cells: int) -> None:
        self._tile = tile_cells
        # The applied map (the event loop's side): frames in the order of their versions.
        self._frames: dict[_Key, _Frame] = {}
        self._geometry: _Geometry | None = None
        self._lattice: _Lattice | None = None
        self._lattice_version = 0
        self.version = 0
        """0 before the first map; increases by one at every change."""
        # The worker's side: the frames last made, the map they came from.
        self._made: dict[_Key, _Frame] = {}
        self._made_version = 0
        self._made_geometry: _Geometry | None = None
        self._made_lattice: _Lattice | None = None
        self._made_from: int | None = None  # the SLAM map version of the last view diffed

    @property
    def available(self) -> bool:
        return self._geometry is not None

    def update(self, view: OccupancyView) -> bool:
        """Take a new map snapshot; returns whether anything changed."""
        return self.apply(self.diff(view))

    def diff(
        self,
        view: OccupancyView,
        changed_blocks: Callable[[int], ChangedBlocks] | None = None,
    ) -> MapChange:
        """The change from the map the previous call was given to ``view`` (any thread, one
        call at a time). ``changed_blocks(since_version)`` answers the SLAM's blocks changed
        after a map version (``HectorSlam.changed_blocks``): only the tiles they touch are
        looked at. Without it every tile of the view is. Raises ValueError for a map the
        uplink cannot send."""
        cells = view.cells
        rows, cols = cells.shape
        if rows == 0 or cols == 0 or rows > 65535 or cols > 65535:
            raise ValueError(f"map of {cols} x {rows} cells cannot be sent (1..65535 a side)")
        geometry = (cols, rows, view.resolution_m, view.origin_x_m, view.origin_y_m)
        lattice = self._made_lattice
        offset = lattice.offset_cells(view) if lattice is not None else None
        new_lattice = lattice is None or offset is None
        blocks = None
        if lattice is None or offset is None:
            lattice = _Lattice(view.resolution_m, view.origin_x_m, view.origin_y_m)
            offset = (0, 0)
            self._made = {}
        elif changed_blocks is not None and self._made_from is not None:
            blocks = changed_blocks(self._made_from)
            if blocks.version != view.version:
                blocks = None  # not the map the view shows: look at every tile
        version = self._made_version + 1
        keys = self._touched(offset, cols, rows, lattice, blocks)
        frames = self._changed_frames(cells, offset, keys, version)
        self._made_from = view.version
        if not frames and not new_lattice and geometry == self._made_geometry:
            return MapChange(0, geometry, lattice, False, {})
        self._made.update(frames)
        self._made_version = version
        self._made_geometry = geometry
        self._made_lattice = lattice
        return MapChange(version, geometry, lattice, new_lattice, frames)

    def _changed_frames(
        self, cells: npt.NDArray[np.int8], offset: tuple[int, int], keys: list[_Key], version: int
    ) -> dict[_Key, _Frame]:
        """The frames, at ``version``, of the tiles ``keys`` whose cells differ from their last
        frame (a tile never sent counts as unknown)."""
        frames: dict[_Key, _Frame] = {}
        for key in keys:
            payload, known = self._cut(cells, offset, key)
            old = self._made.get(key)
            if old is None and not known:
                continue
            if old is not None and memoryview(old.data)[_HEADER:] == payload:
                continue
            tile = MapTile(version, key[0], key[1], _cells(payload, self._tile))
            frames[key] = _Frame(version, encode_map_tile(tile), known)
        return frames

    def _touched(
        self,
        offset: tuple[int, int],
        cols: int,
        rows: int,
        lattice: _Lattice,
        blocks: ChangedBlocks | None,
    ) -> list[_Key]:
        """The tiles to look at: those the changed blocks overlap (all of the grid's without
        blocks), inside the grid."""
        t = self._tile
        tx0, ty0, tx1, ty1 = tile_span(offset[0], offset[1], cols, rows, t)
        if blocks is None:
            return [(tx, ty) for ty in range(ty0, ty1) for tx in range(tx0, tx1)]
        if blocks.bx.size == 0:
            return []
        res = lattice.resolution_m
        ranges = []
        for b, origin, anchor in (
            (blocks.bx, blocks.origin_x_m, lattice.origin_x_m),
            (blocks.by, blocks.origin_y_m, lattice.origin_y_m),
        ):
            start = (origin - anchor + b * blocks.block_m) / res  # lattice cells
            end = start + blocks.block_m / res
            first = np.floor(start + _EPS_CELLS).astype(np.int64) // t
            last = (np.ceil(end - _EPS_CELLS).astype(np.int64) - 1) // t
            ranges.append((first, last))
        (fx, lx), (fy, ly) = ranges
        span_x = int((lx - fx).max()) + 1
        span_y = int((ly - fy).max()) + 1
        keys: set[_Key] = set()
        for dy in range(span_y):
            for dx in range(span_x):
                keep = (fx + dx <= lx) & (fy + dy <= ly)
                tx, ty = fx[keep] + dx, fy[keep] + dy
                inside = (tx >= tx0) & (tx < tx1) & (ty >= ty0) & (ty < ty1)
                width = tx1 - tx0
                packed = np.unique((ty[inside] - ty0) * width + (tx[inside] - tx0))
                keys.update((int(p % width) + tx0, int(p // width) + ty0) for p in packed.tolist())
        return sorted(keys, key=lambda k: (k[1], k[0]))

    def _cut(
        self, cells: npt.NDArray[np.int8], offset: tuple[int, int], key: _Key
    ) -> tuple[bytes, bool]:
        """Tile ``key``'s T x T cells (unknown outside the grid) as bytes, and whether any is
        known."""
        t = self._tile
        ix0 = key[0] * t - offset[0]
        iy0 = key[1] * t - offset[1]
        rows, cols = cells.shape
        x0, y0 = max(0, ix0), max(0, iy0)
        x1, y1 = min(cols, ix0 + t), min(rows, iy0 + t)
        part = cells[y0:y1, x0:x1]
        if part.shape == (t, t):
            block = np.ascontiguousarray(part, dtype=np.int8)
        else:
            block = np.full((t, t), CELL_UNKNOWN, dtype=np.int8)
            block[y0 - iy0 : y1 - iy0, x0 - ix0 : x1 - ix0] = part
        known = bool((block != CELL_UNKNOWN).any())
        return block.tobytes(), known

    def apply(self, change: MapChange) -> bool:
        """Take a change from :meth:`diff` (in the thread that builds messages); returns
        whether anything changed."""
        if change.empty:
            return False
        if change.new_lattice or self._lattice is None:
            self._frames = dict(change.frames)
            self._lattice = change.lattice
            self._lattice_version = change.version
        else:
            frames = self._frames
            for key, frame in change.frames.items():
                frames.pop(key, None)  # re-inserted last: the dict stays in version order
                frames[key] = frame
        self._geometry = change.geometry
        self.version = change.version
        return True

    def build(self, since_version: int | None, stamp_s: float) -> tuple[MapMessage, list[bytes]]:
        """The map message and its tile frames for a client holding ``since_version`` (None:
        nothing, send the full map). A full map leaves out tiles that are entirely unknown."""
        if self._geometry is None or self._lattice is None:
            raise ValueError("no map yet")
        width, height, resolution_m, origin_x_m, origin_y_m = self._geometry
        full = since_version is None or since_version < self._lattice_version
        chosen: list[tuple[_Key, _Frame]] = []
        if full:
            chosen = [(k, f) for k, f in self._frames.items() if f.known]
        else:
            for key, frame in reversed(self._frames.items()):
                if frame.version <= (since_version or 0):
                    break
                chosen.append((key, frame))
            chosen.reverse()
        message = MapMessage(
            stamp_s=max(0.0, stamp_s),
            version=self.version,
            resolution_m=resolution_m,
            origin_x_m=origin_x_m,
            origin_y_m=origin_y_m,
            width=width,
            height=height,
            tile_size_cells=self._tile,
            tile_origin_x_m=self._lattice.origin_x_m,
            tile_origin_y_m=self._lattice.origin_y_m,
            full=full,
            tiles=[k for k, _ in chosen],
        )
        return message, [f.data for _, f in chosen]

    @property
    def frame_bytes(self) -> int:
        """Bytes of the stored frames (the loop's side)."""
        return sum(len(f.data) for f in self._frames.values())


def _cells(payload: bytes, tile: int) -> npt.NDArray[np.int8]:
    return np.frombuffer(payload, dtype=np.int8).reshape(tile, tile)
