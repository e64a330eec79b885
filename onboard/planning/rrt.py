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
    """Nodes in growable arrays, so the nearest-node query is one vectorised pass."""

    def __init__(self, root: Point, capacity: int = 1024) -> None:
        self.xs = np.empty(capacity)
        self.ys = np.empty(capacity)
        self.parent: list[int] = []
        self.n = 0
        self.add(root, -1)

    def add(self, p: Point, parent: int) -> int:
        if self.n == self.xs.shape[0]:
            self.xs = np.concatenate([self.xs, np.empty(self.n)])
            self.ys = np.concatenate([self.ys, np.empty(self.n)])
        self.xs[self.n], self.ys[self.n] = p
        self.parent.append(parent)
        self.n += 1
        return self.n - 1

    def point(self, i: int) -> Point:
        return float(self.xs[i]), float(self.ys[i])

    def nearest(self, p: Point) -> int:
        n = self.n
        d = (self.xs[:n] - p[0]) ** 2 + (self.ys[:n] - p[1]) ** 2
        return int(np.argmin(d))

    def branch(self, i: int) -> list[Point]:
        """Points from node ``i`` back to the root."""
        out: list[Point] = []
        while i >= 0:
            out.append(self.point(i))
            i = self.parent[i]
        return out


class _Sampler:
    """Uniform samples over the grid, drawn in blocks for speed."""

    def __init__(self, rng: np.random.Generator, width: int, height: int) -> None:
        self._rng = rng
        self._scale = np.array([width, height], dtype=np.float64)
        self._block = np.empty((0, 3))
        self._i = 0

    def next(self) -> tuple[float, float, float]:
        """(x, y, u): a uniform point and a uniform number in [0, 1) for the goal bias."""
        if self._i >= self._block.shape[0]:
            raw = self._rng.random((512, 3))
            raw[:, :2] *= self._scale
            self._block = raw
            self._i = 0
        row = self._block[self._i]
        self._i += 1
        return float(row[0]), float(row[1]), float(row[2])


def _steer(a: Point, b: Point, step: float) -> Point:
    dx, dy = b[0] - a[0], b[1] - a[1]
    d = math.hypot(dx, dy)
    if d <= step:
        return b
    return a[0] + dx * step / d, a[1] + dy * step / d


def _extend(tree: _Tree, checker: GridChecker, target: Point, step: float) -> int | None:
    """One RRT step from the nearest node toward ``target``: the new node, or None if blocked."""
    near = tree.nearest(target)
    a = tree.point(near)
    b = _steer(a, target, step)
    if b == a or not checker.segment_free(a[0], a[1], b[0], b[1]):
        return None
    return tree.add(b, near)


def _connect(tree: _Tree, checker: GridChecker, target: Point, step: float) -> tuple[int, bool]:
    """Grow ``tree`` straight toward ``target`` as far as it is free (nodes every ``step``).

    Returns (last node, reached). One exact traversal finds how far the straight line is free.
    """
    near = tree.nearest(target)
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
) -> SearchOutcome:
    """Bidirectional RRT-Connect: extend one tree toward a sample, connect the other to it.

    With ``extra_fraction`` > 0 the search goes on for that fraction of the iterations the
    first connection took (at least 32) and returns every connection found, so the caller can
    pick the shortest route class (through another door, round the other side of a box).
    """
    ta, tb = _Tree(start), _Tree(goal)
    a_is_start = True
    sampler = _Sampler(rng, checker.width, checker.height)
    found: list[list[Point]] = []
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
                from_a = ta.branch(new)[::-1]
                from_b = tb.branch(last)[1:]  # the meeting point is already in from_a
                pts = from_a + from_b
                found.append(pts if a_is_start else pts[::-1])
                if len(found) == 1:
                    stop_at = min(max_iterations, it + max(32, math.ceil(it * extra_fraction)))
                    if extra_fraction <= 0.0:
                        break
        ta, tb = tb, ta
        a_is_start = not a_is_start
    if not found:
        return SearchOutcome(None, it, ta.n + tb.n, False)
    return SearchOutcome(found[0], it, ta.n + tb.n, False, found)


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
