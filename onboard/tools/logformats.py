"""Readers for recorded 2D LiDAR logs: the CARMEN log format and the MINES (CoreSLAM) format.

Each reader yields :class:`LogRecord`: the scan as a :class:`LaserScan` (angles counter-clockwise
in the laser frame, ranges in metres, nan where there is no return), the robot's wheel-odometry
pose if the log has one (world frame of the odometry, metres and radians), and the laser's pose
in the robot frame. Malformed lines are skipped and counted (``LogStats``); a file without a
single scan raises :class:`LogFormatError`.

CARMEN (carmen.sourceforge.net, "CARMEN log file format"): ``FLASER n r_0 .. r_{n-1} x y theta
odom_x odom_y odom_theta ipc_timestamp ipc_hostname logger_timestamp`` with n beams over 180°,
beam i at −π/2 + i·π/(n−1); x y theta the laser's odometry pose. Also read: ``ROBOTLASER1``
(its own start angle, field of view and laser pose) and ``RAWLASER1..4`` (poses from the latest
``ODOM x y theta tv rv accel ts host ts`` line). Returns at or above the maximum range
(30.00 m for FLASER) are invalid.

MINES (the CoreSLAM / BreezySLAM logs, Steux & El Hamzaoui 2010): one scan per line, field 0
the time in µs, fields 2-3 the cumulative left and right wheel ticks (2000 per revolution,
wheel radius 77 mm, half axle 165 mm), fields 24 .. 24+n−1 the ranges in mm across 240°
(Hokuyo URG-04LX, n = 682), 0 = no return; the laser sits 145 mm ahead of the robot's centre.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from onboard.datatypes import LaserScan, Pose2D

CARMEN_FLASER_MAX_RANGE_M = 30.0
"""FLASER logs write invalid returns as 30.00 m."""


class LogFormatError(ValueError):
    """The log cannot be read as the requested format."""


@dataclass(frozen=True, slots=True)
class LogRecord:
    """One scan of a log; see the module docstring for frames and units."""

    scan: LaserScan
    odometry: Pose2D | None
    laser_offset: Pose2D

    def laser_odometry(self) -> Pose2D | None:
        """The laser's pose in the odometry frame (odometry ∘ laser offset), if known."""
        return None if self.odometry is None else self.odometry.compose(self.laser_offset)


@dataclass
class LogStats:
    """Lines read and lines skipped as malformed (with the first few reasons)."""

    lines: int = 0
    scans: int = 0
    skipped: int = 0
    problems: list[str] = field(default_factory=list)

    def skip(self, number: int, why: str) -> None:
        self.skipped += 1
        if len(self.problems) < 5:
            self.problems.append(f"line {number}: {why}")


_ORIGIN = Pose2D(0.0, 0.0, 0.0)


#: The largest magnitude of any number in a log (metres, radians, ticks, microseconds): beyond
#: it a line is malformed, so that inf, nan or 1e300 never reach the SLAM's pose arithmetic.
MAX_LOG_VALUE = 1e12


def _floats(tokens: list[str]) -> list[float]:
    values = [float(t) for t in tokens]
    if not all(abs(v) <= MAX_LOG_VALUE for v in values):  # also false for nan
        raise ValueError(f"a number is not finite or beyond {MAX_LOG_VALUE:g}")
    return values


def _scan(
    stamp: float, angles: np.ndarray, ranges: np.ndarray, range_max: float, range_min: float
) -> LaserScan:
    r = np.asarray(ranges, dtype=np.float64).copy()
    with np.errstate(invalid="ignore"):
        r[~np.isfinite(r) | (r >= range_max) | (r <= 0.0)] = np.nan
    return LaserScan(
        stamp_s=stamp,
        angles_rad=np.asarray(angles, dtype=np.float64),
        ranges_m=r,
        range_min_m=range_min,
        range_max_m=range_max,
    )


# ----- CARMEN ----------------------------------------------------------------------------------


class _CarmenState:
    def __init__(self) -> None:
        self.odom: Pose2D | None = None


def _carmen_line(tokens: list[str], state: _CarmenState) -> LogRecord | None:
    kind = tokens[0]
    if kind == "ODOM":
        x, y, th = _floats(tokens[1:4])
        state.odom = Pose2D(x, y, th)
        return None
    if kind in ("FLASER", "RLASER"):
        n = int(tokens[1])
        if n < 2 or len(tokens) < 2 + n + 7:
            raise ValueError(f"{kind} with {n} beams needs {n + 9} fields, has {len(tokens)}")
        ranges = np.array(_floats(tokens[2 : 2 + n]))
        x, y, th = _floats(tokens[2 + n : 5 + n])
        stamp = _floats([tokens[8 + n]])[0]
        angles = -math.pi / 2 + np.arange(n) * (math.pi / (n - 1))
        if kind == "RLASER":
            angles = angles + math.pi  # the rear laser looks backwards
        scan = _scan(stamp, angles, ranges, CARMEN_FLASER_MAX_RANGE_M, 0.0)
        return LogRecord(scan=scan, odometry=Pose2D(x, y, th), laser_offset=_ORIGIN)
    if kind == "ROBOTLASER1" or kind.startswith("RAWLASER"):
        start, fov, _res, max_range, _acc, _mode = _floats(tokens[2:8])
        n = int(tokens[8])
        if n < 2 or len(tokens) < 9 + n + 1:
            raise ValueError(f"{kind} with {n} beams is truncated")
        ranges = np.array(_floats(tokens[9 : 9 + n]))
        n_rem = int(tokens[9 + n])
        rest = tokens[10 + n + n_rem :]
        angles = start + np.arange(n) * (fov / (n - 1))
        if kind == "ROBOTLASER1":
            if len(rest) < 12:
                raise ValueError("ROBOTLASER1 is truncated")
            lx, ly, lth, rx, ry, rth = _floats(rest[:6])
            stamp = _floats([rest[11]])[0]
            robot = Pose2D(rx, ry, rth)
            offset = robot.inverse().compose(Pose2D(lx, ly, lth))
            scan = _scan(stamp, angles, ranges, max_range, 0.0)
            return LogRecord(scan=scan, odometry=robot, laser_offset=offset)
        if len(rest) < 1:
            raise ValueError(f"{kind} lacks its timestamp")
        scan = _scan(_floats(rest[:1])[0], angles, ranges, max_range, 0.0)
        return LogRecord(scan=scan, odometry=state.odom, laser_offset=_ORIGIN)
    return None


def iter_carmen(lines: Iterable[str], stats: LogStats | None = None) -> Iterator[LogRecord]:
    """Records of a CARMEN log's laser lines (FLASER, RLASER, ROBOTLASER1, RAWLASER1..4)."""
    stats = stats if stats is not None else LogStats()
    state = _CarmenState()
    for number, line in enumerate(lines, start=1):
        stats.lines += 1
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        try:
            record = _carmen_line(tokens, state)
        except (ValueError, IndexError) as exc:
            stats.skip(number, str(exc))
            continue
        if record is not None:
            stats.scans += 1
            yield record


# ----- MINES -----------------------------------------------------------------------------------

MINES_TICKS_PER_REV = 2000
MINES_WHEEL_RADIUS_M = 0.077
MINES_HALF_AXLE_M = 0.165
MINES_LASER_OFFSET_M = 0.145
MINES_FIELD_OF_VIEW_RAD = math.radians(240.0)
MINES_FIRST_RANGE_FIELD = 24
MINES_RANGE_MAX_M = 5.6
"""The URG-04LX reads up to 5.6 m; values of a few mm are its error codes (dropped as too near)."""


def iter_mines(lines: Iterable[str], stats: LogStats | None = None) -> Iterator[LogRecord]:
    """Records of a MINES log; the odometry integrates the wheel ticks (robot centre pose).

    The number of beams is the number of fields after field 23 less the trailing one, so logs of
    another beam count read too; beams span 240° counter-clockwise, from −120° to +120°.
    """
    stats = stats if stats is not None else LogStats()
    per_tick = 2.0 * math.pi * MINES_WHEEL_RADIUS_M / MINES_TICKS_PER_REV
    offset = Pose2D(MINES_LASER_OFFSET_M, 0.0, 0.0)
    pose = Pose2D(0.0, 0.0, 0.0)
    last_ticks: tuple[float, float] | None = None
    beams: int | None = None
    for number, line in enumerate(lines, start=1):
        stats.lines += 1
        tokens = line.split()
        if not tokens or tokens[0].startswith("#"):
            continue
        try:
            values = _floats(tokens)
        except ValueError:
            stats.skip(number, "non-numeric field")
            continue
        n = len(values) - MINES_FIRST_RANGE_FIELD - 1
        if n < 2 or (beams is not None and n != beams):
            stats.skip(number, f"{len(values)} fields")
            continue
        beams = n
        stamp = values[0] * 1e-6
        left, right = values[2], values[3]
        if last_ticks is not None:
            dl = (left - last_ticks[0]) * per_tick
            dr = (right - last_ticks[1]) * per_tick
            ds = 0.5 * (dl + dr)
            dth = (dr - dl) / (2.0 * MINES_HALF_AXLE_M)
            # Midpoint integration of the differential drive.
            pose = pose.compose(Pose2D(ds * math.cos(dth / 2), ds * math.sin(dth / 2), dth))
        last_ticks = (left, right)
        ranges = np.array(values[MINES_FIRST_RANGE_FIELD : MINES_FIRST_RANGE_FIELD + n]) * 1e-3
        half = MINES_FIELD_OF_VIEW_RAD / 2
        angles = np.linspace(-half, half, n)
        scan = _scan(stamp, angles, ranges, MINES_RANGE_MAX_M, 0.0)
        stats.scans += 1
        yield LogRecord(scan=scan, odometry=pose, laser_offset=offset)


# ----- files -----------------------------------------------------------------------------------

FORMATS = ("carmen", "mines")


def read_log(path: Path, fmt: str, stats: LogStats | None = None) -> list[LogRecord]:
    """All records of a log file in ``fmt`` ("carmen" or "mines")."""
    if fmt not in FORMATS:
        raise LogFormatError(f"unknown log format {fmt!r} (known: {', '.join(FORMATS)})")
    stats = stats if stats is not None else LogStats()
    try:
        with open(path, encoding="utf-8", errors="replace") as handle:
            reader = iter_carmen if fmt == "carmen" else iter_mines
            records = list(reader(handle, stats))
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read: {exc}") from exc
    if not records:
        detail = f" ({'; '.join(stats.problems)})" if stats.problems else ""
        raise LogFormatError(f"{path}: no {fmt} scans found{detail}")
    return records
