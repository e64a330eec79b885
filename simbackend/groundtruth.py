"""The true occupancy map of a scene, for planner tests and for scoring SLAM maps.

:func:`occupancy_view` rasterises a :class:`~simbackend.scenes.Scene`'s obstacles (and its
walls, as a one-cell-or-thicker border of occupied cells just outside the arena) into an
:class:`onboard.datatypes.OccupancyView`: a cell is occupied when its centre lies inside an
obstacle's footprint, free otherwise. The moving target is not part of the map. Frames: world,
metres; the grid's lower-left corner is at (-border, -border).
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, OccupancyView
from simbackend.scenes import BoxObstacle, Scene

BoolArray = npt.NDArray[np.bool_]


def obstacle_mask(scene: Scene, xs_m: npt.ArrayLike, ys_m: npt.ArrayLike) -> BoolArray:
    """Whether each floor point (world, metres; broadcast arrays) lies inside an obstacle."""
    x = np.asarray(xs_m, dtype=np.float64)
    y = np.asarray(ys_m, dtype=np.float64)
    mask = np.zeros(np.broadcast(x, y).shape, dtype=bool)
    for obs in scene.obstacles:
        dx, dy = x - obs.center[0], y - obs.center[1]
        if isinstance(obs, BoxObstacle):
            c, s = math.cos(math.radians(obs.yaw_deg)), math.sin(math.radians(obs.yaw_deg))
            lx, ly = c * dx + s * dy, -s * dx + c * dy
            mask |= (np.abs(lx) <= obs.size[0] / 2.0) & (np.abs(ly) <= obs.size[1] / 2.0)
        else:
            mask |= dx * dx + dy * dy <= obs.radius * obs.radius
    return mask


def occupancy_view(scene: Scene, resolution_m: float = 0.05) -> OccupancyView:
    """The scene's true occupancy grid at ``resolution_m`` (metres per cell).

    The grid covers the arena plus a border of the wall thickness (at least one cell) on each
    side; with ``arena.walls`` the border is occupied, without it free.
    """
    if not (math.isfinite(resolution_m) and resolution_m > 0.0):
        raise ValueError("resolution_m must be a positive finite number")
    arena = scene.arena
    border = max(arena.wall_thickness_m, resolution_m)
    sx, sy = arena.size_m
    cols = math.ceil((sx + 2.0 * border) / resolution_m)
    rows = math.ceil((sy + 2.0 * border) / resolution_m)
    xs = -border + (np.arange(cols) + 0.5) * resolution_m
    ys = -border + (np.arange(rows) + 0.5) * resolution_m
    gx, gy = np.meshgrid(xs, ys)  # [iy, ix]
    occupied = obstacle_mask(scene, gx, gy)
    if arena.walls:
        occupied |= (gx < 0.0) | (gx > sx) | (gy < 0.0) | (gy > sy)
    cells = np.where(occupied, CELL_OCCUPIED, CELL_FREE).astype(np.int8)
    return OccupancyView(
        cells=cells, resolution_m=resolution_m, origin_x_m=-border, origin_y_m=-border
    )
