"""Telemetry messages from the onboard value types (for the service's publishing code).

Frames and units as in ``onboard.datatypes`` and ``protocol.uplink``: world frame, metres,
radians (degrees only in ``Joints``), stamps on the service's clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from onboard.datatypes import FloatArray, LaserScan, Path, Pose2D, wrap_angle
from protocol.uplink import Joints, PathMessage, Pose, Scan, ScanPose

MAX_PATH_POINTS = 20_000


def pose_message(pose: Pose2D, stamp_s: float, covariance: Sequence[float] | None = None) -> Pose:
    """A ``pose`` message; ``covariance`` 3x3 of (x, y, yaw) row-major, zeros when unknown."""
    cov = [float(c) if math.isfinite(c) else 0.0 for c in (covariance or [0.0] * 9)]
    return Pose(
        stamp_s=max(0.0, stamp_s),
        x_m=pose.x_m,
        y_m=pose.y_m,
        yaw_rad=wrap_angle(pose.yaw_rad),
        covariance=cov,
    )


def scan_message(scan: LaserScan, pose: Pose2D, max_beams: int) -> Scan:
    """A ``scan`` message decimated to at most ``max_beams`` beams (every k-th beam); ranges
    outside the device's valid interval become null."""
    step = max(1, math.ceil(scan.beam_count / max_beams))
    angles = scan.angles_rad[::step]
    ranges = scan.ranges_m[::step]
    valid = scan.valid_mask()[::step]
    return Scan(
        stamp_s=max(0.0, scan.stamp_s),
        pose=ScanPose(x_m=pose.x_m, y_m=pose.y_m, yaw_rad=wrap_angle(pose.yaw_rad)),
        # tolist: Python floats at once (iterating the arrays makes a numpy scalar per beam)
        angles_rad=np.asarray(angles, dtype=np.float64).tolist(),
        ranges_m=[
            r if ok else None
            for r, ok in zip(
                np.asarray(ranges, dtype=np.float64).tolist(), valid.tolist(), strict=True
            )
        ],
    )


def path_message(path: Path | None, stamp_s: float) -> PathMessage:
    """A ``path`` message (empty lists for no path); a curve longer than the protocol allows is
    decimated evenly, keeping its last point."""
    if path is None:
        return PathMessage(stamp_s=max(0.0, stamp_s), waypoints=[], curve=[])
    return PathMessage(
        stamp_s=max(0.0, stamp_s),
        waypoints=_points(path.waypoints),
        curve=_points(path.curve),
    )


def _points(points: FloatArray) -> list[tuple[float, float]]:
    if points.shape[0] > MAX_PATH_POINTS:
        keep = np.linspace(0, points.shape[0] - 1, MAX_PATH_POINTS).round().astype(int)
        points = points[keep]
    return [(float(x), float(y)) for x, y in points]


def joints_message(
    stamp_s: float, targets_rad: Sequence[float], actual_rad: Sequence[float]
) -> Joints:
    """A ``joints`` message from joint angles in radians (joint 1 first)."""
    return Joints(
        stamp_s=max(0.0, stamp_s),
        targets_deg=[math.degrees(a) for a in targets_rad],
        actual_deg=[math.degrees(a) for a in actual_rad],
    )
