"""Route search: the tree search followed by shortcutting and string pulling, in cell units.

Shared by ``Planner`` (on the costmap) and ``plan_on_grid`` (on a caller's grid).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from onboard.planning.collision import GridChecker
from onboard.planning.rrt import Point, rrt, rrt_connect
from onboard.planning.simplify import (
    greedy_shortcut,
    polyline_length,
    pull_taut,
    random_shortcuts,
)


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
) -> RouteOutcome:
    """Search and simplify; start and goal must already be known to be free.

    RRT-Connect keeps searching for ``extra_fraction`` of its first solution's iterations;
    the ``candidates`` shortest connections are shortcut and the shortest result is pulled
    taut. Single-tree RRT returns its first solution.
    """
    if checker.segment_free(start[0], start[1], goal[0], goal[1]):
        return RouteOutcome([start, goal], 0, 2, False)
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
    pts = min((greedy_shortcut(checker, c) for c in raw), key=polyline_length)
    pts = random_shortcuts(checker, pts, random_shortcuts_n, rng)
    pts = pull_taut(checker, pts, pull_passes)
    pts[0], pts[-1] = start, goal
    return RouteOutcome(pts, found.iterations, found.nodes, False)
