"""Frontiers on the SLAM map, and the choice of the next one to explore.

Frontier-based exploration (B. Yamauchi, "A frontier-based approach for autonomous
exploration", CIRA 1997; as ROS's explore_lite does it): a frontier is a connected run of known
free cells next to unknown ones; driving to it reveals what lies beyond. For a slow, long robot
that turns with a metre's radius the choice weighs three things:

* **what it would reveal**: the unknown area a LiDAR at the frontier could see within its
  useful range (m²), the visibility-aware information gain of next-best-view exploration
  (H. González-Baños, J.-C. Latombe, "Navigation strategies for exploring indoor
  environments", IJRR 21(10-11), 2002; A. Bircher et al., "Receding horizon 'next-best-view'
  planner for 3D exploration", ICRA 2016): rays cast over the search grid from the frontier's
  cell, each stopping at the first occupied cell (and between two diagonally touching ones),
  count the unknown cells before it once each; the space beyond the map's edge is unknown too.
  It stays an estimate: unknown cells do not stop a ray, so walls the map has not seen yet do
  not either;
* **what it costs to get there**: the geodesic length (m) over known free cells that keep the
  body's clearance, from the robot to the frontier's goal point, plus the turn the robot must
  make first (the direction of that route's first ``turn_lookahead_m`` against the heading),
  counted as the arc a turn of ``turn_radius_m`` drives;
* **whether it can get there at all**: only frontiers whose goal lies in the robot's own
  connected region of clear cells count, and goals the planner failed on are put aside
  (``excluded``) by the caller.

The utility is ``gain_weight · gain − cost`` and the best frontier wins. Everything here is pure
numpy/scipy over an :class:`~onboard.datatypes.OccupancyView`, on a grid coarsened to
``cell_m`` so that a 50 m × 50 m map costs tens of milliseconds (``bench/exploration.py``).
Frames: world metres; the view's cells ``[iy, ix]``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field
from scipy import ndimage
from scipy.sparse import csgraph, csr_matrix

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView, wrap_angle

__all__ = ["ExploreParams", "Frontier", "FrontierChoice", "find_frontiers"]

BoolArray = npt.NDArray[np.bool_]


class ExploreParams(BaseModel):
    """How frontiers are found and weighed (units in the names)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    cell_m: float = Field(0.1, gt=0.0, le=1.0, description="the coarse grid the search runs on")
    clearance_m: float = Field(
        0.3, ge=0.0, le=2.0, description="a goal and the route to it keep this from walls"
    )
    min_frontier_m: float = Field(
        0.4, gt=0.0, description="frontiers shorter than this are ignored (gaps, noise)"
    )
    sensor_range_m: float = Field(
        4.0, gt=0.0, le=25.0, description="the range within which a frontier's gain is counted"
    )
    gain_weight: float = Field(
        0.5, ge=0.0, description="metres of route one m² of unknown area is worth"
    )
    turn_radius_m: float = Field(1.0, gt=0.0, description="the robot's turning radius")
    turn_lookahead_m: float = Field(1.0, gt=0.0, description="the route's first stretch")
    exclusion_radius_m: float = Field(
        0.6, gt=0.0, description="an excluded goal puts aside frontiers within this of it"
    )
    max_route_m: float = Field(
        500.0, gt=0.0, description="frontiers farther than this along the route are ignored"
    )


@dataclass(frozen=True, slots=True)
class Frontier:
    """A frontier: its cells' centroid and extent, the point to drive to, and its figures."""

    centroid: tuple[float, float]  # world m
    goal: tuple[float, float]  # the reachable clear point nearest the frontier, world m
    length_m: float  # cells × cell size
    gain_m2: float  # unknown area a LiDAR at the frontier could see within sensor_range_m
    route_m: float  # geodesic length from the robot to the goal
    turn_rad: float  # the first turn: route direction against the heading, absolute
    utility: float


@dataclass(frozen=True, slots=True)
class FrontierChoice:
    """The frontiers found (best first) and the reason when there is none to go to."""

    frontiers: tuple[Frontier, ...]
    reason: str  # "" when frontiers is not empty: "no_frontier", "unreachable", "robot_blocked"

    @property
    def best(self) -> Frontier | None:
        return self.frontiers[0] if self.frontiers else None


def _coarsen(view: OccupancyView, cell_m: float) -> tuple[npt.NDArray[np.int8], float]:
    """The view on cells of about ``cell_m``: a coarse cell is occupied if any fine cell is,
    else free if any is free, else unknown."""
    k = max(1, round(cell_m / view.resolution_m))
    if k == 1:
        return view.cells, view.resolution_m
    rows, cols = view.shape
    r, c = -(-rows // k) * k, -(-cols // k) * k
    padded = np.full((r, c), CELL_UNKNOWN, dtype=np.int8)
    padded[:rows, :cols] = view.cells
    # CELL_OCCUPIED > CELL_FREE > CELL_UNKNOWN: the block's maximum is the rule above.
    assert CELL_OCCUPIED > CELL_FREE > CELL_UNKNOWN
    return padded.reshape(r // k, k, c // k, k).max(axis=(1, 3)), view.resolution_m * k


def _known_crop(view: OccupancyView) -> OccupancyView:
    """The view cut to the box of its known cells (and two cells round it): unknown space
    far from anything known plays no part, and a SLAM grid is mostly that."""
    known_rows = np.flatnonzero((view.cells != CELL_UNKNOWN).any(axis=1))
    if known_rows.size == 0:
        return view
    known_cols = np.flatnonzero((view.cells != CELL_UNKNOWN).any(axis=0))
    rows, cols = view.shape
    y0, y1 = max(0, int(known_rows[0]) - 2), min(rows, int(known_rows[-1]) + 3)
    x0, x1 = max(0, int(known_cols[0]) - 2), min(cols, int(known_cols[-1]) + 3)
    if (y0, x0, y1, x1) == (0, 0, rows, cols):
        return view
    res = view.resolution_m
    return OccupancyView(
        cells=view.cells[y0:y1, x0:x1],
        resolution_m=res,
        origin_x_m=view.origin_x_m + x0 * res,
        origin_y_m=view.origin_y_m + y0 * res,
        version=view.version,
    )


def _grid_graph(
    mask: BoolArray, res: float
) -> tuple[csr_matrix, npt.NDArray[np.int64], npt.NDArray[np.int64]]:
    """An 8-connected graph over the True cells of ``mask``, edges weighted by length (m).
    Returns it, the node of each cell (-1 outside the mask) and the flat cell of each node."""
    index = np.full(mask.shape, -1, dtype=np.int64)
    nodes = np.flatnonzero(mask)
    index.flat[nodes] = np.arange(nodes.size)
    rows, cols = mask.shape
    src, dst, wts = [], [], []
    for dy, dx in ((0, 1), (1, 0), (1, 1), (1, -1)):
        ya, yb = slice(0, rows - dy), slice(dy, rows)
        xa, xb = slice(max(0, -dx), cols - max(0, dx)), slice(max(0, dx), cols + min(0, dx))
        both = mask[ya, xa] & mask[yb, xb]
        src.append(index[ya, xa][both])
        dst.append(index[yb, xb][both])
        wts.append(np.full(int(both.sum()), res * math.hypot(dx, dy)))
    s, d, w = np.concatenate(src), np.concatenate(dst), np.concatenate(wts)
    graph = csr_matrix(
        (np.concatenate([w, w]), (np.concatenate([s, d]), np.concatenate([d, s]))),
        shape=(nodes.size, nodes.size),
    )
    return graph, index, nodes


def find_frontiers(
    view: OccupancyView,
    robot_xy: tuple[float, float],
    robot_yaw_rad: float,
    params: ExploreParams,
    excluded: Sequence[tuple[float, float]] = (),
) -> FrontierChoice:
    """Every frontier the robot can reach, best first (see the module docstring)."""
    view = _known_crop(view)
    cells, res = _coarsen(view, params.cell_m)
    free = cells == CELL_FREE
    unknown = cells == CELL_UNKNOWN
    occupied = cells == CELL_OCCUPIED
    # Free cells with an unknown 4-neighbour (the grid's edge counts as unknown).
    cross = ndimage.generate_binary_structure(2, 1)
    frontier = free & ndimage.binary_dilation(unknown, cross, border_value=1)
    labels, count = ndimage.label(frontier, ndimage.generate_binary_structure(2, 2))
    if count == 0:
        return FrontierChoice((), "no_frontier")
    sizes = np.bincount(labels.ravel(), minlength=count + 1)
    min_cells = max(1, math.ceil(params.min_frontier_m / res))
    keep = np.flatnonzero(sizes >= min_cells)
    keep = keep[keep > 0]
    if keep.size == 0:
        return FrontierChoice((), "no_frontier")
    # Where the body fits: known free cells at least clearance_m from any occupied cell.
    r = math.ceil(params.clearance_m / res - 1e-9)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    reach = (dx * dx + dy * dy) * res * res < params.clearance_m**2
    clear = free & ~ndimage.binary_dilation(occupied, reach)
    ox, oy = view.origin_x_m, view.origin_y_m
    rx = math.floor((robot_xy[0] - ox) / res)
    ry = math.floor((robot_xy[1] - oy) / res)
    rows, cols = cells.shape
    if not (0 <= rx < cols and 0 <= ry < rows):
        return FrontierChoice((), "robot_blocked")
    start = _nearest_true(clear, rx, ry, max_cells=max(2, math.ceil(0.5 / res)))
    if start is None:
        return FrontierChoice((), "robot_blocked")
    region, _ = ndimage.label(clear, ndimage.generate_binary_structure(2, 2))
    mine = region == region[start[1], start[0]]
    graph, index, nodes = _grid_graph(mine, res)
    boxes = ndimage.find_objects(labels)
    dist, pred = csgraph.dijkstra(
        graph, directed=False, indices=int(index[start[1], start[0]]), return_predecessors=True
    )
    # Gain: what a LiDAR at each frontier's cell could see (the module docstring).
    sight = _Sight(occupied, unknown, _ray_template(max(1, int(params.sensor_range_m / res))))
    # The goal of a frontier: the reachable cell nearest to it, within the clearance and the
    # frontier's least length (farther, it lies beyond a gap the body does not fit through).
    near_cells = math.ceil((params.clearance_m + params.min_frontier_m) / res) + 2
    out: list[Frontier] = []
    for lab in keep:
        box = boxes[lab - 1]
        assert box is not None
        ys, xs = np.nonzero(labels[box] == lab)
        ys, xs = ys + box[0].start, xs + box[1].start
        cy, cx = float(ys.mean()), float(xs.mean())
        # the frontier cell nearest the centroid stands for the frontier
        k = int(np.argmin((ys - cy) ** 2 + (xs - cx) ** 2))
        fy, fx = int(ys[k]), int(xs[k])
        nearest = _nearest_true(mine, fx, fy, near_cells)
        if nearest is None:
            continue
        gx, gy = nearest
        node = int(index[gy, gx])
        route = float(dist[node]) if node >= 0 else math.inf
        if not math.isfinite(route) or route > params.max_route_m:
            continue
        goal = (ox + (gx + 0.5) * res, oy + (gy + 0.5) * res)
        if any(math.dist(goal, e) <= params.exclusion_radius_m for e in excluded):
            continue
        gain = sight.unknown_seen(fx, fy) * res * res
        turn = _first_turn(
            pred, node, nodes, cols, res, start, robot_yaw_rad, params.turn_lookahead_m
        )
        cost = route + params.turn_radius_m * turn
        out.append(
            Frontier(
                centroid=(ox + (cx + 0.5) * res, oy + (cy + 0.5) * res),
                goal=goal,
                length_m=float(sizes[lab]) * res,
                gain_m2=gain,
                route_m=route,
                turn_rad=turn,
                utility=params.gain_weight * gain - cost,
            )
        )
    if not out:
        return FrontierChoice((), "unreachable")
    out.sort(key=lambda f: -f.utility)
    return FrontierChoice(tuple(out), "")


@dataclass(frozen=True, slots=True)
class _RayTemplate:
    """Rays from a cell's centre to ``r_cells`` (cell units), as cell offsets ``(dy, dx)``.

    Neighbouring rays are at most a cell apart at full range and a ray's samples half a cell
    apart, so the rays sample nearly every cell within range (all 5025 at 40 cells, all but 2
    of 20081 at 80) and a sample's cell differs from the one before by at most one row and
    one column."""

    cell: npt.NDArray[np.int64]  # (2, rays, samples): the offset of each sample's cell
    side_a: npt.NDArray[np.int64]  # (2, rays, samples): on a diagonal step, the two cells
    side_b: npt.NDArray[np.int64]  # the step passes between; else the sample's own cell
    counted: BoolArray  # (rays, samples): the sample's cell lies within range
    offsets: npt.NDArray[np.int64]  # (2, cells): each distinct cell a sample falls in
    which: npt.NDArray[np.int64]  # (rays, samples): index of the sample's cell in offsets


@functools.lru_cache(maxsize=4)
def _ray_template(r_cells: int) -> _RayTemplate:
    n_rays = math.ceil(2.0 * math.pi * r_cells)
    n_samples = 2 * r_cells + 1
    theta = np.arange(n_rays) * (2.0 * math.pi / n_rays)
    t = np.linspace(0.0, float(r_cells), n_samples)
    # from the centre (0.5, 0.5) of cell (0, 0)
    dy = np.floor(0.5 + np.outer(np.sin(theta), t)).astype(np.int64)
    dx = np.floor(0.5 + np.outer(np.cos(theta), t)).astype(np.int64)
    prev_y = np.concatenate([dy[:, :1], dy[:, :-1]], axis=1)
    prev_x = np.concatenate([dx[:, :1], dx[:, :-1]], axis=1)
    diagonal = (dy != prev_y) & (dx != prev_x)
    side_a = np.stack([np.where(diagonal, prev_y, dy), dx])
    side_b = np.stack([dy, np.where(diagonal, prev_x, dx)])
    counted = dy * dy + dx * dx <= r_cells * r_cells
    flat = (dy + r_cells) * (2 * r_cells + 1) + (dx + r_cells)
    distinct, which = np.unique(flat, return_inverse=True)
    oy, ox = np.divmod(distinct, 2 * r_cells + 1)
    return _RayTemplate(
        cell=np.stack([dy, dx]),
        side_a=side_a,
        side_b=side_b,
        counted=counted,
        offsets=np.stack([oy - r_cells, ox - r_cells]),
        which=which.reshape(dy.shape),
    )


class _Sight:
    """What a LiDAR at a cell of the search grid could see of its unknown cells.

    The grids are padded by the rays' range, occupied with False and unknown with True (the
    space beyond the map is unknown), so that a ray's cells are one flat gather per cell."""

    def __init__(self, occupied: BoolArray, unknown: BoolArray, rays: _RayTemplate) -> None:
        pad = int(np.abs(rays.cell).max()) + 1
        self._pad = pad
        self._width = occupied.shape[1] + 2 * pad
        self._occupied = np.pad(occupied, pad, constant_values=False).ravel()
        self._unknown = np.pad(unknown, pad, constant_values=True).ravel()
        self._cell = self._flat(rays.cell)
        self._side_a = self._flat(rays.side_a)
        self._side_b = self._flat(rays.side_b)
        self._offsets = self._flat(rays.offsets)
        self._counted = rays.counted
        self._which = rays.which

    def _flat(self, yx: npt.NDArray[np.int64]) -> npt.NDArray[np.int64]:
        flat: npt.NDArray[np.int64] = yx[0] * self._width + yx[1]
        return flat

    def unknown_seen(self, x: int, y: int) -> int:
        """The unknown cells within range that the rays from cell (x, y) reach, each ray
        stopped at its first occupied cell or between two diagonally touching ones."""
        base = (y + self._pad) * self._width + (x + self._pad)
        occ = self._occupied
        stop = occ[base + self._cell] | (occ[base + self._side_a] & occ[base + self._side_b])
        seen = np.zeros(self._offsets.size, dtype=np.bool_)
        seen[self._which[~np.logical_or.accumulate(stop, axis=1) & self._counted]] = True
        return int(np.count_nonzero(self._unknown[base + self._offsets[seen]]))


def _nearest_true(mask: BoolArray, x: int, y: int, max_cells: int) -> tuple[int, int] | None:
    """The True cell of ``mask`` nearest (x, y) within ``max_cells``, or None."""
    rows, cols = mask.shape
    y0, y1 = max(0, y - max_cells), min(rows, y + max_cells + 1)
    x0, x1 = max(0, x - max_cells), min(cols, x + max_cells + 1)
    ys, xs = np.nonzero(mask[y0:y1, x0:x1])
    if ys.size == 0:
        return None
    k = int(np.argmin((ys + y0 - y) ** 2 + (xs + x0 - x) ** 2))
    return int(xs[k] + x0), int(ys[k] + y0)


def _first_turn(
    pred: npt.NDArray[np.int32],
    node: int,
    nodes: npt.NDArray[np.int64],
    cols: int,
    res: float,
    start: tuple[int, int],
    yaw_rad: float,
    lookahead_m: float,
) -> float:
    """|heading change| to the point of the route ``lookahead_m`` from the start (rad)."""
    chain = [node]
    while chain[-1] >= 0 and pred[chain[-1]] >= 0:
        chain.append(int(pred[chain[-1]]))
    if len(chain) < 2:
        return 0.0
    sx, sy = start
    cx, cy = sx, sy
    for n in reversed(chain[:-1]):
        cell = int(nodes[n])
        cy, cx = divmod(cell, cols)
        if math.hypot(cx - sx, cy - sy) * res >= lookahead_m:
            break
    heading = math.atan2(cy - sy, cx - sx)
    return abs(wrap_angle(heading - yaw_rad))
