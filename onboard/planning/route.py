"""Route search: the lattice or tree search, then shortcutting and string pulling, in cell units.

Shared by ``Planner`` (on the costmap) and ``plan_on_grid`` (on a caller's grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.planning.collision import GridChecker
from onboard.planning.lattice import Lattice
from onboard.planning.rrt import Point, rrt, rrt_connect
from onboard.planning.simplify import (
    greedy_shortcut,
    polyline_length,
    pull_taut,
    random_shortcuts,
)

_LATTICE_SHORTCUTS = 10  # random shortcuts at most, on a lattice route
_LATTICE_BISECTIONS = 6  # string pulling's slides and cuts to 1/64 on a lattice route


@dataclass(frozen=True, slots=True)
class RouteOutcome:
    """A collision-free polyline (cell units) from start to goal, or ``None``, with counts."""

    points: list[Point] | None
    iterations: int
    nodes: int
    timed_out: bool


def find_route(
    checker: GridChecker,
    start: Point,
    goal: Point,
    *,
    algorithm: str,
    step_cells: float,
    max_iterations: int,
    goal_bias: float,
    random_shortcuts_n: int,
    pull_passes: int,
    rng: np.random.Generator,
    deadline: float = math.inf,
    extra_fraction: float = 0.5,
    candidates: int = 4,
    lattice: Lattice | None = None,
    lattice_pull_passes: int = 2,
    fallback: bool = True,
) -> RouteOutcome:
    """Search and simplify; start and goal must already be known to be free.

    ``algorithm``: "lattice" (the shortest path on ``lattice``, which must be built from
    ``checker``'s grid or one with more blocked cells; RRT-Connect where it finds none),
    "rrt_connect" or "rrt". RRT-Connect keeps searching for ``extra_fraction`` of its first
    solution's iterations; the ``candidates`` shortest connections are shortcut and the
    shortest result is pulled taut. Single-tree RRT returns its first solution. A lattice
    route starts within a few percent of taut, so it gets ``lattice_pull_passes`` passes of
    string pulling instead of ``pull_passes``, at most ``_LATTICE_SHORTCUTS`` random shortcuts
    and slides found to 1/64 instead of 1/1024 (on the maps of bench/planning.py: median
    1.001-1.002 x optimal; 6 passes, 40 shortcuts and 1/1024 give 1.000-1.002 at 1.5-2 x the
    time). ``fallback=False``: no
    RRT-Connect where the lattice has no route (the answer is then "no route").
    """
    if checker.segment_free(start[0], start[1], goal[0], goal[1]):
        return RouteOutcome([start, goal], 0, 2, False)
    if algorithm == "lattice":
        if lattice is None:
            raise ValueError("the lattice algorithm needs a lattice")
        coarse = lattice.route(checker, start, goal)
        if coarse is not None:
            pts = _shorten(
                checker,
                [coarse],
                min(random_shortcuts_n, _LATTICE_SHORTCUTS),
                lattice_pull_passes,
                rng,
                _LATTICE_BISECTIONS,
                gallop=True,
            )
            return RouteOutcome(pts, 0, len(coarse), False)
        if not fallback:
            return RouteOutcome(None, 0, 0, False)
        algorithm = "rrt_connect"
    if algorithm == "rrt_connect":
        found = rrt_connect(
            checker,
            start,
            goal,
            step=step_cells,
            max_iterations=max_iterations,
            goal_bias=goal_bias,
            rng=rng,
            deadline=deadline,
            extra_fraction=extra_fraction,
            keep=candidates,
        )
    else:
        found = rrt(
            checker,
            start,
            goal,
            step=step_cells,
            max_iterations=max_iterations,
            goal_bias=goal_bias,
            rng=rng,
            deadline=deadline,
        )
    if found.points is None:
        return RouteOutcome(None, found.iterations, found.nodes, found.timed_out)
    raw = found.candidates or [found.points]
    pts = _shorten(checker, raw, random_shortcuts_n, pull_passes, rng)
    return RouteOutcome(pts, found.iterations, found.nodes, False)


def _shorten(
    checker: GridChecker,
    raw: list[list[Point]],
    random_shortcuts_n: int,
    pull_passes: int,
    rng: np.random.Generator,
    bisections: int = 10,
    gallop: bool = False,
) -> list[Point]:
    start, goal = raw[0][0], raw[0][-1]
    pts = min((greedy_shortcut(checker, c, gallop) for c in raw), key=polyline_length)
    pts = random_shortcuts(checker, pts, random_shortcuts_n, rng)
    pts = pull_taut(checker, pts, pull_passes, bisections)
    pts[0], pts[-1] = start, goal
    return pts
