"""The robot's telemetry as Foxglove channels: what ``snake-host record`` and ``snake-host
foxglove`` write and serve.

:class:`TelemetryChannels` turns each uplink telemetry message (``protocol.uplink``) into
messages of the robot's recording channels (``protocol.foxglove.CHANNELS``, the same topics and
schemas as the robot's own recorder), timestamped on the robot's clock:

- ``pose`` -> ``/pose`` (foxglove.PoseInFrame) and ``/tf`` (map -> head, head -> lidar);
- ``scan`` -> ``/scan`` (foxglove.LaserScan, the uplink's decimated beams);
- ``path`` -> ``/path`` (foxglove.PosesInFrame);
- ``event`` -> ``/events`` (foxglove.Log, with levels);
- ``joints`` -> ``/joints``; ``status`` -> ``/status``;
- the map the client assembles from its tiles -> ``/map`` (foxglove.Grid), each new version.

The uplink does not carry the IMU, the steering, the SLAM's inputs or the target, so a host's
recording has no ``/imu``, ``/steering``, ``/slam`` or ``/target`` (and no replay: that needs
the robot's own recording).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pydantic import BaseModel

from hostlink.mapstate import MapSnapshot
from protocol import foxglove as fg
from protocol.uplink import Event, Joints, MapMessage, PathMessage, Pose, Scan, Status

Out = list[tuple[str, float, dict[str, Any]]]


class TelemetryChannels:
    """Telemetry in, ``(topic, stamp_s, message)`` out. ``snapshot`` gives the client's
    assembled map (``RobotClient.map_snapshot``)."""

    def __init__(self, snapshot: Callable[[], MapSnapshot | None]) -> None:
        self._snapshot = snapshot
        self._map_version: int | None = None
        self._last_stamp_s = 0.0

    def convert(self, msg: BaseModel) -> Out:
        out: Out = []
        stamp = float(getattr(msg, "stamp_s", self._last_stamp_s))
        self._last_stamp_s = max(self._last_stamp_s, stamp)
        match msg:
            case Pose():
                out.append(("/pose", stamp, fg.pose_in_frame(stamp, msg.x_m, msg.y_m, msg.yaw_rad)))
                rot = fg.quaternion(yaw_rad=msg.yaw_rad)
                out.append(
                    ("/tf", stamp, fg.frame_transform(
                        stamp, fg.MAP_FRAME, fg.HEAD_FRAME, msg.x_m, msg.y_m, 0.0, rot))
                )  # fmt: skip
                out.append(
                    ("/tf", stamp, fg.frame_transform(
                        stamp, fg.HEAD_FRAME, fg.LIDAR_FRAME, 0.0, 0.0, 0.0, fg.quaternion()))
                )  # fmt: skip
            case Scan():
                out.append(("/scan", stamp, _scan(msg)))
            case PathMessage():
                points = [(float(x), float(y)) for x, y in msg.curve]
                out.append(("/path", stamp, fg.poses_in_frame(stamp, points)))
            case Event():
                out.append(("/events", stamp, fg.log(stamp, msg.kind.value, msg.message)))
            case Joints():
                out.append(("/joints", stamp, _joints(msg)))
            case Status():
                data = msg.model_dump(mode="json", exclude={"type", "stamp_s"})
                out.append(("/status", stamp, {"timestamp": fg.timestamp(stamp), **data}))
            case MapMessage():
                pass  # the cells come in binary frames: see map_update()
        return out

    def map_update(self) -> Out:
        """``/map`` once the client holds a new complete version of the map."""
        snap = self._snapshot()
        if snap is None or snap.version == self._map_version:
            return []
        self._map_version = snap.version
        t = self._last_stamp_s
        cells = np.ascontiguousarray(snap.cells, dtype=np.int8)
        msg = fg.grid(
            t, snap.origin_x_m, snap.origin_y_m, snap.resolution_m, cells.shape[1], cells.tobytes()
        )
        msg["map_version"] = snap.version
        return [("/map", t, msg)]


def _scan(msg: Scan) -> dict[str, Any]:
    angles = np.asarray(msg.angles_rad, dtype=np.float64)
    ranges = [0.0 if r is None or not math.isfinite(r) else float(r) for r in msg.ranges_m]
    start = end = 0.0
    if angles.size:
        start = float(angles[0])
        end = start + float(np.unwrap(angles)[-1] - angles[0])
    extra = {"angles_rad": [float(a) for a in angles]}
    return fg.laser_scan(msg.stamp_s, ranges, start, end, extra=extra)


def _joints(msg: Joints) -> dict[str, Any]:
    return {
        "timestamp": fg.timestamp(msg.stamp_s),
        "commanded": [math.radians(a) for a in msg.targets_deg],
        "measured": [math.radians(a) for a in msg.actual_deg],
        "fpga_status": -1,
        "fpga_faults": -1,
        "battery_v": None,
        "connected": bool(msg.actual_deg),
    }
