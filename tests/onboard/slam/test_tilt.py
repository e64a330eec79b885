"""Levelling tilted scans with the IMU's attitude (onboard.slam.tilt)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.datatypes import ImuSample, Pose2D
from onboard.slam import HectorSlam, SlamParams
from onboard.slam.tilt import level_points
from tests.onboard.slam.synthetic import loop_path, make_scan, make_tilted_scan, office_world
from tests.onboard.slam.test_hector import _off_grid


def test_a_level_scan_is_unchanged() -> None:
    pts = np.array([[1.0, 0.0], [0.0, 2.0], [-3.0, -1.0]])
    out, keep = level_points(
        pts, np.zeros(3), np.zeros(3), lidar_height_m=0.15, floor_margin_m=0.04
    )
    assert keep.all()
    assert out == pytest.approx(pts)


def test_pitched_beams_are_projected_and_floor_hits_dropped() -> None:
    pitch = math.radians(5.0)  # nose down
    # forward beam that hit a wall 1 m away horizontally (before the floor, 1.7 m ahead)
    wall = 1.0 / math.cos(pitch)
    floor = 0.15 / math.sin(pitch)  # forward beam that reached the floor
    pts = np.array([[wall, 0.0], [floor, 0.0], [-2.0, 0.0]])
    out, keep = level_points(
        pts, np.zeros(3), np.full(3, pitch), lidar_height_m=0.15, floor_margin_m=0.04
    )
    assert keep.tolist() == [True, False, True]
    assert out[0] == pytest.approx([1.0, 0.0])
    assert out[1, 0] == pytest.approx(-2.0 * math.cos(pitch))  # the backward beam rises


def test_roll_drops_floor_hits_on_the_low_side_only() -> None:
    roll = math.radians(10.0)  # left side up: the right side (negative y) looks down
    right_floor = 0.15 / math.sin(roll)
    pts = np.array([[0.0, -right_floor], [0.0, 3.0]])
    _, keep = level_points(
        pts, np.full(2, roll), np.zeros(2), lidar_height_m=0.15, floor_margin_m=0.04
    )
    assert keep.tolist() == [False, True]


def test_slam_stays_on_track_through_a_rolled_turn() -> None:
    """The head rolls 12 deg (a turn under the creeping gait): with levelling, the pose holds."""
    world = _off_grid(office_world())
    poses = loop_path(2.0, 0.05)
    rng = np.random.default_rng(3)
    errors = {}
    for compensate in (True, False):
        slam = HectorSlam(SlamParams(tilt_compensation=compensate), poses[0])
        slam.add_imu(ImuSample(-0.01, 0.0, 0.0, 0.0))
        slam.process_scan(make_scan(world, poses[0], 0.0, rng))
        worst = 0.0
        for k, truth in enumerate(poses[1:], start=1):
            t = 0.1 * k
            roll = math.radians(12.0)
            slam.add_imu(ImuSample(t - 0.05, roll, 0.0, truth.yaw_rad - poses[0].yaw_rad))
            slam.add_imu(ImuSample(t + 0.001, roll, 0.0, truth.yaw_rad - poses[0].yaw_rad))
            scan = make_tilted_scan(world, truth, t, rng, roll_rad=roll, pitch_rad=0.0)
            update = slam.process_scan(scan)
            worst = max(worst, truth.distance_to(update.pose))
        errors[compensate] = worst
    assert errors[True] < 0.03
    assert errors[True] < errors[False]


def test_initial_pose_is_kept_when_no_imu_attitude_is_known() -> None:
    world = _off_grid(office_world())
    start = Pose2D(1.0, 1.0, 0.0)
    slam = HectorSlam(SlamParams(), start)
    update = slam.process_scan(make_scan(world, start, 0.0, np.random.default_rng(0)))
    assert update.pose.distance_to(start) < 1e-9
