"""Exploration's decision time per map update, on building-sized maps.

A synthetic building (rooms of 4-6 m off corridors, doors of 1.0-1.4 m, furniture) on a grid of
``--size`` metres at 0.05 m cells, with the part of it beyond ``--seen`` metres of the robot
still unknown, as a map looks halfway through an exploration. Times ``find_frontiers`` on its
default 0.1 m search grid beside the same search on the map's own 0.05 m cells (the peer: what
a search without the coarsening costs), and prints the frontiers each finds::

    .venv/bin/python -m bench.exploration --size 50 --seen 20
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.planning.frontiers import ExploreParams, find_frontiers

RES = 0.05


def building(size_m: float, seed: int) -> npt.NDArray[np.int8]:
    """A grid of rooms off corridors: walls occupied, the rest free."""
    rng = np.random.default_rng(seed)
    n = int(size_m / RES)
    cells = np.full((n, n), CELL_FREE, dtype=np.int8)
    cells[[0, -1], :] = CELL_OCCUPIED
    cells[:, [0, -1]] = CELL_OCCUPIED
    x = 0.0
    while x < size_m - 6.0:
        x += float(rng.uniform(4.0, 6.0))
        ix = int(x / RES)
        cells[:, ix : ix + 2] = CELL_OCCUPIED
        y = 0.0
        while y < size_m - 2.0:
            door = int(float(rng.uniform(1.0, 1.4)) / RES)
            iy = int((y + float(rng.uniform(0.5, 3.0))) / RES)
            cells[iy : iy + door, ix : ix + 2] = CELL_FREE
            y += float(rng.uniform(4.0, 6.0))
            jy = int(y / RES)
            if jy < n - 2:
                cells[jy : jy + 2, ix - int(rng.uniform(3.0, 5.0) / RES) : ix] = CELL_OCCUPIED
    for _ in range(int(size_m * size_m / 20.0)):
        cx, cy = rng.integers(10, n - 10, 2)
        w, h = rng.integers(4, 16, 2)
        cells[cy : cy + h, cx : cx + w] = CELL_OCCUPIED
    return cells


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=float, default=50.0, help="the building's side, m")
    ap.add_argument("--seen", type=float, default=20.0, help="known within this of the robot")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args(argv)
    cells = building(args.size, args.seed)
    n = cells.shape[0]
    robot = (args.size / 2.0 + 0.6, args.size / 2.0 + 0.6)
    yy, xx = np.mgrid[0:n, 0:n]
    far = np.hypot(xx * RES - robot[0], yy * RES - robot[1]) > args.seen
    cells[far] = CELL_UNKNOWN
    cx, cy = int(robot[0] / RES), int(robot[1] / RES)
    cells[cy - 8 : cy + 8, cx - 8 : cx + 8] = CELL_FREE
    view = OccupancyView(cells=cells, resolution_m=RES)
    known = float(np.count_nonzero(cells != CELL_UNKNOWN)) * RES * RES
    print(
        f"{args.size:.0f} m x {args.size:.0f} m building at {RES} m cells, "
        f"{known:.0f} m² known, robot at ({robot[0]:.1f}, {robot[1]:.1f})"
    )
    print(f"{'search grid':<22} {'median ms':>9} {'min ms':>7} {'frontiers':>9}  best goal")
    for label, cell_m in (("ours, 0.1 m", 0.1), ("peer: the map's 0.05 m", RES)):
        params = ExploreParams(cell_m=cell_m)
        times = []
        choice = None
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            choice = find_frontiers(view, robot, 0.0, params)
            times.append(1e3 * (time.perf_counter() - t0))
        assert choice is not None
        best = choice.best
        goal = "none" if best is None else f"({best.goal[0]:.2f}, {best.goal[1]:.2f})"
        print(
            f"{label:<22} {statistics.median(times):9.1f} {min(times):7.1f} "
            f"{len(choice.frontiers):9d}  {goal}",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
