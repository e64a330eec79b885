"""``plan_on_grid``: the planner on a plain, already inflated boolean grid (for benchmarks)."""

from __future__ import annotations

import hashlib
import math
import threading
import time

import numpy as np
import numpy.typing as npt

from onboard.planning.collision import GridChecker
from onboard.planning.lattice import Lattice, lattice_factor
from onboard.planning.route import find_route

_MAX_ITERATIONS = 50000
_STEP_M = 3.0
_EXTRA = 0.5  # RRT-Connect goes on this fraction of its first solution's iterations
_CANDIDATES = 4  # connections shortcut and compared
_LATTICE_CELL_M = 0.1  # on grids of more than 12 000 coarse cells they grow
_CACHE_SIZE = 4  # grids whose checker and lattice are kept (keyed by content, not identity)

_cache: dict[tuple[object, ...], tuple[GridChecker, Lattice]] = {}
_cache_lock = threading.Lock()


def _prepared(grid: npt.NDArray[np.bool_], resolution_m: float) -> tuple[GridChecker, Lattice]:
    """The checker and lattice of ``grid``, reused while a caller plans on the same grid.

    Keyed by a digest of the grid's bits, so an edited grid (even the same array object
    changed in place) gets new ones. Building both costs 5-15 ms on 400 x 400 cells, more than
    a query.
    """
    key = (
        grid.shape,
        float(resolution_m),
        hashlib.blake2b(np.packbits(grid).tobytes(), digest_size=16).digest(),
    )
    with _cache_lock:
        hit = _cache.get(key)
    if hit is not None:
        return hit
    factor = lattice_factor(grid.shape[0], grid.shape[1], resolution_m, _LATTICE_CELL_M)
    made = (GridChecker(grid), Lattice(grid, factor))
    with _cache_lock:
        while len(_cache) >= _CACHE_SIZE:
            del _cache[next(iter(_cache))]
        _cache[key] = made
    return made


def plan_on_grid(
    occupied: npt.NDArray[np.bool_],
    resolution_m: float,
    start: tuple[float, float],
    goal: tuple[float, float],
    *,
    time_budget_s: float = 0.5,
    seed: int = 0,
) -> list[tuple[float, float]] | None:
    """The shortest lattice route (RRT-Connect where it has none), shortcut and pulled taut.

    ``occupied`` is indexed ``[iy, ix]``, already inflated; world (0, 0) is the lower-left
    corner of cell (0, 0) and cells are ``resolution_m`` wide. ``start`` and ``goal`` are world
    points in metres. Returns the waypoints [(x, y), ...] in metres from start to goal, every
    segment clear of every occupied cell (touching one counts as a collision), or ``None``
    when start or goal is blocked or outside the grid or no path is found within
    ``time_budget_s`` (the result is fixed by ``seed`` unless that budget cuts the search).
    See ``onboard.planning.lattice`` for the lattice (0.1 m cells, 0.2 m on 400 x 400).
    """
    grid = np.asarray(occupied, dtype=bool)
    if grid.ndim != 2 or grid.size == 0 or not resolution_m > 0.0:
        return None
    deadline = time.perf_counter() + time_budget_s
    checker, lattice = _prepared(grid, resolution_m)
    s = (start[0] / resolution_m, start[1] / resolution_m)
    g = (goal[0] / resolution_m, goal[1] / resolution_m)
    if not (checker.point_free(*s) and checker.point_free(*g)):
        return None
    out = find_route(
        checker,
        s,
        g,
        algorithm="lattice",
        step_cells=_STEP_M / resolution_m,
        max_iterations=_MAX_ITERATIONS,
        goal_bias=0.05,
        random_shortcuts_n=40,
        pull_passes=6,
        extra_fraction=_EXTRA,
        candidates=_CANDIDATES,
        rng=np.random.default_rng(seed),
        deadline=deadline,
        lattice=lattice,
    )
    if out.points is None:
        return None
    pts = [(u * resolution_m, v * resolution_m) for u, v in out.points]
    pts[0], pts[-1] = (float(start[0]), float(start[1])), (float(goal[0]), float(goal[1]))
    return pts if all(math.isfinite(c) for p in pts for c in p) else None
