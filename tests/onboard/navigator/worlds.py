"""Small maps and plans for the navigator's tests: a room round the robot at (0, 0) heading
+x, and plans that back up, turn or go straight."""

from __future__ import annotations

import math

import numpy as np

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, OccupancyView, Path
from onboard.planning import PlanResult, PlanStats, PlanStatus


def room(*occupied_m: tuple[float, float]) -> OccupancyView:
    """A free 6 m x 5 m map round the robot at (0, 0) (cells of 0.05 m), with the cells at
    ``occupied_m`` (world, m) occupied."""
    cells = np.full((100, 120), CELL_FREE, dtype=np.int8)
    view = OccupancyView(cells, 0.05, origin_x_m=-3.5, origin_y_m=-2.5)
    for x, y in occupied_m:
        ix, iy = view.world_to_cell(x, y)
        cells[iy, ix] = CELL_OCCUPIED
    return OccupancyView(cells, 0.05, origin_x_m=-3.5, origin_y_m=-2.5)


def turn_back_path() -> Path:
    pts = np.array([[0.0, 0.0], [-1.0, 1.0]])
    curve = np.column_stack([np.linspace(0.0, -1.0, 51), np.linspace(0.0, 1.0, 51)])
    return Path(waypoints=pts, curve=curve)


def squeezable_plan(
    aligned: bool, margin_m: float = 0.15, swing_m: float = 0.15, room_lost_m: float = math.inf
) -> PlanResult:
    """A plan back over the left shoulder with the statistics the back-up decision reads."""
    stats = PlanStats(
        heading_aligned=aligned,
        clearance_margin_m=margin_m,
        turn_swing_m=swing_m,
        outer_room_lost_m=room_lost_m,
    )
    return PlanResult(PlanStatus.OK, path=turn_back_path(), stats=stats)


def left_arc(x0: float, radius_m: float = 1.0) -> Path:
    """A quarter turn to the left from (x0, 0) heading +x: curvature +1 / radius throughout."""
    phi = np.linspace(0.0, math.pi / 2.0, 80)
    curve = np.column_stack([x0 + radius_m * np.sin(phi), radius_m * (1.0 - np.cos(phi))])
    return Path(waypoints=curve[[0, -1]], curve=curve, curvature_per_m=np.full(80, 1.0 / radius_m))


def aligned() -> PlanStats:
    """A plan's statistics that give no reason to back up."""
    return PlanStats(heading_aligned=True, clearance_margin_m=0.15, turn_swing_m=0.15)


def arc_plan(x0: float = 0.0) -> PlanResult:
    return PlanResult(PlanStatus.OK, path=left_arc(x0), stats=aligned())


def straight_then_left(straight_m: float) -> Path:
    """Straight ahead from (0, 0) for ``straight_m``, then a quarter turn to the left."""
    arc = left_arc(straight_m)
    n = round(straight_m / 0.02) + 1
    line = np.column_stack([np.linspace(0.0, straight_m, n), np.zeros(n)])
    return Path(
        waypoints=np.array([[0.0, 0.0], [straight_m + 1.0, 1.0]]),
        curve=np.vstack([line[:-1], arc.curve]),
        curvature_per_m=np.concatenate([np.zeros(n - 1), np.ones(80)]),
    )
