"""How well an exploration saw a scene: coverage and map accuracy against the ground truth.

* **Reachable area**: the true free cells whose distance to every obstacle is at least the
  body's clearance (the planner's inflation, body half-width plus margin) and that are connected
  to the start: where the robot's centre could go.
* **Coverage**: the share of the reachable area that the SLAM map marks known and free.
* **Walls within reach**: the faces of the true obstacles (occupied cells beside a free one)
  within the clearance plus two cells of the reachable area: what the robot could have seen
  up close.
* **Map accuracy**: the share of those that the SLAM map marks occupied within one cell.

The SLAM map's frame is the world's (the service starts at the scene's start pose), so cells
are compared where they lie; a map that drifted scores lower on both. Pure numpy/scipy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from simbackend.groundtruth import occupancy_view
from simbackend.scenes import Scene

__all__ = ["ExplorationTruth", "coverage_and_accuracy"]

BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class ExplorationTruth:
    """The scene's reachable area and walls within reach, on the truth's grid."""

    grid: OccupancyView
    reachable: BoolArray
    walls: BoolArray

    @classmethod
    def of(cls, scene: Scene, clearance_m: float, resolution_m: float = 0.05) -> ExplorationTruth:
        grid = occupancy_view(scene, resolution_m)
        occupied = grid.cells == CELL_OCCUPIED
        clear = ndimage.distance_transform_edt(~occupied) * resolution_m >= clearance_m
        labels, _ = ndimage.label(clear, ndimage.generate_binary_structure(2, 2))
        sx, sy = grid.world_to_cell(scene.start.x, scene.start.y)
        reachable = np.zeros_like(clear)
        rows, cols = grid.shape
        if 0 <= sx < cols and 0 <= sy < rows:
            # the start itself may lie a little nearer an obstacle than the clearance
            window = labels[max(0, sy - 10) : sy + 11, max(0, sx - 10) : sx + 11]
            near = window[window > 0]
            if near.size:
                reachable = labels == np.bincount(near).argmax()
        reach_m = ndimage.distance_transform_edt(~reachable) * resolution_m
        # the faces: occupied cells beside a free one (a LiDAR sees a wall's face, not its
        # depth; which side of a cell border a hit lands on is up to the beam's noise)
        face = occupied & ndimage.binary_dilation(
            ~occupied, ndimage.generate_binary_structure(2, 1)
        )
        walls = face & (reach_m <= clearance_m + 2.0 * resolution_m)
        return cls(grid, reachable, walls)

    @property
    def reachable_m2(self) -> float:
        return float(self.reachable.sum()) * self.grid.resolution_m**2


def _lookup(view: OccupancyView, grid: OccupancyView) -> npt.NDArray[np.int8]:
    """The SLAM view's cell at each truth cell's centre (unknown outside it)."""
    rows, cols = grid.shape
    xs = grid.origin_x_m + (np.arange(cols) + 0.5) * grid.resolution_m
    ys = grid.origin_y_m + (np.arange(rows) + 0.5) * grid.resolution_m
    ix = np.floor((xs - view.origin_x_m) / view.resolution_m).astype(np.int64)
    iy = np.floor((ys - view.origin_y_m) / view.resolution_m).astype(np.int64)
    vr, vc = view.shape
    ok_x = (ix >= 0) & (ix < vc)
    ok_y = (iy >= 0) & (iy < vr)
    out = np.full((rows, cols), CELL_UNKNOWN, dtype=np.int8)
    sub = view.cells[np.ix_(iy[ok_y], ix[ok_x])]
    out[np.ix_(np.flatnonzero(ok_y), np.flatnonzero(ok_x))] = sub
    return out


def coverage_and_accuracy(
    view: OccupancyView | None, truth: ExplorationTruth
) -> tuple[float, float]:
    """(coverage, map accuracy), each in [0, 1] (see the module docstring)."""
    reach = int(truth.reachable.sum())
    walls = int(truth.walls.sum())
    if view is None:
        return 0.0, 0.0
    seen = _lookup(view, truth.grid)
    coverage = float((truth.reachable & (seen == CELL_FREE)).sum()) / reach if reach else math.nan
    mapped = ndimage.binary_dilation(seen == CELL_OCCUPIED, np.ones((3, 3), dtype=bool))
    accuracy = float((truth.walls & mapped).sum()) / walls if walls else math.nan
    return coverage, accuracy
