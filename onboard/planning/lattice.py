"""A coarse any-angle route: Dijkstra on a 16-connected lattice of the grid, in cell units.

The tree search finds *a* route; which way round the obstacles it goes (its homotopy class)
is luck, and no shortening afterwards can move a route to another class (the boxes map of
bench/planning.py: 1.06-1.08 x optimal for RRT-Connect, all of it the wrong side of a box).
A shortest path on a graph searches every class at once. The graph here is the grid
downsampled by ``factor`` (a coarse cell is free when all its fine cells are) with edges to
the 16 neighbours of the 5 x 5 stencil (the 8 adjacent cells and the 8 knight moves), whose
lengths are within 2.7 % of the Euclidean ones, so the shortest lattice path lies in the class
of the optimal any-angle path unless two classes are within a few percent of each other (the
string pulling that follows makes the route taut inside its class; Nash & Koenig, "Any-angle
path planning", AI Magazine 2013, compare such lattices with Theta*).

Exactness: an edge exists only when every coarse cell its centre-to-centre segment touches is
free (both cells of a straight move; the four round the corner of a diagonal move; the four of
a knight move), so every edge lies inside free fine cells and passes the exact traversal of
``GridChecker``. Start and goal join the lattice through the coarse centres they see by that
exact traversal. Shortest paths come from ``scipy.sparse.csgraph.dijkstra`` (compiled; about a
millisecond for 10^4 nodes), so the search is deterministic and costs no Python per node.

Conservative downsampling loses passages narrower than about ``2 * factor - 1`` fine cells.
Where the node cap (``lattice_factor``) makes the coarse cells wide (0.8-1.6 m on grids of
10^6-10^7 cells), the graph is refined where it is coarse, as in a quadtree: a coarse cell that
is mixed (some but not all of its fine cells blocked: next to obstacles, in narrow gaps) is
split into four cells of half its size, mixed ones among them again, down to ``finest`` fine
cells (4: 0.2 m at 0.05 m); the free cells of a split cell are leaves, nodes of the graph.
Leaves of one level join by the same 16-neighbour stencil (every touched cell of that level
free); a leaf joins the larger leaf beside it that shares its side (the centre-to-centre
segment crosses that side within the smaller square, so it lies in the two free squares).
Every edge is exact by construction, and no edge needs a segment check. Splitting stops
before the leaves pass ``max_refined`` in all; the lattice's factor is then a power-of-two
multiple of the finest so the levels halve exactly. On a 2000 x 2000 grid of boxes the graph
holds about 13,000 nodes, where the coarse cells alone at the former factor (19) held 11,000
(``bench.planning``'s building-scale part). Passages narrower than the finest level still
vanish; ``find_route`` then falls back to RRT-Connect, so no route that the tree search would
find is lost.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from onboard.planning.collision import GridChecker

Point = tuple[float, float]

# Half of the 16-neighbour stencil (the other half is the reverse edges), each move with the
# coarse cells (offsets from the move's origin) its segment touches.
_MOVES: tuple[tuple[int, int, tuple[tuple[int, int], ...]], ...] = (
    (1, 0, ((0, 0), (1, 0))),
    (0, 1, ((0, 0), (0, 1))),
    (1, 1, ((0, 0), (1, 0), (0, 1), (1, 1))),
    (1, -1, ((0, 0), (1, 0), (0, -1), (1, -1))),
    (2, 1, ((0, 0), (1, 0), (1, 1), (2, 1))),
    (1, 2, ((0, 0), (0, 1), (1, 1), (1, 2))),
    (2, -1, ((0, 0), (1, 0), (1, -1), (2, -1))),
    (1, -2, ((0, 0), (0, -1), (1, -1), (1, -2))),
)
_REACH = 3  # coarse cells round an end point tried as its connections (a 7 x 7 block)
_MAX_NODES = 12_000  # the factor grows on larger grids: Dijkstra stays at about a millisecond
_FINEST = 4  # fine cells per cell of the finest refined level
_REFINED_REACH = 24  # refined leaves round an end point tried as its connections
_MAX_REFINED = 40_000  # refined leaves at most (the deepest level that would pass it is left out)


def lattice_factor(height: int, width: int, resolution_m: float, cell_m: float) -> int:
    """Fine cells per coarse cell: about ``cell_m`` wide, at least 2, grown so the grid has at
    most ~_MAX_NODES coarse cells. Grown past ``_FINEST``, it is the smallest power-of-two
    multiple of the ``cell_m`` factor that is wide enough, so that ``Lattice``'s refined levels
    halve down to the finest exactly."""
    f = max(2, round(cell_m / resolution_m))
    need = math.ceil(math.sqrt(height * width / _MAX_NODES))
    if need <= max(f, _FINEST):
        return max(f, need)
    while f < need:
        f *= 2
    return f


class Lattice:
    """The lattice of one blocked grid (``[iy, ix]``), built once and queried often.

    Node ``cy * width + cx`` is the coarse cell ``(cx, cy)`` (isolated where it is not free);
    the refined levels' leaves are numbered after them.
    """

    def __init__(
        self,
        blocked: npt.NDArray[np.bool_],
        factor: int,
        *,
        finest: int = _FINEST,
        max_refined: int = _MAX_REFINED,
    ) -> None:
        if factor < 1:
            raise ValueError("factor must be at least 1")
        h, w = blocked.shape
        self.factor = f = int(factor)
        self.height, self.width = hh, ww = -(-h // f), -(-w // f)
        pad = np.ones((hh * f, ww * f), dtype=bool)
        pad[:h, :w] = blocked
        free: npt.NDArray[np.bool_] = np.asarray(~pad.reshape(hh, f, ww, f).any(axis=(1, 3)))
        self.free = free
        rows, cols, lengths = _stencil_edges(free, np.arange(hh * ww).reshape(hh, ww), f)
        n = hh * ww
        # node centres (fine cells), coarse nodes first
        iy, ix = np.divmod(np.arange(n), ww)
        self._cx = (ix + 0.5) * f
        self._cy = (iy + 0.5) * f
        levels = _refined_levels(pad, f, finest, max_refined)
        if not levels:
            counts = np.bincount(rows, minlength=n)
            indptr = np.concatenate([[0], np.cumsum(counts)])
            self._graph = csr_matrix((lengths, cols, indptr), shape=(n, n))
            return
        parts = [(rows, cols, lengths)]
        above = np.where(free, np.arange(n).reshape(hh, ww), -1)  # the leaf holding each cell
        for size, level_free, leaf in levels:
            ids = np.full(leaf.shape, -1, dtype=np.int64)
            ly, lx = np.nonzero(leaf)
            ids[ly, lx] = np.arange(n, n + ly.size)
            n += ly.size
            self._cx = np.concatenate([self._cx, (lx + 0.5) * size])
            self._cy = np.concatenate([self._cy, (ly + 0.5) * size])
            parts.append(_leaf_edges(level_free, ids, ly, lx, size))
            above = np.repeat(np.repeat(above, 2, axis=0), 2, axis=1)
            parts.append(_links(ids, above, ly, lx, self._cx, self._cy))
            above = np.where(ids >= 0, ids, above)
        r = np.concatenate([p[0] for p in parts])
        c = np.concatenate([p[1] for p in parts])
        d = np.concatenate([p[2] for p in parts])
        self._graph = csr_matrix((d, (r, c)), shape=(n, n))

    @property
    def nodes(self) -> int:
        """Nodes of the route graph (coarse cells, free or not, plus refined leaves)."""
        return int(self._graph.shape[0])

    def centre(self, node: int) -> Point:
        """The fine-cell coordinates of a node's centre."""
        return float(self._cx[node]), float(self._cy[node])

    def _connections(self, checker: GridChecker, p: Point) -> list[tuple[int, float]]:
        """Coarse nodes near ``p`` whose centre ``p`` sees (exact check), with the distance."""
        f = self.factor
        cx0, cy0 = math.floor(p[0] / f), math.floor(p[1] / f)
        out: list[tuple[int, float]] = []
        for cy in range(max(0, cy0 - _REACH), min(self.height, cy0 + _REACH + 1)):
            for cx in range(max(0, cx0 - _REACH), min(self.width, cx0 + _REACH + 1)):
                if not self.free[cy, cx]:
                    continue
                q = ((cx + 0.5) * f, (cy + 0.5) * f)
                if checker.segment_free(p[0], p[1], q[0], q[1]):
                    out.append((cy * self.width + cx, math.dist(p, q)))
        return out + self._refined_connections(checker, p)

    def _refined_connections(self, checker: GridChecker, p: Point) -> list[tuple[int, float]]:
        """The nearest ``_REFINED_REACH`` refined leaves whose centres lie within a coarse
        cell and a half of ``p`` (either axis) and which ``p`` sees (exact check)."""
        n0 = self.height * self.width
        if self.nodes == n0:
            return []
        reach = 1.5 * self.factor
        dx, dy = self._cx[n0:] - p[0], self._cy[n0:] - p[1]
        near = np.flatnonzero((np.abs(dx) <= reach) & (np.abs(dy) <= reach))
        order = near[np.argsort(np.hypot(dx[near], dy[near]), kind="stable")]
        out: list[tuple[int, float]] = []
        for k in order[:_REFINED_REACH]:
            q = (float(self._cx[n0 + k]), float(self._cy[n0 + k]))
            if checker.segment_free(p[0], p[1], q[0], q[1]):
                out.append((n0 + int(k), math.dist(p, q)))
        return out

    def route(self, checker: GridChecker, start: Point, goal: Point) -> list[Point] | None:
        """The shortest lattice polyline start -> goal (fine cell units), or None.

        ``checker`` is the exact checker of the grid the lattice was built from (or of one
        with fewer blocked cells, such as a carved copy) and judges the end connections.
        The lattice distance from the goal's connections is measured without their own
        length (scipy's multi-source Dijkstra has no source offsets); the start's are added.
        """
        ends = self._connections(checker, goal)
        begins = self._connections(checker, start)
        if not ends or not begins:
            return None
        dist, pred = self._from(ends)
        best, first = math.inf, -1
        for n, d in begins:
            total = d + float(dist[n])
            if total < best:
                best, first = total, n
        if first < 0 or not math.isfinite(best):
            return None
        pts = [start]
        node = first
        while node >= 0:
            pts.append(self.centre(node))
            node = int(pred[node])
        pts.append(goal)
        return pts

    def _from(
        self, ends: list[tuple[int, float]]
    ) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.int32]]:
        """Lattice distances (fine cells) and predecessors of every node from the ``ends``
        (their own connections not counted)."""
        dist, pred, _ = dijkstra(
            self._graph,
            directed=True,
            indices=[n for n, _ in ends],
            return_predecessors=True,
            min_only=True,
        )
        return np.asarray(dist, dtype=np.float64), np.asarray(pred)

    def distances_from(self, checker: GridChecker, goal: Point) -> npt.NDArray[np.float64] | None:
        """The lattice distance (fine cells) from every coarse node to ``goal``, as a coarse
        ``[cy, cx]`` grid (``inf`` where the lattice has no way), or None when the goal sees
        no node. Each node's distance to its nearest end node, plus the shortest of the
        goal's connections: a lower bound of the way through the lattice."""
        ends = self._connections(checker, goal)
        if not ends:
            return None
        n0 = self.height * self.width
        dist = self._from(ends)[0][:n0].reshape(self.height, self.width)
        return dist + min(d for _, d in ends)


def _stencil_edges(
    free: npt.NDArray[np.bool_], ids: npt.NDArray[np.int64], size: int
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """The 16-neighbour edges of one level (cells ``size`` fine cells wide): from every node
    (``ids`` >= 0, and ``free``) to every node whose move touches only free cells of the level;
    (rows, columns, lengths in fine cells), sorted by row."""
    hh, ww = free.shape
    frame = np.zeros((hh + 4, ww + 4), dtype=bool)
    frame[2:-2, 2:-2] = free
    idf = np.full((hh + 4, ww + 4), -1, dtype=np.int64)
    idf[2:-2, 2:-2] = ids
    ok = np.zeros((hh * ww, 2 * len(_MOVES)), dtype=bool)
    nbr = np.zeros((hh * ww, 2 * len(_MOVES)), dtype=np.int64)
    length = np.zeros(2 * len(_MOVES))
    for k, (dx, dy, cells) in enumerate(_MOVES):
        for sign, col in ((1, 2 * k), (-1, 2 * k + 1)):
            m = free.copy()
            for cx, cy in cells:
                ax, ay = sign * cx, sign * cy
                m &= frame[2 + ay : 2 + ay + hh, 2 + ax : 2 + ax + ww]
            to = idf[2 + sign * dy : 2 + sign * dy + hh, 2 + sign * dx : 2 + sign * dx + ww]
            ok[:, col] = (m & (to >= 0) & (ids >= 0)).ravel()
            nbr[:, col] = to.ravel()
            length[col] = math.hypot(dx, dy) * size
    src = np.broadcast_to(ids.reshape(-1, 1), ok.shape)
    return src[ok], nbr[ok], np.broadcast_to(length, ok.shape)[ok]


def _leaf_edges(
    free: npt.NDArray[np.bool_],
    ids: npt.NDArray[np.int64],
    ly: npt.NDArray[np.int64],
    lx: npt.NDArray[np.int64],
    size: int,
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """``_stencil_edges`` of a refined level, computed at its leaves (``ly``, ``lx``) only."""
    frame = np.zeros((free.shape[0] + 4, free.shape[1] + 4), dtype=bool)
    frame[2:-2, 2:-2] = free
    idf = np.full(frame.shape, -1, dtype=np.int64)
    idf[2:-2, 2:-2] = ids
    y, x = ly + 2, lx + 2
    here = idf[y, x]
    rows, cols, lengths = [], [], []
    for dx, dy, cells in _MOVES:
        for sign in (1, -1):
            to = idf[y + sign * dy, x + sign * dx]
            m = to >= 0
            for cx, cy in cells:
                m &= frame[y + sign * cy, x + sign * cx]
            rows.append(here[m])
            cols.append(to[m])
            lengths.append(np.full(int(np.count_nonzero(m)), math.hypot(dx, dy) * size))
    return np.concatenate(rows), np.concatenate(cols), np.concatenate(lengths)


def _refined_levels(
    pad: npt.NDArray[np.bool_], factor: int, finest: int, max_refined: int
) -> list[tuple[int, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]]:
    """The refined levels below the coarse one: (cell size, free cells, leaves) per level,
    each half the size of the one above, down to ``finest`` or while the leaves number at
    most ``max_refined`` in all. A cell is split when it is mixed (some but not all of its
    fine cells blocked) and its parent was split; its free children are the leaves."""
    sizes = []
    size = factor
    while size % 2 == 0 and size // 2 >= finest:
        size //= 2
        sizes.append(size)
    if not sizes:
        return []
    # any / all blocked per cell, from the finest level up by 2 x 2 pooling
    pyramid = [(_pool(pad, sizes[-1], np.logical_or), _pool(pad, sizes[-1], np.logical_and))]
    for _ in range(len(sizes)):
        some, every = pyramid[-1]
        pyramid.append((_pool(some, 2, np.logical_or), _pool(every, 2, np.logical_and)))
    pyramid.reverse()  # pyramid[0]: the coarse level, pyramid[k]: sizes[k - 1]
    out: list[tuple[int, npt.NDArray[np.bool_], npt.NDArray[np.bool_]]] = []
    split = pyramid[0][0] & ~pyramid[0][1]  # the mixed coarse cells
    total = 0
    for k, size in enumerate(sizes, start=1):
        if not split.any():
            break
        some, every = pyramid[k]
        parent = np.repeat(np.repeat(split, 2, axis=0), 2, axis=1)
        leaf = ~some & parent
        total += int(np.count_nonzero(leaf))
        if total > max_refined:
            break
        out.append((size, ~some, leaf))
        split = parent & some & ~every
    return out


def _pool(a: npt.NDArray[np.bool_], s: int, op: np.ufunc) -> npt.NDArray[np.bool_]:
    """``op`` (logical or / and) over every ``s`` x ``s`` block of ``a`` (shape a multiple
    of ``s``), by strided slices (much faster than a reduction over reshaped axes)."""
    cols = a[:, 0::s].copy()
    for i in range(1, s):
        op(cols, a[:, i::s], out=cols)
    out = cols[0::s, :].copy()
    for i in range(1, s):
        op(out, cols[i::s, :], out=out)
    return out


def _links(
    ids: npt.NDArray[np.int64],
    above: npt.NDArray[np.int64],
    ly: npt.NDArray[np.int64],
    lx: npt.NDArray[np.int64],
    cx: npt.NDArray[np.float64],
    cy: npt.NDArray[np.float64],
) -> tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Edges, both ways, between the leaves (``ly``, ``lx``; node ``ids``) of one level and
    the larger leaves beside them (``above``: per cell of the level, the coarser leaf holding
    it, or -1) that share a side with them. The centre-to-centre segment of a small square
    and a larger one whose side holds the small one's crosses that side within the small
    one's, so it lies in the two free squares."""
    pa = np.full((ids.shape[0] + 2, ids.shape[1] + 2), -1, dtype=np.int64)
    pa[1:-1, 1:-1] = above
    here = ids[ly, lx]
    rows, cols = [], []
    for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        big = pa[ly + 1 + dy, lx + 1 + dx]
        m = big >= 0  # a cell inside a coarser leaf is no leaf of this level
        rows.append(here[m])
        cols.append(big[m])
    a, b = np.concatenate(rows), np.concatenate(cols)
    d = np.hypot(cx[a] - cx[b], cy[a] - cy[b])
    return np.concatenate([a, b]), np.concatenate([b, a]), np.concatenate([d, d])
