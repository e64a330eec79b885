"""Telemetry from the onboard value types: the scan message decimates to every k-th beam and
sends the beams outside the device's valid interval as null."""

from __future__ import annotations

import math

import numpy as np

from onboard.datatypes import LaserScan, Pose2D
from onboard.uplink.convert import scan_message
from protocol.uplink import Scan, encode_message, parse_server_message


def test_scan_message_decimates_and_nulls_invalid_beams() -> None:
    angles = np.linspace(-3.0, 3.0, 1000)
    ranges = np.linspace(0.1, 30.0, 1000)
    ranges[7] = math.nan
    scan = LaserScan(
        stamp_s=2.5, angles_rad=angles, ranges_m=ranges, range_min_m=0.2, range_max_m=25.0
    )
    msg = scan_message(scan, Pose2D(1.0, 2.0, 7.0), max_beams=360)
    step = 3  # ceil(1000 / 360)
    assert msg.angles_rad == [float(a) for a in angles[::step]]
    assert all(type(a) is float for a in msg.angles_rad)
    expected = [float(r) if 0.2 <= r < 25.0 else None for r in ranges[::step]]  # nan: None
    assert msg.ranges_m == expected
    assert msg.ranges_m[0] is None and msg.ranges_m[-1] is None  # 0.1 m, 30 m
    assert math.isclose(msg.pose.yaw_rad, 7.0 - 2.0 * math.pi)
    back = parse_server_message(encode_message(msg))
    assert isinstance(back, Scan) and back == msg


def test_scan_message_of_an_empty_scan() -> None:
    scan = LaserScan(
        stamp_s=0.0,
        angles_rad=np.zeros(0),
        ranges_m=np.zeros(0),
        range_min_m=0.2,
        range_max_m=25.0,
    )
    msg = scan_message(scan, Pose2D(0.0, 0.0, 0.0), max_beams=360)
    assert msg.angles_rad == [] and msg.ranges_m == []
