"""SLAM accuracy on the pybullet LiDAR and IMU emulators over a 20 m creeping path.

Run from the repository root:  .venv/bin/python bench/slam_sim.py [--length-m 20] [--seed 0]

The snake creeps along an inward square spiral of left turns (6 m, 6 m, 5 m, ... straights,
1 m radius arcs) in a 12 m x 12 m version of the open arena, driven on ground truth
(simbackend.tracking.ClosedLoop). The RPLIDAR and IMU emulators' bytes are decoded as the
service does and fed to HectorSlam (simbackend.slam_eval). Prints the absolute trajectory
error (RMSE, max; no alignment, the SLAM starts at the true pose) beside the path length, and
the SLAM's CPU time per scan. About 1000 s of simulated time: several minutes of wall time.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from onboard.slam import SlamParams  # noqa: E402
from simbackend.slam_eval import (  # noqa: E402
    SlamEvalParams,
    open_arena,
    run_slam_eval,
    spiral_course,
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--length-m", type=float, default=20.0, help="course length, m")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--resolution-m", type=float, default=None, help="SLAM map cell, m")
    parser.add_argument("--arena-m", type=float, default=12.0, help="arena side, m")
    args = parser.parse_args()
    slam = SlamParams()
    if args.resolution_m is not None:
        slam = SlamParams(map_resolution_m=args.resolution_m)
    scene = open_arena(args.arena_m, (2.0, 1.5))
    params = SlamEvalParams(scene=scene, seed=args.seed, slam=slam)
    t0 = time.perf_counter()
    r = run_slam_eval(spiral_course(args.length_m), params)
    wall = time.perf_counter() - t0
    e = r.errors_m
    sim_s = float(r.stamps_s[-1] - r.stamps_s[0]) if r.stamps_s.size else 0.0
    print(
        f"scene {scene.name}, seed {args.seed}, course {args.length_m:g} m, "
        f"map cells {slam.map_resolution_m:g} m: arrived {r.arrived}, {sim_s:.0f} s simulated "
        f"in {wall:.0f} s wall"
    )
    print(
        f"  true LiDAR path {r.path_length_m:.2f} m (with the gait's sway); "
        f"{r.stamps_s.size} scans, {int(r.match_ok.sum())} matched, {r.map_updates} map updates"
    )
    print(
        f"  ATE RMSE {100 * r.ate_rmse_m:.2f} cm, max {100 * r.ate_max_m:.2f} cm, "
        f"p95 {100 * float(np.percentile(e, 95)):.2f} cm; "
        f"yaw error max {math.degrees(r.yaw_error_max_rad):.2f} deg"
    )
    print(
        f"  SLAM CPU per scan: median {np.median(r.slam_cpu_ms):.2f} ms, "
        f"p95 {np.percentile(r.slam_cpu_ms, 95):.2f} ms"
    )
    rejected = [m for m in r.reasons if "not updated" not in m]
    print(f"  {len(r.reasons)} notes, {len(rejected)} of them rejections; first: {rejected[:3]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
