"""The obstacle distance field of a costmap window, updated where the obstacles changed.

The field holds, for every cell of the window, the Euclidean distance (cells, centre to
centre) to the nearest obstacle cell of the window, exactly as
``scipy.ndimage.distance_transform_edt`` gives it (the square root of an integer squared
distance, in float64); ``inf`` everywhere when the window holds no obstacle.

Update (:meth:`DistanceField.updated`), given the cells that became obstacles (added) and the
cells that stopped being obstacles (removed), without a transform over the window:

- a removed cell ``r`` can only have been the nearest obstacle of the cells ``c`` with
  ``d(c) == |c - r|``; each of them gets its new distance from the nearest obstacle of the new
  map (a k-d tree over the obstacles within ``d(c) + |r - o|`` of it, where ``o`` is the
  obstacle nearest to ``r``: by the triangle inequality the new nearest lies within that);
- every other cell kept a nearest obstacle, so its distance becomes ``min(d(c), |c - a|)``
  over the added cells ``a``.

Only cells with ``|c - p| <= d(c)`` for a changed cell ``p`` can change at all, so the work is
bounded by the tiles whose largest distance reaches ``p`` (``tile_max``). The result equals a
full transform cell for cell (the property test in tests/onboard/planning/test_distance.py).

Storage: a base array that is never written after it is made, plus tiles of ``TILE_CELLS``
cells on a side that replace parts of it, copied on write. Successive fields share the base and
every tile that did not change, so an update costs the tiles it rewrites and a field stays
valid for whoever still holds it (the planner may plan on the previous map version in another
thread while the map worker updates).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy import ndimage
from scipy.spatial import cKDTree

TILE_CELLS = 32

Box = tuple[int, int, int, int]  # (iy0, iy1, ix0, ix1), half-open
FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.intp]


def _distances(dy: npt.NDArray[np.int64], dx: npt.NDArray[np.int64]) -> FloatArray:
    """sqrt(dy² + dx²) in float64, rounded as the EDT rounds it."""
    return np.asarray(np.sqrt(dy.astype(np.float64) ** 2 + dx.astype(np.float64) ** 2))


class DistanceField:
    """Obstacle distances (cells) of a ``height`` × ``width`` window, indexed ``[iy, ix]``."""

    def __init__(self, base: FloatArray) -> None:
        self._base = base
        self.height, self.width = (int(n) for n in base.shape)
        self._th = math.ceil(self.height / TILE_CELLS)
        self._tw = math.ceil(self.width / TILE_CELLS)
        self._tiles: dict[int, FloatArray] = {}
        padded = np.full((self._th * TILE_CELLS, self._tw * TILE_CELLS), -np.inf)
        padded[: self.height, : self.width] = base
        self._tile_max: FloatArray = padded.reshape(self._th, TILE_CELLS, self._tw, TILE_CELLS).max(
            axis=(1, 3)
        )

    @classmethod
    def of(cls, obstacle: npt.NDArray[np.bool_]) -> DistanceField:
        """The field of an obstacle mask, by a full transform."""
        if np.any(obstacle):
            dist = np.asarray(ndimage.distance_transform_edt(~obstacle), dtype=np.float64)
        else:
            dist = np.full(obstacle.shape, np.inf)
        return cls(dist)

    @property
    def empty(self) -> bool:
        """True when the window holds no obstacle (every distance is inf)."""
        return bool(np.isinf(self._tile_max).all())

    # ------------------------------------------------------------------- reads
    def at(self, iy: int, ix: int) -> float:
        tile = self._tiles.get((iy // TILE_CELLS) * self._tw + ix // TILE_CELLS)
        if tile is None:
            return float(self._base[iy, ix])
        return float(tile[iy % TILE_CELLS, ix % TILE_CELLS])

    def read(self, box: Box) -> FloatArray:
        """A copy of the distances in ``box``."""
        y0, y1, x0, x1 = box
        out = self._base[y0:y1, x0:x1].copy()
        if self._tiles:
            for ty in range(y0 // TILE_CELLS, (y1 - 1) // TILE_CELLS + 1):
                for tx in range(x0 // TILE_CELLS, (x1 - 1) // TILE_CELLS + 1):
                    tile = self._tiles.get(ty * self._tw + tx)
                    if tile is not None:
                        self._paste(out, box, ty, tx, tile)
        return out

    def full(self) -> FloatArray:
        """The whole field (the base array itself while no tile replaces part of it: never
        write into it)."""
        if not self._tiles:
            return self._base
        out = self._base.copy()
        box = (0, self.height, 0, self.width)
        for key, tile in self._tiles.items():
            self._paste(out, box, key // self._tw, key % self._tw, tile)
        return out

    @staticmethod
    def _paste(out: FloatArray, box: Box, ty: int, tx: int, tile: FloatArray) -> None:
        y0, y1, x0, x1 = box
        ty0, tx0 = ty * TILE_CELLS, tx * TILE_CELLS
        a0, a1 = max(y0, ty0), min(y1, ty0 + tile.shape[0])
        b0, b1 = max(x0, tx0), min(x1, tx0 + tile.shape[1])
        if a0 < a1 and b0 < b1:
            piece = tile[a0 - ty0 : a1 - ty0, b0 - tx0 : b1 - tx0]
            out[a0 - y0 : a1 - y0, b0 - x0 : b1 - x0] = piece

    def reach(self, iy: int, ix: int) -> Box:
        """The box of the tiles holding a cell ``c`` with ``d(c) >= |c - (iy, ix)|``: every
        cell whose distance a change at that cell can alter."""
        lo_y = np.arange(self._th) * TILE_CELLS
        lo_x = np.arange(self._tw) * TILE_CELLS
        hi_y = np.minimum(lo_y + TILE_CELLS, self.height) - 1
        hi_x = np.minimum(lo_x + TILE_CELLS, self.width) - 1
        dy = np.maximum(0, np.maximum(lo_y - iy, iy - hi_y))
        dx = np.maximum(0, np.maximum(lo_x - ix, ix - hi_x))
        near = self._tile_max >= np.sqrt(dy[:, None] ** 2 + dx[None, :] ** 2)
        rows = np.flatnonzero(near.any(axis=1))
        cols = np.flatnonzero(near.any(axis=0))
        if rows.size == 0:
            return iy, iy + 1, ix, ix + 1
        return (
            int(rows[0]) * TILE_CELLS,
            min(self.height, (int(rows[-1]) + 1) * TILE_CELLS),
            int(cols[0]) * TILE_CELLS,
            min(self.width, (int(cols[-1]) + 1) * TILE_CELLS),
        )

    # ------------------------------------------------------------------ update
    def updated(
        self,
        obstacle: npt.NDArray[np.bool_],
        added: IntArray,
        removed: IntArray,
        *,
        nonempty: bool | None = None,
    ) -> tuple[DistanceField, list[Box]] | None:
        """The field of the new obstacle mask ``obstacle`` (the window's shape), which differs
        from this field's by the cells ``added`` (now obstacles) and ``removed`` (no longer),
        each an (n, 2) array of ``(iy, ix)``; and the boxes holding every cell whose distance
        changed. None when an update cannot be made (no obstacle before or after): build the
        field with :meth:`of` then. ``nonempty`` says whether ``obstacle`` holds one, if known."""
        if added.shape[0] == 0 and removed.shape[0] == 0:
            return self, []
        if self.empty or not (obstacle.any() if nonempty is None else nonempty):
            return None
        out = object.__new__(DistanceField)
        out._base = self._base
        out.height, out.width, out._th, out._tw = self.height, self.width, self._th, self._tw
        out._tiles = dict(self._tiles)
        out._tile_max = self._tile_max.copy()
        written: set[int] = set()
        boxes: list[Box] = []
        for ry, rx in removed.tolist():
            box = self.reach(ry, rx)
            y0, y1, x0, x1 = box
            old = self.read(box)
            yy, xx = np.ogrid[y0:y1, x0:x1]
            had = _distances(yy - ry, xx - rx) == old
            ky, kx = np.nonzero(had)
            ky += y0
            kx += x0
            new = self._nearest(obstacle, ky, kx, ry, rx, float(old[had].max()))
            before = old[had]
            moved = new != before
            if moved.any():
                out._scatter(written, ky[moved], kx[moved], new[moved])
                boxes.append(_bbox(ky[moved], kx[moved]))
        for ay, ax in added.tolist():
            box = self.reach(ay, ax)
            y0, y1, x0, x1 = box
            cur = out.read(box)
            yy, xx = np.ogrid[y0:y1, x0:x1]
            dist = _distances(yy - ay, xx - ax)
            closer = dist < cur
            if closer.any():
                cy, cx = np.nonzero(closer)
                out._scatter(written, cy + y0, cx + x0, dist[closer])
                boxes.append(_bbox(cy + y0, cx + x0))
        for key in written:
            out._tile_max[key // out._tw, key % out._tw] = out._tiles[key].max()
        return out, boxes

    def _nearest(
        self,
        obstacle: npt.NDArray[np.bool_],
        ky: IntArray,
        kx: IntArray,
        ry: int,
        rx: int,
        farthest: float,
    ) -> FloatArray:
        """Exact distances from the cells (ky, kx), whose nearest obstacle was the removed
        cell (ry, rx) at most ``farthest`` away, to the nearest obstacle of ``obstacle``."""
        h, w = obstacle.shape
        gap = self._gap(obstacle, ry, rx)
        r = math.ceil(farthest + gap) + 1
        y0, y1 = max(0, int(ky.min()) - r), min(h, int(ky.max()) + r + 1)
        x0, x1 = max(0, int(kx.min()) - r), min(w, int(kx.max()) + r + 1)
        oy, ox = np.nonzero(obstacle[y0:y1, x0:x1])
        oy += y0
        ox += x0
        tree = cKDTree(np.stack([oy, ox], axis=1))
        _, idx = tree.query(np.stack([ky, kx], axis=1))
        idx = np.asarray(idx, dtype=np.intp)
        return _distances(ky - oy[idx], kx - ox[idx])

    @staticmethod
    def _gap(obstacle: npt.NDArray[np.bool_], iy: int, ix: int) -> float:
        """Distance from a cell to the nearest obstacle of ``obstacle`` (which holds one)."""
        h, w = obstacle.shape
        r = 4
        while True:
            y0, y1 = max(0, iy - r), min(h, iy + r + 1)
            x0, x1 = max(0, ix - r), min(w, ix + r + 1)
            whole = y0 == 0 and x0 == 0 and y1 == h and x1 == w
            oy, ox = np.nonzero(obstacle[y0:y1, x0:x1])
            if oy.size:
                near = float(_distances(oy + y0 - iy, ox + x0 - ix).min())
                if near <= r or whole:
                    return near  # nothing outside the box is nearer than r
            elif whole:
                return math.inf
            r *= 4

    def _scatter(self, written: set[int], iy: IntArray, ix: IntArray, values: FloatArray) -> None:
        """Write values into this (new, not yet shared) field's tiles, copying each tile the
        first time."""
        keys = (iy // TILE_CELLS) * self._tw + ix // TILE_CELLS
        for key in np.unique(keys).tolist():
            tile = self._tiles.get(key) if key in written else None
            if tile is None:
                ty, tx = key // self._tw, key % self._tw
                box = (
                    ty * TILE_CELLS,
                    min(self.height, (ty + 1) * TILE_CELLS),
                    tx * TILE_CELLS,
                    min(self.width, (tx + 1) * TILE_CELLS),
                )
                tile = self.read(box)
                self._tiles[key] = tile
                written.add(key)
            sel = keys == key
            tile[iy[sel] % TILE_CELLS, ix[sel] % TILE_CELLS] = values[sel]


def _bbox(iy: IntArray, ix: IntArray) -> Box:
    return int(iy.min()), int(iy.max()) + 1, int(ix.min()), int(ix.max()) + 1
