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

Conservative downsampling loses passages narrower than about ``2 * factor - 1`` fine cells;
``find_route`` then falls back to RRT-Connect, so no route that the tree search would find is
lost.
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


def lattice_factor(height: int, width: int, resolution_m: float, cell_m: float) -> int:
    """Fine cells per coarse cell: about ``cell_m`` wide, at least 2, at most ~_MAX_NODES nodes."""
    f = max(2, round(cell_m / resolution_m))
    return max(f, math.ceil(math.sqrt(height * width / _MAX_NODES)))


class Lattice:
    """The coarse lattice of one blocked grid (``[iy, ix]``), built once and queried often."""

    def __init__(self, blocked: npt.NDArray[np.bool_], factor: int) -> None:
        if factor < 1:
            raise ValueError("factor must be at least 1")
        h, w = blocked.shape
        self.factor = f = int(factor)
        self.height, self.width = hh, ww = -(-h // f), -(-w // f)
        pad = np.ones((hh * f, ww * f), dtype=bool)
        pad[:h, :w] = blocked
        free: npt.NDArray[np.bool_] = np.asarray(~pad.reshape(hh, f, ww, f).any(axis=(1, 3)))
        self.free = free
        frame = np.zeros((hh + 4, ww + 4), dtype=bool)
        frame[2:-2, 2:-2] = free
        n = hh * ww
        index = np.arange(n).reshape(hh, ww)
        # One column per move in both directions; rows come out sorted, so the CSR arrays are
        # laid out directly (no COO sort).
        ok = np.zeros((n, 2 * len(_MOVES)), dtype=bool)
        nbr = np.zeros((n, 2 * len(_MOVES)), dtype=np.int64)
        length = np.zeros(2 * len(_MOVES))
        for k, (dx, dy, cells) in enumerate(_MOVES):
            for sign, col in ((1, 2 * k), (-1, 2 * k + 1)):
                m = np.ones((hh, ww), dtype=bool)
                for cx, cy in cells:
                    ax, ay = sign * cx, sign * cy
                    m &= frame[2 + ay : 2 + ay + hh, 2 + ax : 2 + ax + ww]
                ok[:, col] = m.ravel()
                nbr[:, col] = (index + sign * (dy * ww + dx)).ravel()
                length[col] = math.hypot(dx, dy) * f
        counts = ok.sum(axis=1)
        indptr = np.concatenate([[0], np.cumsum(counts)])
        lengths = np.broadcast_to(length, ok.shape)[ok]
        self._graph = csr_matrix((lengths, nbr[ok], indptr), shape=(n, n))

    def centre(self, node: int) -> Point:
        """The fine-cell coordinates of a coarse node's centre."""
        cy, cx = divmod(node, self.width)
        return (cx + 0.5) * self.factor, (cy + 0.5) * self.factor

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
        dist = self._from(ends)[0].reshape(self.height, self.width)
        return dist + min(d for _, d in ends)
