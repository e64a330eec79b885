"""The body's footprint on the map: the strip a straight body covers, what lies beside it, where
its tail is, and the path geometry the navigator stitches its plans with.

The creeping body follows the head's track closely (DESIGN §6 "Planning"), so while it is
straight it covers a strip ``body_length_m`` long behind the head (the LiDAR), as wide as the
planner's clearance (``body_half_width_m + margin_m``) on either side of its axis. Everything
here is pure numpy on an :class:`~onboard.datatypes.OccupancyView`: lengths in metres, positions
and yaws in the map frame (x, y, m; yaw rad counter-clockwise).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from onboard.datatypes import CELL_OCCUPIED, CELL_UNKNOWN, FloatArray, OccupancyView, Path, Pose2D
from onboard.planning.params import PlannerParams

# The rear share of the body that curls in towards a turn's inner side as the body bends into
# it (random-29-5 of bench/random_scenes.py: a box beside the tail's last 0.35 m, on the
# inner side of the first turn, was touched by the tail link as the robot left).
REAR_CURL_SHARE = 1.0 / 3.0
TURN_CURVATURE_PER_M = 0.05  # a curve bending more than this (20 m radius) turns
# The body counts as straight (its strip behind the head as the body's own) while the steering
# (the yaw joints' angle, rad) is within this bend.
STRAIGHT_BODY_RAD = math.radians(2.0)


@dataclass(frozen=True, slots=True)
class Strip:
    """What counts as blocked round the body's axis: cells within ``half_width_m`` of it that
    are occupied, or unknown too with ``unknown_blocked`` (the planner's own rules)."""

    half_width_m: float
    unknown_blocked: bool

    @classmethod
    def of(cls, planner: PlannerParams) -> Strip:
        return cls(planner.body_half_width_m + planner.margin_m, not planner.unknown_is_free)


class StripCells(NamedTuple):
    """Blocked cell centres round a strip, in the frame of the pose it starts at."""

    along: FloatArray  # how far behind the pose (m, > 0 behind)
    side: FloatArray  # how far to its left (m, signed)
    near: npt.NDArray[np.bool_]  # within the strip's half-width of the segment, not ahead


class Beside(Enum):
    """Where an obstacle beside the straight body meets it as the body bends into a turn."""

    SWING_OUT = "swing_out"  # the turn's outer side, where the mid-section swings out
    TAIL_CURL = "tail_curl"  # the inner side beside the rear, where the tail curls in


@dataclass(frozen=True, slots=True)
class BesideBody:
    """The nearest obstacle beside the body for a turn: how far behind the head (m), where."""

    behind_m: float
    where: Beside
    left_turn: bool

    def describe(self) -> str:
        if self.where is Beside.SWING_OUT:
            outer = "right" if self.left_turn else "left"
            return f"on the body's {outer}, where the body swings out"
        inner = "left" if self.left_turn else "right"
        return f"beside the tail on the body's {inner}, where the tail curls in"


def blocked_centres(
    view: OccupancyView,
    lo_x: float,
    lo_y: float,
    hi_x: float,
    hi_y: float,
    *,
    unknown: bool = False,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """World centres (x, y, m) of the occupied cells of ``view`` (and the unknown ones with
    ``unknown``) among the cells that overlap the box [lo_x, hi_x] x [lo_y, hi_y]."""
    res = view.resolution_m
    rows, cols = view.shape
    x0 = max(0, math.floor((lo_x - view.origin_x_m) / res))
    x1 = min(cols, math.ceil((hi_x - view.origin_x_m) / res))
    y0 = max(0, math.floor((lo_y - view.origin_y_m) / res))
    y1 = min(rows, math.ceil((hi_y - view.origin_y_m) / res))
    if x0 >= x1 or y0 >= y1:
        return np.empty(0), np.empty(0)
    cells = view.cells[y0:y1, x0:x1]
    bad = cells == CELL_OCCUPIED
    if unknown:
        bad |= cells == CELL_UNKNOWN
    iy, ix = np.nonzero(bad)
    xs = view.origin_x_m + (ix + x0 + 0.5).astype(np.float64) * res
    ys = view.origin_y_m + (iy + y0 + 0.5).astype(np.float64) * res
    return xs, ys


def blocked_behind(
    view: OccupancyView, pose: Pose2D, length_m: float, strip: Strip, *, whole_strip: bool
) -> StripCells | None:
    """The blocked cells round the segment ``length_m`` straight back from ``pose``: how far
    behind ``pose`` each centre lies, how far to its left (signed), and whether it is within
    ``strip.half_width_m`` (and half a cell with ``whole_strip``) of the segment and not ahead
    of ``pose``. None with ``whole_strip`` when the strip leaves the map (nothing is known
    there)."""
    half = strip.half_width_m
    c, sn = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    tail_x, tail_y = pose.x_m - length_m * c, pose.y_m - length_m * sn
    lo_x, hi_x = min(pose.x_m, tail_x) - half, max(pose.x_m, tail_x) + half
    lo_y, hi_y = min(pose.y_m, tail_y) - half, max(pose.y_m, tail_y) + half
    rows, cols = view.shape
    res = view.resolution_m
    if whole_strip and (
        view.origin_x_m > lo_x
        or view.origin_y_m > lo_y
        or view.origin_x_m + cols * res < hi_x
        or view.origin_y_m + rows * res < hi_y
    ):
        return None
    cx, cy = blocked_centres(view, lo_x, lo_y, hi_x, hi_y, unknown=strip.unknown_blocked)
    # each such cell's centre in the pose's frame: how far behind it (along > 0) and how
    # far to its left
    dx, dy = cx - pose.x_m, cy - pose.y_m
    along = -(dx * c + dy * sn)
    side = -dx * sn + dy * c
    within = np.clip(along, 0.0, length_m)
    reach = half + (0.5 * res if whole_strip else 0.0)
    near = (np.hypot(along - within, side) <= reach) & (along >= 0.0)
    return StripCells(along, side, near)


def clear_behind(view: OccupancyView, pose: Pose2D, length_m: float, strip: Strip) -> bool:
    """No blocked cell within the strip round the segment ``length_m`` straight back from
    ``pose``, and all of that strip on the map."""
    cells = blocked_behind(view, pose, length_m, strip, whole_strip=True)
    return cells is not None and not bool(np.any(cells.near))


def nearest_beside(
    view: OccupancyView,
    pose: Pose2D,
    left_turn: bool,
    *,
    body_length_m: float,
    swing_m: float,
    strip: Strip,
) -> BesideBody | None:
    """The nearest obstacle beside the straight body lying back from ``pose`` where it moves
    sideways as it bends into a turn; None if there is none. The mid-section swings out:
    obstacles on the turn's outer side (the right for a left turn) within the strip's
    half-width of the body's axis moved ``swing_m`` outwards count. Its rear curls in, as a
    trailer cuts a corner: obstacles on the inner side within the half-width of the axis
    beside the rear ``REAR_CURL_SHARE`` of the body count too. On a tie the tail's wins."""
    length = body_length_m
    out = -1.0 if left_turn else 1.0  # the outer side's sign along the left normal
    c, sn = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    found: list[BesideBody] = []
    cells = blocked_behind(view, pose, length, strip, whole_strip=False)
    if cells is not None:
        near = cells.near & (out * cells.side < 0.0)
        near &= cells.along >= (1.0 - REAR_CURL_SHARE) * length
        if np.any(near):
            behind = float(np.min(np.clip(cells.along[near], 0.0, length)))
            found.append(BesideBody(behind, Beside.TAIL_CURL, left_turn))
    moved = Pose2D(pose.x_m - out * swing_m * sn, pose.y_m + out * swing_m * c, pose.yaw_rad)
    cells = blocked_behind(view, moved, length, strip, whole_strip=False)
    if cells is not None:
        # only what lies on the outer side of the body's own axis: the mid-section swings
        # away from the inner side
        near = cells.near & (out * cells.side + swing_m > 0.0)
        if np.any(near):
            behind = float(np.min(np.clip(cells.along[near], 0.0, length)))
            found.append(BesideBody(behind, Beside.SWING_OUT, left_turn))
    return min(found, key=lambda b: b.behind_m) if found else None


def tail_pose(
    trail: Sequence[tuple[float, float]], head: Pose2D, body_length_m: float
) -> Pose2D | None:
    """Where the tail end is and which way the body points there, ``body_length_m`` back from
    ``head`` along the head's track ``trail`` (x, y, m; newest last); None while the track is
    shorter than that."""
    left = body_length_m
    ahead = (head.x_m, head.y_m)
    for point in reversed(trail):
        step = math.dist(point, ahead)
        if step >= left and step > 0.0:
            f = left / step
            tail = (ahead[0] + (point[0] - ahead[0]) * f, ahead[1] + (point[1] - ahead[1]) * f)
            yaw = math.atan2(ahead[1] - point[1], ahead[0] - point[0])
            return Pose2D(tail[0], tail[1], yaw)
        left -= step
        ahead = point
    return None


def length_m(curve: FloatArray) -> float:
    """The length (m) of a polyline of (x, y) samples."""
    return float(np.hypot(*np.diff(curve, axis=0).T).sum())


def arc_length_at(path: Path, index: int) -> float:
    """Arc length (m) of ``path.curve`` from its first sample to sample ``index``."""
    curve = path.curve[: max(0, int(index)) + 1]
    if curve.shape[0] < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(curve, axis=0).T)))


def first_turn(path: Path) -> tuple[float, bool] | None:
    """Where (m along the curve) the path's first turn begins (curvature above
    ``TURN_CURVATURE_PER_M``) and whether it turns left; None for a straight path or one
    without curvature."""
    k = path.curvature_per_m
    if k is None:
        return None
    turning = np.flatnonzero(np.abs(k) > TURN_CURVATURE_PER_M)
    if turning.size == 0:
        return None
    i = int(turning[0])
    return length_m(path.curve[: i + 1]), bool(k[i] > 0.0)


def straight_ahead(pose: Pose2D, length: float, spacing_m: float) -> Path:
    """The straight path ``length`` m ahead of ``pose`` along its heading, sampled about every
    ``spacing_m`` (at least its two ends), curvature zero."""
    c, sn = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    steps = max(2, math.ceil(length / spacing_m) + 1)
    f = np.linspace(0.0, 1.0, steps)[:, None]
    line = np.array([pose.x_m, pose.y_m]) + f * np.array([length * c, length * sn])
    return Path(waypoints=line[[0, -1]], curve=line, curvature_per_m=np.zeros(steps))


def stitched(old: Path, from_index: int, to_index: int, new: Path) -> Path:
    """``old``'s curve from sample ``from_index`` to ``to_index`` (where ``new`` starts),
    then ``new``: the path the robot drives after a replan that kept the stretch ahead."""
    i0 = min(max(0, int(from_index)), int(to_index) - 1)
    head = old.curve[i0:to_index]
    curve = np.vstack([head, new.curve])
    curvature = None
    if new.curvature_per_m is not None:
        before = (
            old.curvature_per_m[i0:to_index]
            if old.curvature_per_m is not None
            else np.zeros(head.shape[0])
        )
        curvature = np.concatenate([before, new.curvature_per_m])
    waypoints = np.vstack([old.curve[i0], new.waypoints])
    return Path(waypoints=waypoints, curve=curve, curvature_per_m=curvature)
