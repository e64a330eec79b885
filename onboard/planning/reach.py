"""Whether the map already shows a goal to be unreachable: the check behind ``goal_rejected``.

A goal is plainly unreachable when no route of the body's centre line joins the robot to it in
the current map even with no margin at all. The cells whose centre is at least the body's
half-width from the edge of every obstacle cell (half a cell nearer than its centre; the
planner asks for its margin on top, :mod:`onboard.planning.costmap`) fall into 4-connected
regions (``scipy.ndimage.label``), and robot and goal sit in different ones. Obstacles are the
occupied cells, and the unknown cells too when ``unknown_is_free`` is off, as for the planner.
The regions are found on the known part of the map grown by a ring of two cells: with unknown
space free the ring joins every region that reaches into the unknown, as the unknown does for
the planner.

The answer is None (no judgement: the planner decides) when the robot itself stands where the
body does not fit (next to a wall; the planner carves its way out) or either point is off the
map; True or False otherwise. It costs one distance transform and one labelling of the known
window (about 1 ms for a 10 m x 10 m room at 0.05 m).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from onboard.datatypes import CELL_FREE, CELL_UNKNOWN, OccupancyView
from onboard.planning.costmap import known_box

RING_CELLS = 2


def reachable(
    view: OccupancyView,
    start_xy_m: tuple[float, float],
    goal_xy_m: tuple[float, float],
    *,
    body_half_width_m: float,
    unknown_is_free: bool,
) -> bool | None:
    """True / False: robot and goal are / are not joined in the map; None: no judgement."""
    if not (view.contains(*start_xy_m) and view.contains(*goal_xy_m)):
        return None
    rows, cols = view.shape
    sx, sy = view.world_to_cell(*start_xy_m)
    gx, gy = view.world_to_cell(*goal_xy_m)
    box = known_box(view)
    if box is None:
        return True  # nothing mapped: nothing in the way
    iy0, iy1, ix0, ix1 = box
    iy0, ix0 = max(0, min(iy0, sy, gy) - RING_CELLS), max(0, min(ix0, sx, gx) - RING_CELLS)
    iy1 = min(rows, max(iy1, sy + 1, gy + 1) + RING_CELLS)
    ix1 = min(cols, max(ix1, sx + 1, gx + 1) + RING_CELLS)
    cells = np.asarray(view.cells)[iy0:iy1, ix0:ix1]
    free = cells == CELL_FREE
    if unknown_is_free:
        free |= cells == CELL_UNKNOWN
    # from each free cell's centre to the nearest obstacle cell's centre, then to its edge
    centres_m = ndimage.distance_transform_edt(free) * view.resolution_m
    passable = centres_m - 0.5 * view.resolution_m >= body_half_width_m
    s = (sy - iy0, sx - ix0)
    g = (gy - iy0, gx - ix0)
    if not passable[s]:
        return None
    if not passable[g]:
        return False
    labels, _ = ndimage.label(passable)
    return bool(labels[s] == labels[g])
