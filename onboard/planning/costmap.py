"""The planner's costmap: which cells the body's centre line may cross.

Built from an ``OccupancyView`` (DESIGN §6 "Planning": inflate by the body half-width plus a
margin). Obstacles are the occupied cells, plus the unknown cells when ``unknown_is_free`` is
off. A cell is blocked when its centre is closer than the inflation radius to an obstacle
cell's centre (Euclidean distance transform, ``scipy.ndimage.distance_transform_edt``); on a
0.05 m grid that leaves any point of a free cell at least ``inflation - 0.06 m`` from the
obstacle's edge.

Window: a SLAM map is mostly unknown space (the default map is 51 m square, the robot has seen
a few metres of it), so the costmap covers only a window of the view: the bounding box of the
known (not unknown) cells and of the points the caller needs (start, goal, a path), grown by
``pad_m`` and clipped to the view. Outside the window lies only unknown space, so with
``unknown_is_free`` a route round the known region stays inside a pad wider than the inflation
(the shortest route never leaves the box of the obstacles and its end points), and with unknown
as obstacle nothing outside is passable anyway; the window's edge counts as blocked, as the
grid's edge does.

Caching: the distance transform is computed once per costmap; the checker of each inflation
radius is derived from it with a few array operations (its jump bound is the obstacle distance
minus the inflation, see ``GridChecker``) and kept, so repeated plans and path checks on one
map version run no transform at all.

Map updates: a costmap built from one view is carried to the next version of the same map
(:meth:`Costmap.updated`, which ``Planner.costmap`` calls) when its window stays the same: the
view's ``changes`` name the blocks the SLAM touched since the costmap's version, the cells in
them whose obstacle status differs are the edit, the distance field is updated over the cells
those edits can reach (``onboard.planning.distance``), and each cached checker is rebuilt over
the boxes whose distances changed when it is next asked for. The result equals a costmap built
from the new view over the same window, cell for cell (tests/onboard/planning/test_costmap.py).

Start and goal often sit inside the inflated band (the robot drove close to a wall): a disc
around them is *carved* free, keeping only cells that are at least the endpoint's own
clearance from an obstacle, so the path can leave the band instead of failing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.planning.collision import GridChecker, border_cells
from onboard.planning.distance import DistanceField
from onboard.planning.lattice import Lattice, lattice_factor

_BOUND_EPS_CELLS = 1e-6  # keeps the derived jump bound strictly below the true distance
# An update edits at most this many cells (more: the costmap is built afresh, which is then
# about as fast), and checkers are patched over at most this share of the window.
_MAX_EDITS = 2000
_MAX_PATCH_SHARE = 0.25
_CARVED_CHECKERS = 6  # carved checkers kept (the uncarved ones are all kept)
_HISTORY = 32  # updates whose changed boxes a costmap remembers (for the path check)

Window = tuple[int, int, int, int]  # (iy0, iy1, ix0, ix1) of the view, half-open


@dataclass(frozen=True, slots=True)
class Carve:
    """A disc (world frame, metres) made free where cells are at least ``min_clearance_m`` clear."""

    x_m: float
    y_m: float
    radius_m: float
    min_clearance_m: float


def known_box(view: OccupancyView) -> Window | None:
    """Bounding box (view cells, half-open) of every cell that is not unknown; None if none."""
    known = np.asarray(view.cells) != CELL_UNKNOWN
    rows = np.flatnonzero(known.any(axis=1))
    if rows.size == 0:
        return None
    cols = np.flatnonzero(known.any(axis=0))
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def window_for(
    view: OccupancyView,
    known: Window | None,
    points_m: Iterable[tuple[float, float]],
    pad_m: float,
) -> Window:
    """The view's cells within ``pad_m`` of the known box and of ``points_m`` (world, m)."""
    h, w = view.shape
    boxes = [] if known is None else [known]
    for x, y in points_m:
        if math.isfinite(x) and math.isfinite(y):
            ix, iy = view.world_to_cell(x, y)
            boxes.append((iy, iy + 1, ix, ix + 1))
    if not boxes:
        return 0, h, 0, w
    pad = max(0, math.ceil(pad_m / view.resolution_m))
    y0 = max(0, min(b[0] for b in boxes) - pad)
    y1 = min(h, max(b[1] for b in boxes) + pad)
    x0 = max(0, min(b[2] for b in boxes) - pad)
    x1 = min(w, max(b[3] for b in boxes) + pad)
    if y0 >= y1 or x0 >= x1:
        return 0, h, 0, w
    return y0, y1, x0, x1


def obstacles(cells: npt.NDArray[np.int8], *, unknown_is_free: bool) -> npt.NDArray[np.bool_]:
    """Which cells are obstacles: occupied, unknown unless ``unknown_is_free``, and anything
    that is neither free nor unknown nor occupied (bad values)."""
    obstacle = cells == CELL_OCCUPIED
    if not unknown_is_free:
        obstacle |= cells == CELL_UNKNOWN
    obstacle |= ~((cells == CELL_UNKNOWN) | (cells == CELL_FREE) | obstacle)
    return np.asarray(obstacle)


@dataclass(frozen=True, slots=True)
class CellChanges:
    """The cells whose value differs between two views of one map (``old`` then ``new``):
    ``rows``, ``cols`` in ``new``'s cells, their values ``was`` (unknown where ``old`` did not
    reach) and ``now``; ``offset`` (rows, columns) of ``old``'s cell (0, 0) in ``new`` (the map
    may have grown between them)."""

    rows: npt.NDArray[np.intp]
    cols: npt.NDArray[np.intp]
    was: npt.NDArray[np.int8]
    now: npt.NDArray[np.int8]
    offset: tuple[int, int]


def cell_changes(old: OccupancyView, new: OccupancyView) -> CellChanges | None:
    """The cells that differ between ``old`` and ``new``, found in the blocks ``new``'s map
    changed after ``old``'s version (every other cell is as it was). None when ``new`` cannot
    say (no ``changes``, another map, an older version, another resolution or block, a frame
    not a whole number of blocks away)."""
    ch, seen = new.changes, old.changes
    if ch is None or seen is None or ch.source is not seen.source or new.version < old.version:
        return None
    b = ch.block_cells
    res = new.resolution_m
    if seen.block_cells != b or abs(old.resolution_m - res) > 1e-9 * res:
        return None
    fy = (old.origin_y_m - new.origin_y_m) / res
    fx = (old.origin_x_m - new.origin_x_m) / res
    oy, ox = round(fy), round(fx)
    (h, w), (oh, ow) = new.shape, old.shape
    if abs(fy - oy) > 1e-6 or abs(fx - ox) > 1e-6 or oy % b or ox % b:
        return None
    if h % b or w % b or oh % b or ow % b:
        return None
    by, bx = ch.blocks_since(old.version)
    now = np.asarray(new.cells).reshape(h // b, b, w // b, b)[by, :, bx, :]  # (n, b, b)
    was = np.full(now.shape, CELL_UNKNOWN, dtype=np.int8)
    py, px = by - oy // b, bx - ox // b
    inside = (py >= 0) & (py < oh // b) & (px >= 0) & (px < ow // b)
    was[inside] = np.asarray(old.cells).reshape(oh // b, b, ow // b, b)[
        py[inside], :, px[inside], :
    ]
    diff = now != was
    k, i, j = np.nonzero(diff)
    return CellChanges(by[k] * b + i, bx[k] * b + j, was[diff], now[diff], (oy, ox))


def known_box_after(
    old_box: Window | None, changes: CellChanges | None, new: OccupancyView
) -> Window | None:
    """:func:`known_box` of ``new``, from the known box of an earlier view of the map
    (``old_box``, in that view's cells) and the cells changed since."""
    if changes is None:
        return known_box(new)
    oy, ox = changes.offset
    box = None if old_box is None else _shifted(old_box, oy, ox)
    # A cell that was known and is unknown now may shrink the box: count afresh then.
    if np.any((changes.was != CELL_UNKNOWN) & (changes.now == CELL_UNKNOWN)):
        return known_box(new)
    known = changes.now != CELL_UNKNOWN
    if known.any():
        ky, kx = changes.rows[known], changes.cols[known]
        grown = (int(ky.min()), int(ky.max()) + 1, int(kx.min()), int(kx.max()) + 1)
        box = grown if box is None else union(box, grown)
    return box


def _shifted(box: Window, oy: int, ox: int) -> Window:
    return box[0] + oy, box[1] + oy, box[2] + ox, box[3] + ox


def covers(outer: Window, inner: Window) -> bool:
    return (
        outer[0] <= inner[0]
        and outer[1] >= inner[1]
        and outer[2] <= inner[2]
        and (outer[3] >= inner[3])
    )


def union(a: Window, b: Window) -> Window:
    return min(a[0], b[0]), max(a[1], b[1]), min(a[2], b[2]), max(a[3], b[3])


class Costmap:
    """Obstacle distances of one window of an occupancy view, and the checkers derived from it.

    Cell units of the checkers count from the window's lower-left corner, which lies at world
    ``(origin_x_m, origin_y_m)``. A costmap is not changed once made; :meth:`updated` makes
    the next one.
    """

    def __init__(
        self, view: OccupancyView, *, unknown_is_free: bool, window: Window | None = None
    ) -> None:
        h, w = view.shape
        self.window = (0, h, 0, w) if window is None else window
        y0, y1, x0, x1 = self.window
        if not (0 <= y0 < y1 <= h and 0 <= x0 < x1 <= w):
            raise ValueError(f"window {self.window} is not inside a {h} x {w} view")
        cells = np.asarray(view.cells)[y0:y1, x0:x1]
        self.view = view
        self.unknown_is_free = unknown_is_free
        self.resolution_m = float(view.resolution_m)
        self.origin_x_m = float(view.origin_x_m) + x0 * self.resolution_m
        self.origin_y_m = float(view.origin_y_m) + y0 * self.resolution_m
        self.height, self.width = y1 - y0, x1 - x0
        self._obstacle = obstacles(cells, unknown_is_free=unknown_is_free)
        self._count = int(np.count_nonzero(self._obstacle))
        self._field = DistanceField.of(self._obstacle)
        self._border = border_cells(self.height, self.width)
        self._checkers: dict[tuple[float, tuple[Carve, ...]], GridChecker] = {}
        self._stale: dict[tuple[float, tuple[Carve, ...]], tuple[GridChecker, list[Window]]] = {}
        self._lattices: dict[tuple[float, float], Lattice] = {}
        self._lineage = object()
        self._generation = 0
        # (generation, boxes of the changed distances, cells edited (n, 2) [iy, ix]) per update
        self._history: tuple[tuple[int, tuple[Window, ...], npt.NDArray[np.intp]], ...] = ()

    @property
    def obstacle_distance_cells(self) -> npt.NDArray[np.float64]:
        """Distance (cells, centre to centre) from each cell to the nearest obstacle cell of
        the window, ``[iy, ix]``; inf when it holds none. Never write into it."""
        return self._field.full()

    @property
    def obstacle_distance_m(self) -> npt.NDArray[np.float64]:
        """:attr:`obstacle_distance_cells` in metres."""
        return self._field.full() * self.resolution_m

    # ----------------------------------------------------------------- updates
    def updated(
        self, view: OccupancyView, window: Window, changes: CellChanges | None = None
    ) -> Costmap | None:
        """This costmap carried to ``view`` (a later version of the same map) over
        ``window`` (``view``'s cells), which must be this costmap's window in the world; equal
        to ``Costmap(view, window=window)``. ``changes`` are :func:`cell_changes` from this
        costmap's view to ``view`` (found when not given). None when it cannot be carried
        (another map or frame, another window, too many edits): build that instead."""
        if changes is None:
            changes = cell_changes(self.view, view)
        y0, y1, x0, x1 = window
        if changes is None or (y1 - y0, x1 - x0) != (self.height, self.width):
            return None
        res = self.resolution_m
        if (
            abs(view.origin_x_m + x0 * res - self.origin_x_m) > 1e-6 * res
            or abs(view.origin_y_m + y0 * res - self.origin_y_m) > 1e-6 * res
        ):
            return None
        rows, cols = changes.rows, changes.cols
        inside = (rows >= y0) & (rows < y1) & (cols >= x0) & (cols < x1)
        free = self.unknown_is_free
        was = obstacles(changes.was[inside], unknown_is_free=free)
        now = obstacles(changes.now[inside], unknown_is_free=free)
        edit = was != now
        if np.count_nonzero(edit) > _MAX_EDITS:
            return None
        ly, lx, now = rows[inside][edit] - y0, cols[inside][edit] - x0, now[edit]
        obstacle = self._obstacle
        if ly.size:
            obstacle = obstacle.copy()
            obstacle[ly, lx] = now
        added = np.stack([ly[now], lx[now]], axis=1)
        removed = np.stack([ly[~now], lx[~now]], axis=1)
        count = self._count + added.shape[0] - removed.shape[0]
        step = self._field.updated(obstacle, added, removed, nonempty=count > 0)
        if step is None:
            return None
        field, boxes = step
        out = object.__new__(Costmap)
        out.window, out.view, out.unknown_is_free = window, view, self.unknown_is_free
        # The new view's frame, rounded as a fresh build rounds it (the map may have grown).
        out.resolution_m = res
        out.origin_x_m = float(view.origin_x_m) + x0 * res
        out.origin_y_m = float(view.origin_y_m) + y0 * res
        out.height, out.width = self.height, self.width
        out._obstacle, out._field, out._border = obstacle, field, self._border
        out._count = count
        out._lineage, out._generation = self._lineage, self._generation + 1
        edits = np.stack([ly, lx], axis=1)
        out._history = ((out._generation, tuple(boxes), edits), *self._history)[:_HISTORY]
        out._lattices = {} if boxes else dict(self._lattices)
        if not boxes:
            out._checkers, out._stale = dict(self._checkers), dict(self._stale)
            return out
        # Copies first: another thread may be asking this costmap for checkers meanwhile.
        stale, checkers = dict(self._stale), dict(self._checkers)
        out._checkers = {}
        out._stale = {key: (chk, [*old, *boxes]) for key, (chk, old) in stale.items()}
        out._stale.update({key: (chk, list(boxes)) for key, chk in checkers.items()})
        return out

    def changed_since(self, other: Costmap) -> list[Window] | None:
        """Boxes (window cells) holding every cell whose obstacle distance differs between
        ``other`` and this costmap, when this one was carried from it by :meth:`updated`
        (None when not, or too long ago to tell)."""
        steps = self._steps_since(other)
        return None if steps is None else [b for _, boxes, _ in steps for b in boxes]

    def edits_since(self, other: Costmap) -> npt.NDArray[np.intp] | None:
        """The cells (n, 2) ``[iy, ix]`` of the window whose obstacle status differs between
        ``other`` and this costmap (as :meth:`changed_since`; None when it cannot tell). A
        cell's blocked status at inflation ``r`` can only have changed within ``r`` of them."""
        steps = self._steps_since(other)
        if steps is None:
            return None
        edits = [e for _, _, e in steps]
        return np.concatenate(edits) if edits else np.zeros((0, 2), dtype=np.intp)

    def _steps_since(
        self, other: Costmap
    ) -> list[tuple[int, tuple[Window, ...], npt.NDArray[np.intp]]] | None:
        if other._lineage is not self._lineage or other._generation > self._generation:
            return None
        if other._generation == self._generation:
            return []
        out = []
        for step in self._history:  # newest first, one entry per generation
            out.append(step)
            if step[0] == other._generation + 1:
                return out
        return None

    # ------------------------------------------------------------------ frames
    def to_cell(self, x_m: float, y_m: float) -> tuple[float, float]:
        """World metres to continuous cell units (window corner at 0, 0)."""
        return (
            (x_m - self.origin_x_m) / self.resolution_m,
            (y_m - self.origin_y_m) / self.resolution_m,
        )

    def to_world(self, u: float, v: float) -> tuple[float, float]:
        """Continuous cell units to world metres."""
        return (
            self.origin_x_m + u * self.resolution_m,
            self.origin_y_m + v * self.resolution_m,
        )

    def contains(self, x_m: float, y_m: float) -> bool:
        """Whether the world point lies in the window."""
        u, v = self.to_cell(x_m, y_m)
        return 0.0 <= u < self.width and 0.0 <= v < self.height

    def clearance_at(self, x_m: float, y_m: float) -> float:
        """Distance (m) from the cell holding the point to the nearest obstacle cell; 0 outside."""
        u, v = self.to_cell(x_m, y_m)
        if not (math.isfinite(u) and math.isfinite(v)):
            return 0.0
        ix, iy = math.floor(u), math.floor(v)
        if not (0 <= ix < self.width and 0 <= iy < self.height):
            return 0.0
        return self._field.at(iy, ix) * self.resolution_m

    # ---------------------------------------------------------------- checkers
    def blocked(self, inflation_m: float, carves: Sequence[Carve] = ()) -> npt.NDArray[np.bool_]:
        """Cells closer than ``inflation_m`` to an obstacle, minus the carved discs."""
        blocked = np.asarray(self.obstacle_distance_m < inflation_m)
        for c in carves:
            window = self._carve_window(c)
            if window is not None:
                (y0, y1, x0, x1), free = window
                blocked[y0:y1, x0:x1] &= ~free
        return blocked

    def checker(self, inflation_m: float, carves: Sequence[Carve] = ()) -> GridChecker:
        """The checker of ``blocked(inflation_m, carves)``. Kept: the uncarved one of every
        inflation and the last few carved ones; after :meth:`updated` each is rebuilt over
        the changed boxes only."""
        key = (float(inflation_m), tuple(carves))
        chk = self._checkers.get(key)
        if chk is not None:
            return chk
        stale = self._stale.pop(key, None)
        if stale is not None:
            chk = self._patched(stale[0], stale[1], key[0], key[1])
        if chk is None and carves:
            freed = np.zeros((self.height, self.width), dtype=bool)
            for c in carves:
                window = self._carve_window(c)
                if window is not None:
                    (y0, y1, x0, x1), free = window
                    freed[y0:y1, x0:x1] |= free
            base = self.checker(inflation_m)
            chk = base.freed(freed) if freed.any() else base
        if chk is None:
            dist = self._field.full()
            blocked = np.asarray(dist * self.resolution_m < inflation_m)
            chk = GridChecker(blocked, self._bound(dist, inflation_m, self._border))
        if carves:
            carved = [k for k in list(self._checkers) if k[1]]
            if len(carved) >= _CARVED_CHECKERS:
                self._checkers.pop(carved[0], None)
        self._checkers[key] = chk
        return chk

    def _bound(
        self, dist: npt.NDArray[np.float64], inflation_m: float, border: npt.NDArray[np.float64]
    ) -> npt.NDArray[np.float64]:
        """The checker's jump bound from obstacle distances (cells): |x - b| >= d(x) - d(b) >
        d(x) - inflation for every blocked cell b (triangle inequality on the obstacle distance
        d), so this bounds the distance to the blocked set from below; the window's outside is
        bounded by ``border``."""
        bound = np.floor(dist - inflation_m / self.resolution_m - _BOUND_EPS_CELLS)
        return np.asarray(np.minimum(bound, border))

    def _patched(
        self,
        old: GridChecker,
        boxes: Sequence[Window],
        inflation_m: float,
        carves: Sequence[Carve],
    ) -> GridChecker | None:
        """``old`` (a checker of an earlier version) rebuilt over ``boxes``; None when they
        cover so much of the window that a fresh build is as cheap."""
        merged = _merged(boxes)
        if sum((b[1] - b[0]) * (b[3] - b[2]) for b in merged) > _MAX_PATCH_SHARE * (
            self.height * self.width
        ):
            return None
        discs = [w for w in (self._carve_window(c) for c in carves) if w is not None]
        pieces = []
        for box in merged:
            y0, y1, x0, x1 = box
            dist = self._field.read(box)
            blocked = np.asarray(dist * self.resolution_m < inflation_m)
            bound = self._bound(dist, inflation_m, self._border[y0:y1, x0:x1])
            if discs:
                freed = np.zeros(blocked.shape, dtype=bool)
                for (cy0, cy1, cx0, cx1), free in discs:
                    a0, a1, b0, b1 = max(y0, cy0), min(y1, cy1), max(x0, cx0), min(x1, cx1)
                    if a0 < a1 and b0 < b1:
                        freed[a0 - y0 : a1 - y0, b0 - x0 : b1 - x0] |= free[
                            a0 - cy0 : a1 - cy0, b0 - cx0 : b1 - cx0
                        ]
                # As GridChecker.freed: freed blocked cells get the bound 1, the rest keep theirs.
                bound = np.where(freed & blocked, 1.0, bound)
                blocked &= ~freed
            pieces.append((box, blocked, bound))
        return old.patched(pieces)

    def lattice(self, inflation_m: float, cell_m: float) -> Lattice:
        """The coarse lattice (cells about ``cell_m`` wide) of the uncarved ``blocked(inflation_m)``
        (cached); it serves every carved checker of that inflation, which blocks fewer cells."""
        key = (float(inflation_m), float(cell_m))
        lat = self._lattices.get(key)
        if lat is None:
            factor = lattice_factor(self.height, self.width, self.resolution_m, cell_m)
            lat = Lattice(self.checker(inflation_m).blocked, factor)
            self._lattices[key] = lat
        return lat

    def _carve_window(self, c: Carve) -> tuple[Window, npt.NDArray[np.bool_]] | None:
        """The carve's cell box and, inside it, the cells it frees."""
        u, v = self.to_cell(c.x_m, c.y_m)
        r = c.radius_m / self.resolution_m
        if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(r)):
            return None
        x0, x1 = max(0, math.floor(u - r)), min(self.width, math.ceil(u + r) + 1)
        y0, y1 = max(0, math.floor(v - r)), min(self.height, math.ceil(v + r) + 1)
        if x0 >= x1 or y0 >= y1:
            return None
        ys, xs = np.mgrid[y0:y1, x0:x1]
        near = (xs + 0.5 - u) ** 2 + (ys + 0.5 - v) ** 2 <= r * r
        clear = self._field.read((y0, y1, x0, x1)) * self.resolution_m >= c.min_clearance_m
        return (y0, y1, x0, x1), near & clear


def _merged(boxes: Sequence[Window]) -> list[Window]:
    """The boxes with every overlapping (or touching) pair replaced by their bounding box."""
    out = list(boxes)
    merged = True
    while merged and len(out) > 1:
        merged = False
        out.sort()
        kept: list[Window] = []
        for b in out:
            for i, k in enumerate(kept):
                if b[0] <= k[1] and k[0] <= b[1] and b[2] <= k[3] and k[2] <= b[3]:
                    kept[i] = union(k, b)
                    merged = True
                    break
            else:
                kept.append(b)
        out = kept
    return out
