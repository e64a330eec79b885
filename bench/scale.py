"""Building-scale maps: what one map update costs on halls of 10, 25, 50 and 100 m.

Run from the repository root:  .venv/bin/python bench/scale.py [--sizes 10 25 50 100]

Each hall is an L × L m square with 0.4 m pillars every 10 m. The laser (1600 beams, 25 m, 1 cm
range noise, the SLAM tests' exact caster) drives four lanes across it, one scan every 0.2 m,
with the true motion between scans as the motion prior (as wheel odometry would give it), so
every size runs the same matcher on the same kind of scans. Every size runs in a fresh process
so that its resident memory is its own.

Per size, the SLAM's figures over the whole run:
- per scan (``process_scan``): median and worst wall time (and thread CPU time), the worst scan
  on which the map grew (the SLAM's stall at growth), and the growth itself
  (``MultiLevelMap.ensure_contains`` on those scans: what growing costs beyond the scan's
  ordinary map update);
- map memory: the process's resident memory added while the map was built (VmRSS after minus
  before; the scans are made before), per m² of the map that was seen (cells not unknown);
- matcher: median wall time of one ``match_scan`` on the final map (it must not depend on the
  map's size).

Then, on the final map, four more scans each make a new map version, and for each of them the
service's per-update work is timed piece by piece, as the service does it (the planner's view
at 0.05 m): the view, the costmap (``Planner.costmap`` over the known area, carried from the
last version's over the cells that changed), the path check (``Planner.check_path_at`` on a
path across the hall, checked on every version as the service does, so only the segments near
a change are tested again), a full ``Planner.plan``, the uplink's map diff (``MapTiles.diff``
over the tiles the SLAM's changed blocks touch, then ``apply``; code without changed blocks:
``MapTiles.update`` over the whole view) and the size of the full map a client is sent at
connect. Peer in the same run, on the same view: the costmap built afresh over the same window
(``Costmap(view, window=...)``) and the path check of a fresh planner on it (every segment, its
checker built); both answers are compared with ours (distances cell for cell, the verdict) and
the run stops if they differ.

Last, the control loop's lateness while the 100 m map grows: an asyncio loop ticks at 50 Hz
(period 20 ms, as the service's control loop) while the scans of the 100 m run go through the
SLAM in a worker thread back to back (faster than the LiDAR's 10 Hz), every new map version is
made into a view in the worker and handed to the uplink's ``MapTiles`` as the service does it
(the diff in the worker, ``MapTiles.diff`` with the SLAM's changed blocks where the code has
them, applied in the loop's thread; code without ``diff`` runs ``MapTiles.update`` in the
loop's thread), and one watching client's ``build`` runs in the loop's thread, as the uplink's
map ticker does. The bytes that client is sent at each update are kept: the worst update on
which the map grew is what growth costs the link. Peer in the same run: the ticker with nothing
beside it, in another process over the same time (so that both see the machine's load alike).

``--passes N`` drives the lanes N times (ours only): after the first pass the map no longer
grows, so the resident memory the later passes add (and their worst scan's CPU time) shows
whether the SLAM's memory stays bounded over a long run.

``--baseline DIR`` runs every figure also on the code in DIR (a git worktree of another
commit), alternated with ours, so both columns see the machine's drift alike.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import inspect
import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from onboard.datatypes import CELL_UNKNOWN, LaserScan, OccupancyView, Pose2D  # noqa: E402
from onboard.planning import Planner, PlannerParams  # noqa: E402
from onboard.planning.costmap import Costmap  # noqa: E402
from onboard.slam import HectorSlam, SlamParams  # noqa: E402
from onboard.slam.matcher import match_scan  # noqa: E402
from onboard.uplink.maptiles import MapTiles  # noqa: E402
from tests.onboard.slam.synthetic import World, box, make_scan  # noqa: E402

VIEW_RESOLUTION_M = 0.05  # the service's map_view_resolution_m
TILE_CELLS = 64  # the uplink's map_tile_cells
SCAN_STEP_M = 0.2


def hall(size_m: float) -> World:
    segs = box(0.0, 0.0, size_m, size_m)
    for x in np.arange(10.0, size_m - 1.0, 10.0):
        for y in np.arange(10.0, size_m - 1.0, 10.0):
            segs += box(x - 0.2, y - 0.2, x + 0.2, y + 0.2)
    return World(np.array(segs, dtype=np.float64), np.zeros((0, 3)))


def lanes(size_m: float, step_m: float) -> list[Pose2D]:
    """Poses every ``step_m`` along four lanes across the hall, corners rounded."""
    margin = 1.5
    corners: list[tuple[float, float]] = []
    for k in range(4):
        y = size_m * (k + 0.5) / 4.0
        xs = (margin, size_m - margin) if k % 2 == 0 else (size_m - margin, margin)
        corners += [(xs[0], y), (xs[1], y)]
    pts = np.array(corners)
    seg = np.hypot(*np.diff(pts, axis=0).T)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.arange(0.0, cum[-1], 0.05)
    x, y = np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])
    # Round the corners: average over ±1 m of path, which keeps the lanes straight.
    kernel = np.ones(41) / 41.0
    xs = np.convolve(np.pad(x, 20, mode="edge"), kernel, mode="valid")
    ys = np.convolve(np.pad(y, 20, mode="edge"), kernel, mode="valid")
    heading = np.arctan2(np.gradient(ys), np.gradient(xs))
    every = round(step_m / 0.05)
    return [Pose2D(float(xs[i]), float(ys[i]), float(heading[i])) for i in range(0, len(s), every)]


def rss_kb() -> tuple[int, int]:
    """(VmRSS, VmHWM) of this process, kB."""
    fields = {}
    for line in Path("/proc/self/status").read_text().splitlines():
        key, _, value = line.partition(":")
        fields[key] = value.strip()
    return int(fields["VmRSS"].split()[0]), int(fields["VmHWM"].split()[0])


def _ms(f: Callable[[], Any]) -> tuple[float, Any]:
    t0 = time.perf_counter()
    out = f()
    return (time.perf_counter() - t0) * 1e3, out


def _cpu_ms(f: Callable[[], Any], cpu: list[float]) -> tuple[float, Any]:
    """As ``_ms``, and the thread's CPU time (ms) appended to ``cpu``: on a shared machine the
    wall time also counts the waits for a core."""
    c0 = time.thread_time()
    ms, out = _ms(f)
    cpu.append((time.thread_time() - c0) * 1e3)
    return ms, out


def _prior(a: Pose2D, b: Pose2D) -> Pose2D:
    return a.inverse().compose(b)


def _map_extent(slam: HectorSlam) -> tuple[int, int]:
    g = slam._map.fine  # the benchmark peeks at the map's size to see growth
    return g.width, g.height


def _scans(size_m: float) -> tuple[list[Pose2D], list[LaserScan]]:
    world = hall(size_m)
    poses = lanes(size_m, SCAN_STEP_M)
    rng = np.random.default_rng(1)
    return poses, [make_scan(world, p, 0.1 * k, rng) for k, p in enumerate(poses)]


def _map_bytes(slam: HectorSlam) -> int:
    """Bytes the SLAM's map holds (a dense map: its arrays; a tiled one says)."""
    held = getattr(slam, "map_bytes", None)
    if held is not None:
        return int(held)
    return sum(
        g.log_odds.nbytes + g.prob.nbytes + g._mark.nbytes
        for g in slam._map.levels  # the dense layout's arrays
    )


def _seen_m2(view: OccupancyView) -> float:
    return float(np.count_nonzero(np.asarray(view.cells) != CELL_UNKNOWN)) * view.resolution_m**2


def _timed_growth(slam: HectorSlam, spent_ms: list[float]) -> None:
    """Time every ``ensure_contains`` of the SLAM's map (the benchmark wraps the method)."""
    grid_map = slam._map
    grow = grid_map.ensure_contains

    def timed(*args: float) -> bool:
        t0 = time.perf_counter()
        try:
            return grow(*args)
        finally:
            spent_ms.append((time.perf_counter() - t0) * 1e3)

    grid_map.ensure_contains = timed  # type: ignore[method-assign]


def _diff_with_blocks(tiles: MapTiles) -> bool:
    """Whether this code's MapTiles.diff takes the SLAM's changed blocks."""
    diff = getattr(tiles, "diff", None)
    return diff is not None and "changed_blocks" in inspect.signature(diff).parameters


def run_size(size_m: float, passes: int = 1) -> dict[str, Any]:
    poses, scans = _scans(size_m)
    rss0, _ = rss_kb()
    slam = HectorSlam(SlamParams(), poses[0])
    per_scan: list[float] = []
    per_scan_cpu: list[float] = []
    growth: list[float] = []
    growth_cpu: list[float] = []
    growing: list[float] = []
    grow_ms: list[float] = []
    _timed_growth(slam, grow_ms)
    prev = poses[0]
    for pose, scan in zip(poses, scans, strict=True):
        extent = _map_extent(slam)
        prior = _prior(prev, pose)
        grow_ms.clear()
        cpu0 = time.thread_time()
        ms, _ = _ms(lambda s=scan, p=prior: slam.process_scan(s, p))
        cpu_ms = (time.thread_time() - cpu0) * 1e3
        per_scan.append(ms)
        per_scan_cpu.append(cpu_ms)
        if _map_extent(slam) != extent:
            growth.append(ms)
            growth_cpu.append(cpu_ms)
            growing.append(sum(grow_ms))
        prev = pose
    rss1, hwm1 = rss_kb()
    fine_view = slam.occupancy_view()
    seen = _seen_m2(fine_view)
    final_error = math.dist((poses[-1].x_m, poses[-1].y_m), (slam.pose.x_m, slam.pose.y_m))
    del fine_view
    # Further passes along the same lanes: the map no longer grows, so neither may memory.
    again_cpu: list[float] = []
    again_updates = 0
    again_rss: list[float] = []  # RSS added by each later pass, MiB
    for k in range(1, passes):
        rss_before, _ = rss_kb()
        later = 0.1 * len(scans) * k  # the scans' stamps go on
        for pose, scan in zip(poses, scans, strict=True):
            scan_k = dataclasses.replace(scan, stamp_s=scan.stamp_s + later)
            cpu0 = time.thread_time()
            update = slam.process_scan(scan_k, _prior(prev, pose))
            again_cpu.append((time.thread_time() - cpu0) * 1e3)
            again_updates += update.map_updated
            prev = pose
        again_rss.append((rss_kb()[0] - rss_before) / 1024.0)

    # Matcher on the final map, from the true pose's neighbourhood.
    p = slam.params
    levels = slam._map.levels
    ok = np.isfinite(scans[-1].ranges_m)
    r, a = scans[-1].ranges_m[ok], scans[-1].angles_rad[ok]
    pts = np.stack([r * np.cos(a), r * np.sin(a)], axis=1)
    truth = poses[-1]
    match_ms = []
    for k in range(20):
        start = np.array(
            [truth.x_m + 0.02 * math.cos(k), truth.y_m + 0.02 * math.sin(k), truth.yaw_rad]
        )
        ms, _ = _ms(
            lambda s=start: match_scan(
                levels,
                [pts] * len(levels),
                s,
                iterations_fine=p.iterations_fine,
                iterations_coarse=p.iterations_coarse,
                max_rotation_step_rad=p.max_rotation_step_rad,
                converge_m=p.convergence_translation_m,
                converge_rad=p.convergence_rotation_rad,
                min_constraint_points=p.min_constraint_points,
            )
        )
        match_ms.append(ms)

    planner = Planner(PlannerParams())
    start_xy = (poses[0].x_m, poses[0].y_m)
    goal_xy = (poses[-1].x_m, poses[-1].y_m)
    view = slam.occupancy_view(VIEW_RESOLUTION_M)
    plan = planner.plan(view, poses[0], goal_xy)
    path = plan.path
    if path is not None:
        planner.check_path_at(view, path, start_xy, 0)  # the service checks every version
    tiles = MapTiles(TILE_CELLS)
    blocks = _diff_with_blocks(tiles)
    if blocks:
        tiles.apply(tiles.diff(view, slam.changed_blocks))
    else:
        tiles.update(view)
    rows: dict[str, list[float]] = {
        "view": [],
        "costmap": [],
        "costmap_full": [],
        "check": [],
        "check_full": [],
        "plan": [],
        "diff": [],
    }
    cpu: dict[str, list[float]] = {
        k: [] for k in ("costmap", "costmap_full", "check", "check_full")
    }
    # Four more scans, driving back along the last lane, each a new map version.
    back = poses[-1:-60:-12][1:6]
    prev = poses[-1]
    rng = np.random.default_rng(2)
    world = hall(size_m)
    for k, pose in enumerate(back):
        turned = Pose2D(pose.x_m, pose.y_m, pose.yaw_rad + (0.3 if k % 2 else -0.3))
        scan = make_scan(world, turned, 1000.0 + k, rng)
        slam.process_scan(scan, _prior(prev, turned))
        prev = turned
        ms, view = _ms(lambda: slam.occupancy_view(VIEW_RESOLUTION_M))
        rows["view"].append(ms)
        ms, cm = _cpu_ms(lambda v=view: planner.costmap(v, [start_xy, goal_xy]), cpu["costmap"])
        rows["costmap"].append(ms)
        if path is not None:
            ms, verdict = _cpu_ms(
                lambda v=view: planner.check_path_at(v, path, start_xy, 0), cpu["check"]
            )
            rows["check"].append(ms)
        # The peer: the costmap built afresh over the same window, a fresh planner's check.
        params = planner.params
        ms, full = _cpu_ms(
            lambda v=view, free=params.unknown_is_free, win=cm.window: Costmap(
                v, unknown_is_free=free, window=win
            ),
            cpu["costmap_full"],
        )
        rows["costmap_full"].append(ms)
        if not np.array_equal(cm.obstacle_distance_cells, full.obstacle_distance_cells):
            raise SystemExit(f"{size_m} m: the carried costmap differs from a full build")
        if path is not None:
            fresh = Planner(params)
            fresh.costmap(view, [start_xy, goal_xy])
            ms, want = _cpu_ms(
                lambda v=view, f=fresh: f.check_path_at(v, path, start_xy, 0), cpu["check_full"]
            )
            rows["check_full"].append(ms)
            if want != verdict:
                raise SystemExit(f"{size_m} m: path check {verdict} where a full one says {want}")
        ms, _ = _ms(lambda v=view: planner.plan(v, poses[0], goal_xy))
        rows["plan"].append(ms)
        if blocks:
            ms, _ = _ms(lambda v=view: tiles.apply(tiles.diff(v, slam.changed_blocks)))
        else:
            ms, _ = _ms(lambda v=view: tiles.update(v))
        rows["diff"].append(ms)
    message, frames = tiles.build(None, 0.0)
    full_bytes = len(message.model_dump_json()) + sum(len(f) for f in frames)
    return {
        "size_m": size_m,
        "scans": len(scans),
        "scan_median_ms": float(np.median(per_scan)),
        "scan_max_ms": float(max(per_scan)),
        "scan_max_cpu_ms": float(max(per_scan_cpu)),
        "growths": len(growth),
        "grow_only_max_ms": float(max(growing)) if growing else 0.0,
        "growth_max_ms": float(max(growth)) if growth else 0.0,
        "growth_max_cpu_ms": float(max(growth_cpu)) if growth_cpu else 0.0,
        "rss_added_mib": (rss1 - rss0) / 1024.0,
        "hwm_added_mib": (hwm1 - rss0) / 1024.0,
        **(
            {
                "passes": passes,
                "again_rss_added_mib": again_rss,
                "again_scan_max_cpu_ms": float(max(again_cpu)),
                "again_map_updates": again_updates,
            }
            if passes > 1
            else {}
        ),
        "seen_m2": seen,
        "kb_per_seen_m2": (rss1 - rss0) * 1.024 / seen if seen else math.nan,
        "map_kb_per_seen_m2": _map_bytes(slam) / 1000.0 / seen if seen else math.nan,
        "final_error_m": final_error,
        "match_median_ms": float(np.median(match_ms)),
        "plan_status": plan.status.value,
        **{f"{k}_median_ms": float(np.median(v)) if v else math.nan for k, v in rows.items()},
        **{f"{k}_max_ms": float(max(v)) if v else math.nan for k, v in rows.items()},
        **{f"{k}_cpu_median_ms": float(np.median(v)) if v else math.nan for k, v in cpu.items()},
        "update_cpu_max_ms": float(
            max(a + b for a, b in zip(cpu["costmap"], cpu["check"], strict=False))
        )
        if cpu["check"]
        else math.nan,
        "update_max_ms": float(
            max(a + b for a, b in zip(rows["costmap"], rows["check"], strict=False))
        )
        if rows["check"]
        else math.nan,
        "full_map_kb": full_bytes / 1000.0,
    }


async def _tick(period_s: float, until: asyncio.Event, late_ms: list[float]) -> None:
    loop = asyncio.get_running_loop()
    t0 = loop.time()
    k = 1
    while not until.is_set():
        due = t0 + k * period_s
        await asyncio.sleep(max(0.0, due - loop.time()))
        late_ms.append(max(0.0, loop.time() - due) * 1e3)
        k += 1


async def _grow_and_watch(size_m: float, done: asyncio.Event) -> dict[str, float]:
    loop = asyncio.get_running_loop()
    poses, scans = _scans(size_m)
    slam = HectorSlam(SlamParams(), poses[0])
    tiles = MapTiles(TILE_CELLS)
    blocks = _diff_with_blocks(tiles)
    client_version: int | None = None
    pool = ThreadPoolExecutor(1)
    publish_ms: list[float] = []
    grown_kb: list[float] = []
    prev = poses[0]
    for pose, scan in zip(poses, scans, strict=True):
        extent = _map_extent(slam)
        update = await loop.run_in_executor(pool, slam.process_scan, scan, _prior(prev, pose))
        prev = pose
        if update.map_updated:
            view = await loop.run_in_executor(pool, slam.occupancy_view, VIEW_RESOLUTION_M)
            # As the service: the diff in the worker where the uplink has one (ours: with the
            # SLAM's changed blocks), else in the loop's thread (MapTiles.update).
            diff = getattr(tiles, "diff", None)
            change = None
            if diff is not None:
                args = (view, slam.changed_blocks) if blocks else (view,)
                change = await loop.run_in_executor(pool, diff, *args)
            t0 = time.perf_counter()
            sent = 0
            if tiles.update(view) if change is None else tiles.apply(change):
                message, frames = tiles.build(client_version, loop.time())
                client_version = tiles.version
                sent = len(message.model_dump_json()) + sum(len(f) for f in frames)
            publish_ms.append((time.perf_counter() - t0) * 1e3)
            if _map_extent(slam) != extent:
                grown_kb.append(sent / 1000.0)
    done.set()
    pool.shutdown()
    return {
        "publish_median_ms": float(np.median(publish_ms)),
        "publish_max_ms": float(max(publish_ms)),
        "growth_sent_max_kb": float(max(grown_kb)) if grown_kb else 0.0,
        "growth_updates": float(len(grown_kb)),
    }


async def lateness(size_m: float, with_map: bool) -> dict[str, float]:
    done = asyncio.Event()
    late: list[float] = []
    ticker = asyncio.create_task(_tick(0.02, done, late))
    extra: dict[str, float] = {}
    if with_map:
        extra = await _grow_and_watch(size_m, done)
    else:
        # The peer ticks until the parent stops it (SIGTERM), beside the busy run.
        asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, done.set)
        await done.wait()
    await ticker
    return {
        "ticks": float(len(late)),
        "p99_ms": float(np.percentile(late, 99)),
        "max_ms": float(max(late)),
        **extra,
    }


def _child(args: list[str], root: Path = ROOT) -> dict[str, Any]:
    """Run this benchmark's ``args`` in a fresh process on the code in ``root``."""
    out = subprocess.run(
        [sys.executable, str(root / "bench" / "scale.py"), *args],
        check=True,
        capture_output=True,
        text=True,
        cwd=root,
        env={**os.environ, "PYTHONPATH": str(root)},
    ).stdout
    result: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    return result


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=float, nargs="+", default=[10.0, 25.0, 50.0, 100.0])
    ap.add_argument("--one", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--lateness", type=float, help=argparse.SUPPRESS)
    ap.add_argument("--idle", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--skip-lateness", action="store_true")
    ap.add_argument(
        "--passes",
        type=int,
        default=1,
        help="drive the lanes this many times (ours only): from the second pass on the map "
        "no longer grows, and the RSS it adds shows whether memory stays bounded",
    )
    ap.add_argument(
        "--baseline",
        type=Path,
        help="a checkout of the code to compare with (e.g. a git worktree of main), run "
        "alternately with ours",
    )
    args = ap.parse_args()
    if args.one is not None:
        print(json.dumps(run_size(args.one, args.passes)))
        return
    if args.lateness is not None:
        sys.setswitchinterval(0.001)  # the service's gil_switch_interval_ms
        print(json.dumps(asyncio.run(lateness(args.lateness, not args.idle))))
        return
    base = args.baseline
    runs: list[tuple[str, dict[str, Any]]] = []
    for size in args.sizes:  # alternated, so that both see the machine's drift alike
        if base is not None:
            runs.append(("present", _child(["--one", str(size)], base)))
        runs.append(("ours", _child(["--one", str(size), "--passes", str(args.passes)])))
    head = "| per map update, hall of | " + " | ".join(
        f"{r['size_m']:g} m{' (' + who + ')' if base is not None else ''}" for who, r in runs
    )
    print(head + " |")
    print("|---" * (len(runs) + 1) + "|")

    def row(label: str, fmt: Callable[[dict[str, Any]], str]) -> None:
        print(f"| {label} | " + " | ".join(fmt(r) for _, r in runs) + " |")

    row("scans (0.2 m apart)", lambda r: f"{r['scans']}")
    row(
        "process_scan median / worst",
        lambda r: (
            f"{r['scan_median_ms']:.1f} / {r['scan_max_ms']:.0f} ms"
            + (f" (CPU {r['scan_max_cpu_ms']:.0f})" if "scan_max_cpu_ms" in r else "")
        ),
    )
    row(
        "worst scan that grew the map",
        lambda r: (
            f"{r['growth_max_ms']:.0f} ms, CPU {r.get('growth_max_cpu_ms', math.nan):.0f} ms "
            f"({r['growths']}x)"
            if r["growths"]
            else "-"
        ),
    )
    row(
        "the growth itself (ensure_contains)",
        lambda r: (
            f"{r['grow_only_max_ms']:.2f} ms"
            if r.get("growths") and "grow_only_max_ms" in r
            else "-"
        ),
    )
    row("match_scan on the final map", lambda r: f"{r['match_median_ms']:.2f} ms")
    row("map view at 0.05 m", lambda r: f"{r['view_median_ms']:.1f} ms")

    def ms_cpu(r: dict[str, Any], key: str) -> str:
        return (
            f"{r.get(key + '_median_ms', math.nan):.1f} ms "
            f"(CPU {r.get(key + '_cpu_median_ms', math.nan):.1f})"
        )

    row("costmap over the known area", lambda r: ms_cpu(r, "costmap"))
    row("costmap, peer: built afresh", lambda r: ms_cpu(r, "costmap_full"))
    row("path check on a new map version", lambda r: ms_cpu(r, "check"))
    row("path check, peer: a fresh planner", lambda r: ms_cpu(r, "check_full"))

    def update(r: dict[str, Any]) -> str:
        wall = r["costmap_median_ms"] + r["check_median_ms"]
        cpu = r.get("costmap_cpu_median_ms", math.nan) + r.get("check_cpu_median_ms", math.nan)
        return (
            f"{wall:.1f} / {r.get('update_max_ms', math.nan):.1f} ms "
            f"(CPU {cpu:.1f} / {r.get('update_cpu_max_ms', math.nan):.1f})"
        )

    row("costmap + path check, median / worst", update)
    row("full Planner.plan", lambda r: f"{r['plan_median_ms']:.0f} ms ({r['plan_status']})")
    row(
        "uplink map diff (MapTiles)",
        lambda r: f"{r['diff_median_ms']:.2f} ms (max {r['diff_max_ms']:.2f})",
    )
    row("full map sent to a client at connect", lambda r: f"{r['full_map_kb']:.0f} kB")
    row(
        "process memory added (RSS)",
        lambda r: f"{r['rss_added_mib']:.0f} MiB (peak +{r['hwm_added_mib']:.0f})",
    )
    row("seen area", lambda r: f"{r['seen_m2']:.0f} m²")
    row("RSS added per seen m²", lambda r: f"{r['kb_per_seen_m2']:.1f} kB")
    row("map storage per seen m²", lambda r: f"{r.get('map_kb_per_seen_m2', math.nan):.1f} kB")
    if args.passes > 1:
        row(
            f"passes 2-{args.passes}: RSS added by each, worst scan CPU",
            lambda r: (
                ", ".join(f"{mib:+.1f}" for mib in r["again_rss_added_mib"])
                + f" MiB over {r['again_map_updates']} map updates, "
                f"{r['again_scan_max_cpu_ms']:.0f} ms"
                if "again_rss_added_mib" in r
                else "-"
            ),
        )
    if args.skip_lateness:
        return
    big = max(args.sizes)
    print()
    print(f"control loop (50 Hz asyncio ticker) while the {big:g} m map grows, a client watching:")
    for who, root in (("present", base), ("ours", ROOT)):
        if root is None:
            continue
        busy, idle = _beside_the_peer(["--lateness", str(big)], root)
        beside = busy["p99_ms"] - idle["p99_ms"]
        sent_kb = busy.get("growth_sent_max_kb", math.nan)
        print(
            f"  {who}: p99 lateness {busy['p99_ms']:.2f} ms ({beside:+.2f} ms beside the ticker "
            f"alone), worst {busy['max_ms']:.1f} ms over {busy['ticks']:.0f} ticks; map publish "
            f"in the loop's thread median {busy['publish_median_ms']:.2f} ms, worst "
            f"{busy['publish_max_ms']:.1f} ms; sent to the client at a growth: at most "
            f"{sent_kb:.0f} kB over {busy.get('growth_updates', math.nan):.0f} growths"
        )
        print(
            f"    peer, the ticker alone in another process at the same time: p99 "
            f"{idle['p99_ms']:.2f} ms, worst {idle['max_ms']:.1f} ms over {idle['ticks']:.0f} ticks"
        )


def _beside_the_peer(args: list[str], root: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """Run ``args`` on the code in ``root`` while the bare ticker (ours) runs in another
    process over the same time, so that both see the machine's load alike."""
    peer = subprocess.Popen(
        [sys.executable, str(ROOT / "bench" / "scale.py"), "--lateness", "0", "--idle"],
        stdout=subprocess.PIPE,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
    )
    try:
        busy = _child(args, root)
    finally:
        peer.send_signal(signal.SIGTERM)
        out, _ = peer.communicate(timeout=60)
    idle: dict[str, Any] = json.loads(out.strip().splitlines()[-1])
    return busy, idle


if __name__ == "__main__":
    main()
