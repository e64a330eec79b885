"""Foxglove's well-known message schemas in their JSON encoding, and builders for them.

The robot's recordings (MCAP, :mod:`onboard.recorder`), the host's recordings and the host's
live bridge (:mod:`hostlink.foxglove_bridge`) all speak the same channels, so the messages are
built here, once, from plain numbers. Each builder returns a ``dict`` that validates against
the schema named in :data:`CHANNELS` and is written as JSON (the channel's ``message_encoding``
is ``json``, the schema's ``encoding`` ``jsonschema``).

Schemas: the six ``foxglove.*`` JSON schemas are Foxglove's own files, copied unchanged from
github.com/foxglove/foxglove-sdk ``schemas/jsonschema/`` (MIT, ``foxglove_schemas/LICENSE``);
the ``snake.*`` ones are ours, in ``foxglove_schemas/snake/``. Units: metres, radians, seconds;
frames ``map`` (the SLAM's world frame), ``head`` (the head link, x forward), ``lidar`` (the
laser's frame). Timestamps are ``{"sec", "nsec"}`` on the robot's clock.

Everything here is pure: no I/O but reading the package's schema files.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"

MAP_FRAME = "map"
HEAD_FRAME = "head"
LIDAR_FRAME = "lidar"

# foxglove.Log levels
LOG_DEBUG, LOG_INFO, LOG_WARNING, LOG_ERROR, LOG_FATAL = 1, 2, 3, 4, 5
# foxglove.NumericType
INT8 = 2


@dataclass(frozen=True, slots=True)
class ChannelSpec:
    """One channel: its topic and the name of its schema (``foxglove.X`` or ``snake.X``)."""

    topic: str
    schema_name: str


CHANNELS: dict[str, ChannelSpec] = {
    c.topic: c
    for c in (
        ChannelSpec("/scan", "foxglove.LaserScan"),
        ChannelSpec("/map", "foxglove.Grid"),
        ChannelSpec("/tf", "foxglove.FrameTransform"),
        ChannelSpec("/pose", "foxglove.PoseInFrame"),
        ChannelSpec("/path", "foxglove.PosesInFrame"),
        ChannelSpec("/target", "snake.Target"),
        ChannelSpec("/events", "foxglove.Log"),
        ChannelSpec("/imu", "snake.Imu"),
        ChannelSpec("/joints", "snake.Joints"),
        ChannelSpec("/steering", "snake.Steering"),
        ChannelSpec("/status", "snake.Status"),
        ChannelSpec("/slam", "snake.SlamStep"),
        ChannelSpec("/truth/pose", "foxglove.PoseInFrame"),
        ChannelSpec("/truth/target", "foxglove.PoseInFrame"),
        ChannelSpec("/raw/lidar", "snake.RawBytes"),
        ChannelSpec("/raw/imu", "snake.RawBytes"),
        ChannelSpec("/raw/fpga", "snake.RawBytes"),
    )
}


@cache
def schema_text(name: str) -> bytes:
    """The schema's JSON text, as shipped (``foxglove.LaserScan``, ``snake.Imu``, ...)."""
    space, _, short = name.partition(".")
    if space not in ("foxglove", "snake") or not short.isidentifier():
        raise KeyError(f"no schema {name!r}")
    base = resources.files("protocol") / "foxglove_schemas"
    path = base / f"{short}.json" if space == "foxglove" else base / "snake" / f"{short}.json"
    try:
        return path.read_bytes()
    except FileNotFoundError:
        raise KeyError(f"no schema {name!r}") from None


def schema(name: str) -> dict[str, Any]:
    """The schema as a dict (its ``title`` is ``name``)."""
    out: dict[str, Any] = json.loads(schema_text(name))
    return out


def encode(message: dict[str, Any]) -> bytes:
    """A message as compact JSON. Non-finite floats have no JSON form; the builders never
    produce them, and a stray one is an error here rather than an unreadable file."""
    return json.dumps(message, separators=(",", ":"), allow_nan=False).encode()


# ----------------------------------------------------------------------------- pieces


def timestamp(t_s: float) -> dict[str, int]:
    """Seconds on the robot's clock -> foxglove ``time`` (negative times clamp to 0)."""
    ns = max(0, round(t_s * 1e9))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def nanoseconds(t_s: float) -> int:
    """Seconds -> integer nanoseconds (MCAP's log and publish times), clamped at 0."""
    return max(0, round(t_s * 1e9))


def quaternion(
    roll_rad: float = 0.0, pitch_rad: float = 0.0, yaw_rad: float = 0.0
) -> dict[str, float]:
    """ZYX Euler angles -> a unit quaternion (x, y, z, w)."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return {
        "x": sr * cp * cy - cr * sp * sy,
        "y": cr * sp * cy + sr * cp * sy,
        "z": cr * cp * sy - sr * sp * cy,
        "w": cr * cp * cy + sr * sp * sy,
    }


def pose(x_m: float, y_m: float, yaw_rad: float, z_m: float = 0.0) -> dict[str, Any]:
    """A foxglove.Pose in the plane."""
    return {"position": {"x": x_m, "y": y_m, "z": z_m}, "orientation": quaternion(yaw_rad=yaw_rad)}


# ----------------------------------------------------------------------------- messages


def laser_scan(
    t_s: float,
    ranges_m: Sequence[float],
    start_angle_rad: float,
    end_angle_rad: float,
    intensities: Sequence[float] = (),
    frame_id: str = LIDAR_FRAME,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """foxglove.LaserScan in the LiDAR's frame; ``ranges_m`` 0 where a beam returned nothing.

    Foxglove draws the beams at equal steps from ``start_angle_rad`` to ``end_angle_rad``;
    ``extra`` adds fields of our own (the exact per-beam angles and times the replay needs),
    which the schema allows and Foxglove ignores.
    """
    msg: dict[str, Any] = {
        "timestamp": timestamp(t_s),
        "frame_id": frame_id,
        "pose": pose(0.0, 0.0, 0.0),
        "start_angle": start_angle_rad,
        "end_angle": end_angle_rad,
        "ranges": list(ranges_m),
        "intensities": list(intensities),
    }
    if extra:
        msg.update(extra)
    return msg


def grid(
    t_s: float,
    origin_x_m: float,
    origin_y_m: float,
    resolution_m: float,
    width: int,
    cells: bytes,
    frame_id: str = MAP_FRAME,
) -> dict[str, Any]:
    """foxglove.Grid of one INT8 field ``occupancy`` (-1 unknown, 0 free, 100 occupied, as
    ROS's OccupancyGrid), ``width`` cells a row, row 0 at ``origin_y_m`` (y-major)."""
    import base64

    return {
        "timestamp": timestamp(t_s),
        "frame_id": frame_id,
        "pose": pose(origin_x_m, origin_y_m, 0.0),
        "column_count": width,
        "cell_size": {"x": resolution_m, "y": resolution_m},
        "row_stride": width,
        "cell_stride": 1,
        "fields": [{"name": "occupancy", "offset": 0, "type": INT8}],
        "data": base64.b64encode(cells).decode("ascii"),
    }


def frame_transform(
    t_s: float,
    parent: str,
    child: str,
    x_m: float,
    y_m: float,
    z_m: float,
    rotation: dict[str, float],
) -> dict[str, Any]:
    """foxglove.FrameTransform: ``child``'s pose in ``parent``'s frame."""
    return {
        "timestamp": timestamp(t_s),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": x_m, "y": y_m, "z": z_m},
        "rotation": rotation,
    }


def pose_in_frame(
    t_s: float, x_m: float, y_m: float, yaw_rad: float, frame_id: str = MAP_FRAME
) -> dict[str, Any]:
    """foxglove.PoseInFrame in the plane."""
    return {"timestamp": timestamp(t_s), "frame_id": frame_id, "pose": pose(x_m, y_m, yaw_rad)}


def poses_in_frame(
    t_s: float, points: Sequence[tuple[float, float]], frame_id: str = MAP_FRAME
) -> dict[str, Any]:
    """foxglove.PosesInFrame of a path: each point faces the next (the last keeps the
    previous heading); no points is no path."""
    poses = []
    yaw = 0.0
    for k, (x, y) in enumerate(points):
        if k + 1 < len(points):
            nx, ny = points[k + 1]
            if (nx, ny) != (x, y):
                yaw = math.atan2(ny - y, nx - x)
        poses.append(pose(float(x), float(y), yaw))
    return {"timestamp": timestamp(t_s), "frame_id": frame_id, "poses": poses}


_LEVELS = {
    "fault_raised": LOG_ERROR,
    "estop": LOG_ERROR,
    "battery_low": LOG_WARNING,
    "link_lost": LOG_WARNING,
    "planning_failed": LOG_WARNING,
    "target_lost": LOG_WARNING,
    "stopped": LOG_WARNING,
}


def log_level(kind: str) -> int:
    """The foxglove.Log level of an uplink event kind: faults and e-stops are errors, losses
    and failures warnings, the rest information."""
    return _LEVELS.get(kind, LOG_INFO)


def log(t_s: float, kind: str, message: str, name: str = "navigator") -> dict[str, Any]:
    """foxglove.Log of one event: ``[kind] message``."""
    return {
        "timestamp": timestamp(t_s),
        "level": log_level(kind),
        "message": f"[{kind}] {message}",
        "name": name,
        "file": "",
        "line": 0,
    }
