"""RRT (LaValle 1998; the planner of Bao et al. 2024, §3.2) and RRT-Connect (Kuffner &
LaValle, ICRA 2000) on a grid, in cell units.

Both are seeded and deterministic: samples come from ``numpy.random.default_rng(seed)`` and the
search stops after ``max_iterations``; the wall-clock ``deadline`` (``time.perf_counter``) is a
safety net only, checked every 64 iterations, and a search it stops reports ``timed_out``.
Every edge is checked with the exact traversal of ``GridChecker``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from onboard.planning.collision import GridChecker

Point = tuple[float, float]

_BACKOFF_CELLS = 0.5  # stop this far before the first blocked contact


@dataclass(frozen=True, slots=True)
class SearchOutcome:
    """The tree search's answer: a collision-free polyline (cell units) or ``None``."""

    points: list[Point] | None
    iterations: int
    nodes: int
    timed_out: bool
    candidates: list[list[Point]] | None = None


class _Tree:
    """Nodes in Python lists (cheap scalar access) mirrored in a growable complex array, so the
    nearest-node query is one vectorised pass; ``cost`` is each node's path length to the root.
    """

    def __init__(self, root: Point, capacity: int = 1024) -> None:
        self.z = np.empty(capacity, dtype=np.complex128)
        self.xs: list[float] = []
        self.ys: list[float] = []
        self.parent: list[int] = []
        self.cost: list[float] = []
        self.n = 0
        self.add(root, -1)

    def add(self, p: Point, parent: int) -> int:
        n = self.n
        if n == self.z.shape[0]:
            self.z = np.concatenate([self.z, np.empty(n, dtype=np.complex128)])
        x, y = float(p[0]), float(p[1])
        self.z[n] = complex(x, y)
        self.xs.append(x)
        self.ys.append(y)
        self.parent.append(parent)
        self.cost.append(
            0.0
            if parent < 0
            else self.cost[parent] + math.hypot(x - self.xs[parent], y - self.ys[parent])
        )
        self.n = n + 1
        return n

    def point(self, i: int) -> Point:
        return self.xs[i], self.ys[i]

    def nearest(self, x: float, y: float) -> int:
        d = self.z[: self.n] - complex(x, y)
        return int((d.real * d.real + d.imag * d.imag).argmin())

    def branch(self, i: int) -> list[Point]:
        """Points from node ``i`` back to the root."""
        out: list[Point] = []
        xs, ys, parent = self.xs, self.ys, self.parent
        while i >= 0:
            out.append((xs[i], ys[i]))
            i = parent[i]
        return out


class _Sampler:
    """Uniform samples over the grid, drawn in blocks for speed."""

    def __init__(self, rng: np.random.Generator, width: int, height: int) -> None:
        self._rng = rng
        self._scale = np.array([width, height, 1.0], dtype=np.float64)
        self._block: list[list[float]] = []
        self._i = 0

    def next(self) -> list[float]:
        """[x, y, u]: a uniform point and a uniform number in [0, 1) for the goal bias."""
        if self._i >= len(self._block):
            self._block = (self._rng.random((512, 3)) * self._scale).tolist()
            self._i = 0
        row = self._block[self._i]
        self._i += 1
        return row


def _steer(a: Point, b: Point, step: float) -> Point:
    dx, dy = b[0] - a[0], b[1] - a[1]
    d = math.hypot(dx, dy)
    if d <= step:
        return b
    return a[0] + dx * step / d, a[1] + dy * step / d


def _extend(tree: _Tree, checker: GridChecker, target: Point, step: float) -> int | None:
    """One RRT step from the nearest node toward ``target``: the new node, or None if blocked."""
    near = tree.nearest(target[0], target[1])
    a = tree.point(near)
    b = _steer(a, target, step)
    if b == a or not checker.segment_free(a[0], a[1], b[0], b[1]):
        return None
    return tree.add(b, near)


def _connect(tree: _Tree, checker: GridChecker, target: Point, step: float) -> tuple[int, bool]:
    """Grow ``tree`` straight toward ``target`` as far as it is free (nodes every ``step``).

    Returns (last node, reached). One exact traversal finds how far the straight line is free.
    """
    near = tree.nearest(target[0], target[1])
    a = tree.point(near)
    dx, dy = target[0] - a[0], target[1] - a[1]
    d = math.hypot(dx, dy)
    if d == 0.0:
        return near, True
    hit = checker.first_hit(a[0], a[1], target[0], target[1])
    reached = hit == math.inf
    free_len = d if reached else hit * d - _BACKOFF_CELLS
    last = near
    if free_len <= 0.0:
        return last, False
    k = max(1, math.ceil(free_len / step))
    for i in range(1, k + 1):
        s = free_len * i / k / d
        p = target if (reached and i == k) else (a[0] + dx * s, a[1] + dy * s)
        last = tree.add(p, last)
    return last, reached


def rrt_connect(
    checker: GridChecker,
    start: Point,
    goal: Point,
    *,
    step: float,
    max_iterations: int,
    goal_bias: float,
    rng: np.random.Generator,
    deadline: float = math.inf,
    extra_fraction: float = 0.0,
    keep: int = 1,
) -> SearchOutcome:
    """Bidirectional RRT-Connect: extend one tree toward a sample, connect the other to it.

    With ``extra_fraction`` > 0 the search goes on for that fraction of the iterations the
    first connection took (at least 32) and records every connection (by its length through
    the trees, no path built), so the caller can pick the shortest route class (through another
    door, round the other side of a box); the ``keep`` shortest come back as ``candidates``.
    """
    t_start, t_goal = _Tree(start), _Tree(goal)
    ta, tb = t_start, t_goal
    sampler = _Sampler(rng, checker.width, checker.height)
    found: list[tuple[float, int, int]] = []  # (length, start-tree node, goal-tree node)
    stop_at = max_iterations
    it = 0
    for it in range(1, max_iterations + 1):
        if it > stop_at:
            break
        if it % 64 == 0 and time.perf_counter() > deadline:
            if found:
                break
            return SearchOutcome(None, it, ta.n + tb.n, True)
        x, y, u = sampler.next()
        target = tb.point(0) if u < goal_bias else (x, y)
        new = _extend(ta, checker, target, step)
        if new is not None:
            last, reached = _connect(tb, checker, ta.point(new), step)
            if reached:
                length = ta.cost[new] + tb.cost[last]
                found.append((length, new, last) if ta is t_start else (length, last, new))
                if len(found) == 1:
                    stop_at = min(max_iterations, it + max(32, math.ceil(it * extra_fraction)))
                    if extra_fraction <= 0.0:
                        break
        ta, tb = tb, ta
    if not found:
        return SearchOutcome(None, it, ta.n + tb.n, False)

    def route(i_start: int, i_goal: int) -> list[Point]:
        # The meeting point is in both trees; keep it once.
        return t_start.branch(i_start)[::-1] + t_goal.branch(i_goal)[1:]

    first = route(found[0][1], found[0][2])
    best = sorted(found)[: max(1, keep)]
    return SearchOutcome(first, it, ta.n + tb.n, False, [route(i, j) for _, i, j in best])


def rrt(
    checker: GridChecker,
    start: Point,
    goal: Point,
    *,
    step: float,
    max_iterations: int,
    goal_bias: float,
    rng: np.random.Generator,
    deadline: float = math.inf,
) -> SearchOutcome:
    """Single-tree RRT with goal bias; done when a new node sees the goal within one step."""
    tree = _Tree(start)
    sampler = _Sampler(rng, checker.width, checker.height)
    it = 0
    for it in range(1, max_iterations + 1):
        if it % 64 == 0 and time.perf_counter() > deadline:
            return SearchOutcome(None, it, tree.n, True)
        x, y, u = sampler.next()
        target = goal if u < goal_bias else (x, y)
        new = _extend(tree, checker, target, step)
        if new is None:
            continue
        p = tree.point(new)
        if math.hypot(goal[0] - p[0], goal[1] - p[1]) <= step and checker.segment_free(
            p[0], p[1], goal[0], goal[1]
        ):
            end = new if p == goal else tree.add(goal, new)
            return SearchOutcome(tree.branch(end)[::-1], it, tree.n, False)
    return SearchOutcome(None, it, tree.n, False)
