"""SLAM benchmark: milliseconds per scan for 1600-beam synthetic scans and the real logs.

Run from the repository root:  .venv/bin/python bench/slam.py [--scans N]

Times are wall clock and, beside them, the thread's CPU time (``time.thread_time``), which other
processes on a shared machine disturb much less. Prints, in the same run so drifting machine
speed is visible, two peers beside our figures:
- "numpy pass": one vectorised pass over the scan (polar -> world points -> map lookup), the
  floor any scan matcher pays;
- "brute force": a plain numpy correlative matcher that scores every pose of a small window
  (±0.1 m in 0.05 m steps, ±3° in 1° steps = 175 poses) by summing map probabilities.

Then the GIL: the service runs the SLAM in a worker thread beside a 50 Hz control loop, so the
SLAM must not hold the GIL for long. A 1 ms ticker in the main thread measures how late it
wakes while the worker processes the scans; peers: the ticker alone, and beside a worker running
pure Python (which holds the GIL until the interpreter's switch interval, 5 ms, forces a hand-off).
"""

from __future__ import annotations

import argparse
import math
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from onboard.slam import HectorSlam, SlamParams  # noqa: E402
from onboard.slam.matcher import occupancy_at  # noqa: E402
from onboard.tools.logformats import read_log  # noqa: E402
from onboard.tools.slam_replay import replay  # noqa: E402
from tests.onboard.slam.synthetic import loop_path, make_scan, office_world  # noqa: E402

# ../shared beside the checkout (as CI lays it out).
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"


def _stats(ms: list[float]) -> str:
    if not ms:
        return "no samples"
    return f"median {np.median(ms):6.2f} ms, p95 {np.percentile(ms, 95):6.2f} ms"


def _ticker_lateness(worker: Callable[[], None] | None, ticks: int) -> tuple[float, float]:
    """(p99, max) lateness in ms of 1 ms sleeps in this thread while ``worker`` runs beside."""
    done = threading.Event()
    thread = None
    if worker is not None:

        def run() -> None:
            while not done.is_set():
                worker()

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
    late = []
    for _ in range(ticks):
        t0 = time.perf_counter()
        time.sleep(0.001)
        late.append((time.perf_counter() - t0 - 0.001) * 1e3)
    done.set()
    if thread is not None:
        thread.join()
    return float(np.percentile(late, 99)), float(max(late))


def synthetic(scans: int) -> None:
    world = office_world()
    poses = loop_path(0.05 * (scans - 1), 0.05)
    rng = np.random.default_rng(0)
    data = [make_scan(world, p, 0.1 * k, rng) for k, p in enumerate(poses)]
    slam = HectorSlam(SlamParams(), poses[0])
    ours: list[float] = []
    ours_cpu: list[float] = []
    numpy_pass: list[float] = []
    brute: list[float] = []
    errors = []
    mapped: list[bool] = []
    grid = None
    for scan, truth in zip(data, poses, strict=True):
        t0, c0 = time.perf_counter(), time.thread_time()
        update = slam.process_scan(scan)
        ours.append((time.perf_counter() - t0) * 1e3)
        ours_cpu.append((time.thread_time() - c0) * 1e3)
        errors.append(truth.distance_to(update.pose))
        mapped.append(update.map_updated)
        grid = slam._map.fine  # the benchmark peeks at the map for the peers
        ok = np.isfinite(scan.ranges_m)
        r, a = scan.ranges_m[ok], scan.angles_rad[ok]
        t0 = time.perf_counter()
        c, s = math.cos(update.pose.yaw_rad), math.sin(update.pose.yaw_rad)
        px, py = r * np.cos(a), r * np.sin(a)
        xy = np.stack([c * px - s * py + update.pose.x_m, s * px + c * py + update.pose.y_m], 1)
        occupancy_at(grid, xy)
        numpy_pass.append((time.perf_counter() - t0) * 1e3)
        if len(brute) < 60:
            t0 = time.perf_counter()
            best = -1.0
            for dyaw in np.radians(np.arange(-3, 4)):
                cc, ss = math.cos(update.pose.yaw_rad + dyaw), math.sin(update.pose.yaw_rad + dyaw)
                bx, by = cc * px - ss * py, ss * px + cc * py
                for dx in np.arange(-0.1, 0.101, 0.05):
                    for dy in np.arange(-0.1, 0.101, 0.05):
                        pts = np.stack([bx + update.pose.x_m + dx, by + update.pose.y_m + dy], 1)
                        best = max(best, float(occupancy_at(grid, pts).sum()))
            brute.append((time.perf_counter() - t0) * 1e3)
    rmse = math.sqrt(float(np.mean(np.square(errors))))
    print(f"synthetic 1600-beam scans ({len(data)} scans, {0.05 * (len(data) - 1):.1f} m path):")
    print(f"  ours (HectorSlam.process_scan)      {_stats(ours)}   ATE RMSE {100 * rmse:.2f} cm")
    for label, wanted in (("matched only", False), ("matched + map update", True)):
        wall = [m for m, u in zip(ours, mapped, strict=True) if u == wanted]
        cpu = [m for m, u in zip(ours_cpu, mapped, strict=True) if u == wanted]
        print(f"    scans {label} ({len(wall)}): wall {_stats(wall)}; CPU {_stats(cpu)}")
    print(f"  peer: one numpy pass over the scan  {_stats(numpy_pass)}")
    print(f"  peer: brute-force correlative, 175 poses  {_stats(brute)}")


def real_logs() -> None:
    for name, fmt, odo in (
        ("mines_exp1.dat", "mines", False),
        ("mines_exp2.dat", "mines", False),
        ("intel_lab_decimated.clf", "carmen", True),
    ):
        path = DATA / name
        if not path.exists():
            print(f"{name}: not found, skipped")
            continue
        records = read_log(path, fmt)
        _, _updates, ms, _ = replay(records, SlamParams(), odo)
        beams = records[0].scan.beam_count
        print(
            f"{name} ({len(records)} scans of {beams} beams"
            f"{', odometry' if odo else ''}): ours {_stats(ms)}"
        )


def gil(scans: int) -> None:
    world = office_world()
    poses = loop_path(0.05 * (scans - 1), 0.05)
    rng = np.random.default_rng(0)
    data = [make_scan(world, p, 0.1 * k, rng) for k, p in enumerate(poses)]
    slam = [HectorSlam(SlamParams(), poses[0])]
    next_scan = [0]

    def slam_step() -> None:
        if next_scan[0] == len(data):
            slam[0], next_scan[0] = HectorSlam(SlamParams(), poses[0]), 0
        slam[0].process_scan(data[next_scan[0]])
        next_scan[0] += 1

    def pure_python() -> None:
        total = 0
        for i in range(200_000):
            total += i

    print("GIL: lateness of a 1 ms sleep in the main thread (p99, max):")
    for label, worker in (
        ("ticker alone (peer)", None),
        ("beside HectorSlam.process_scan in a worker", slam_step),
        ("beside pure Python in a worker (peer)", pure_python),
    ):
        p99, worst = _ticker_lateness(worker, 2000)
        print(f"  {label:44s} p99 {p99:6.2f} ms, max {worst:6.2f} ms")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--scans", type=int, default=300, help="synthetic scans (0.05 m apart)")
    args = parser.parse_args()
    synthetic(max(10, args.scans))
    gil(max(10, args.scans))
    real_logs()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
