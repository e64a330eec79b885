"""``snake-onboard slam-replay``: run the SLAM over a recorded log at full speed.

Reads a CARMEN or MINES log (:mod:`onboard.tools.logformats`), feeds every scan to
:class:`onboard.slam.HectorSlam` (seeded with the log's wheel odometry if ``--odometry``), then
writes the map (ROS map_server YAML + PGM), the trajectory CSV (``scan_index,x_m,y_m,yaw_rad``:
the laser's estimated pose per scan, world frame = the robot's start frame) and optionally a PNG
of the map with the trajectory. Prints the scans processed, median and p95 milliseconds per
scan (wall-clock time of ``process_scan`` on this machine), the final pose and a map consistency
figure (:mod:`onboard.slam.consistency`).
"""

from __future__ import annotations

import argparse
import io
import math
import sys
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from onboard.datatypes import FloatArray, OccupancyView, Pose2D
from onboard.mapstore import atomic_write_bytes, save_map
from onboard.slam import HectorSlam, SlamParams, SlamUpdate
from onboard.slam.consistency import endpoint_consistency
from onboard.tools.logformats import FORMATS, LogFormatError, LogRecord, LogStats, read_log
from protocol.cliargs import OneLineParser, bounded_int, finite_float
from protocol.mapfile import MapFileError

#: The finest and coarsest --resolution, m: a 1 mm cell would make a map of a 25 m LiDAR's
#: reach 50,000 cells a side; the SLAM takes cells up to 1 m (SlamParams.map_resolution_m).
MIN_RESOLUTION_M = 0.005
MAX_RESOLUTION_M = 1.0


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="snake-onboard slam-replay",
        description="Run the grid SLAM over a recorded LiDAR log and save the map and trajectory.",
    )
    parser.add_argument("log", type=Path, help="the log file")
    parser.add_argument("--format", required=True, choices=FORMATS, help="the log's format")
    parser.add_argument("--map-out", type=Path, required=True, help="map YAML to write (+ .pgm)")
    parser.add_argument(
        "--trajectory-out", type=Path, required=True, help="trajectory CSV to write"
    )
    parser.add_argument("--plot", type=Path, help="PNG of the map with the trajectory")
    parser.add_argument(
        "--odometry",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="seed the matcher with the log's wheel odometry (default: no)",
    )
    parser.add_argument(
        "--resolution",
        type=finite_float(MIN_RESOLUTION_M, MAX_RESOLUTION_M, unit="m"),
        default=0.05,
        help="map cell size, metres",
    )
    parser.add_argument(
        "--max-scans",
        type=bounded_int(0, 10**9),
        default=0,
        help="stop after N scans (0 = all)",
    )
    return parser


def _priors(records: Sequence[LogRecord], use: bool) -> list[Pose2D | None]:
    """The laser's odometry motion between consecutive scans, in the earlier laser frame."""
    out: list[Pose2D | None] = [None] * len(records)
    if not use:
        return out
    for k in range(1, len(records)):
        a, b = records[k - 1].laser_odometry(), records[k].laser_odometry()
        if a is not None and b is not None:
            out[k] = a.inverse().compose(b)
    return out


def replay(
    records: Sequence[LogRecord], params: SlamParams, use_odometry: bool
) -> tuple[HectorSlam, list[SlamUpdate], list[float], FloatArray]:
    """Run the SLAM over the records; returns it, the updates, ms per scan and all end points."""
    start = records[0].laser_offset  # robot at the origin: the map frame is its start frame
    slam = HectorSlam(params, start)
    updates: list[SlamUpdate] = []
    times_ms: list[float] = []
    ends: list[FloatArray] = []
    for record, prior in zip(records, _priors(records, use_odometry), strict=True):
        t0 = time.perf_counter()
        update = slam.process_scan(record.scan, prior)
        times_ms.append((time.perf_counter() - t0) * 1e3)
        updates.append(update)
        scan = record.scan
        ok = scan.valid_mask() & (scan.ranges_m >= params.min_range_m)
        r, a = scan.ranges_m[ok], scan.angles_rad[ok] + update.pose.yaw_rad
        ends.append(np.stack([update.pose.x_m + r * np.cos(a), update.pose.y_m + r * np.sin(a)], 1))
    points = np.concatenate(ends) if ends else np.empty((0, 2))
    return slam, updates, times_ms, points


def trajectory_csv(updates: Sequence[SlamUpdate]) -> str:
    out = io.StringIO()
    out.write("scan_index,x_m,y_m,yaw_rad\n")
    for k, u in enumerate(updates):
        out.write(f"{k},{u.pose.x_m:.6f},{u.pose.y_m:.6f},{u.pose.yaw_rad:.6f}\n")
    return out.getvalue()


def plot_map(view: OccupancyView, updates: Sequence[SlamUpdate], path: Path, title: str) -> None:
    """Write a PNG of the map (black occupied, white free, grey unknown) with the trajectory."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img = np.full(view.cells.shape, 0.8)
    img[view.cells == 0] = 1.0
    img[view.cells == 100] = 0.0
    rows, cols = view.shape
    occ_rows, occ_cols = np.nonzero(view.cells >= 0)
    r0, r1 = (occ_rows.min(), occ_rows.max() + 1) if occ_rows.size else (0, rows)
    c0, c1 = (occ_cols.min(), occ_cols.max() + 1) if occ_cols.size else (0, cols)
    res = view.resolution_m
    extent = (
        view.origin_x_m + c0 * res,
        view.origin_x_m + c1 * res,
        view.origin_y_m + r0 * res,
        view.origin_y_m + r1 * res,
    )
    width_in = min(16.0, max(6.0, (c1 - c0) * res / 3.0))
    height_in = min(16.0, max(4.0, width_in * (r1 - r0) / max(1, c1 - c0)))
    fig, ax = plt.subplots(figsize=(width_in, height_in))
    ax.imshow(img[r0:r1, c0:c1], origin="lower", extent=extent, cmap="gray", vmin=0, vmax=1)
    xy = np.array([[u.pose.x_m, u.pose.y_m] for u in updates])
    ax.plot(xy[:, 0], xy[:, 1], "-", color="tab:red", lw=0.8)
    ax.plot(xy[:1, 0], xy[:1, 1], "o", color="tab:green")
    ax.set_title(title)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_aspect("equal")
    buf = io.BytesIO()
    fig.savefig(buf, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    stats = LogStats()
    try:
        records = read_log(args.log, args.format, stats)
    except LogFormatError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if args.max_scans > 0:
        records = records[: args.max_scans]
    # the logs come from wheeled robots: faster than the snake, so wider match limits
    params = SlamParams(
        map_resolution_m=args.resolution,
        max_correction_m=0.5,
        max_correction_rad=0.5,
        max_speed_mps=2.0,
    )
    slam, updates, times_ms, points = replay(records, params, args.odometry)
    view = slam.occupancy_view()
    exact, near = endpoint_consistency(view, points)
    try:
        save_map(view, args.map_out)
        atomic_write_bytes(args.trajectory_out, trajectory_csv(updates).encode("ascii"))
    except (OSError, MapFileError) as exc:
        print(f"error: cannot write the outputs: {exc}", file=sys.stderr)
        return 1
    rejected = sum(not u.match_ok for u in updates)
    final = updates[-1].pose
    print(
        f"scans processed: {len(updates)} (skipped lines: {stats.skipped}, rejected matches: "
        f"{rejected}, map updates: {sum(u.map_updated for u in updates)})"
    )
    print(f"ms per scan: median {np.median(times_ms):.2f}, p95 {np.percentile(times_ms, 95):.2f}")
    print(
        f"final pose: x {final.x_m:.3f} m, y {final.y_m:.3f} m, "
        f"yaw {math.degrees(final.yaw_rad):.1f} deg"
    )
    print(
        f"map consistency: {100 * exact:.1f}% of scan end points on occupied cells, "
        f"{100 * near:.1f}% within one cell"
    )
    if args.plot is not None:
        try:
            plot_map(view, updates, args.plot, f"{args.log.name} ({len(updates)} scans)")
        except ImportError:
            print("error: --plot needs matplotlib (pip install matplotlib)", file=sys.stderr)
            return 1
        except OSError as exc:
            print(f"error: cannot write the plot: {exc}", file=sys.stderr)
            return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
