"""HectorSlam on scans ray-cast in a known world along a known path, and on bad input."""

from __future__ import annotations

import itertools
import math
from pathlib import Path

import numpy as np
import pytest

from onboard.datatypes import CELL_OCCUPIED, ImuSample, LaserScan, Pose2D, wrap_angle
from onboard.mapstore import load_map, save_map
from onboard.slam import HectorSlam, SlamParams
from tests.onboard.slam.synthetic import (
    World,
    loop_path,
    make_scan,
    make_tilted_scan,
    office_world,
)


def _off_grid(world: World, dx: float = 0.013, dy: float = 0.031) -> World:
    """The world moved by a fraction of a cell, so walls do not lie on cell boundaries."""
    s, c = world.segments.copy(), world.circles.copy()
    s[:, [0, 2]] += dx
    s[:, [1, 3]] += dy
    c[:, 0] += dx
    c[:, 1] += dy
    return World(s, c)


def _run(
    world: World, poses: list[Pose2D], seed: int = 1, params: SlamParams | None = None
) -> tuple[HectorSlam, np.ndarray]:
    rng = np.random.default_rng(seed)
    slam = HectorSlam(params or SlamParams(), poses[0])
    errors = []
    for k, truth in enumerate(poses):
        update = slam.process_scan(make_scan(world, truth, 0.1 * k, rng))
        assert update.match_ok, (k, update.reason)
        errors.append(truth.distance_to(update.pose))
    return slam, np.array(errors)


@pytest.fixture(scope="module")
def twenty_metres() -> tuple[HectorSlam, np.ndarray]:
    return _run(_off_grid(office_world()), loop_path(20.0, 0.05))


def test_absolute_trajectory_error_over_20_m_is_at_most_2_cm(
    twenty_metres: tuple[HectorSlam, np.ndarray],
) -> None:
    _, errors = twenty_metres
    rmse = math.sqrt(float(np.mean(errors**2)))
    assert rmse <= 0.02, rmse
    assert errors.max() < 0.04


def test_map_walls_land_where_the_world_has_them(
    twenty_metres: tuple[HectorSlam, np.ndarray],
) -> None:
    slam, _ = twenty_metres
    view = slam.occupancy_view()
    world = _off_grid(office_world())
    # Sample the outer walls densely: most samples lie within one cell of an occupied cell.
    seg = world.segments[:4]
    t = np.linspace(0.02, 0.98, 400)
    pts = np.concatenate([s[:2] + t[:, None] * (s[2:] - s[:2]) for s in seg])
    occ = view.occupied()
    hits = 0
    for x, y in pts:
        ix, iy = view.world_to_cell(x, y)
        hits += bool(occ[iy - 1 : iy + 2, ix - 1 : ix + 2].any())
    assert hits / len(pts) > 0.85  # some wall stretches are hidden behind boxes
    # And no phantom walls: the path's own cells are free.
    for p in loop_path(20.0, 0.5):
        ix, iy = view.world_to_cell(p.x_m, p.y_m)
        assert view.cells[iy, ix] != CELL_OCCUPIED


def test_coarser_view_and_changed_tiles(twenty_metres: tuple[HectorSlam, np.ndarray]) -> None:
    slam, _ = twenty_metres
    fine = slam.occupancy_view()
    coarse = slam.occupancy_view(0.2)
    assert coarse.resolution_m == pytest.approx(0.2)
    k = round(0.2 / fine.resolution_m)
    assert coarse.shape == (fine.shape[0] // k, fine.shape[1] // k)
    assert coarse.occupied().sum() > 0
    with pytest.raises(ValueError):
        slam.occupancy_view(0.07)
    tiles = slam.changed_tiles(0)
    assert tiles and all(t.cells.shape[0] <= 64 for t in tiles)
    covered = sum(int(np.count_nonzero(t.cells >= 0)) for t in tiles)
    assert covered == int(np.count_nonzero(fine.cells >= 0))
    assert slam.changed_tiles(slam.map_version) == []


def test_only_moved_tiles_change_after_one_more_update() -> None:
    world = _off_grid(office_world())
    poses = loop_path(1.0, 0.05)
    slam, _ = _run(world, poses)
    version = slam.map_version
    rng = np.random.default_rng(5)
    far = Pose2D(poses[-1].x_m + 0.5, poses[-1].y_m + 0.05, poses[-1].yaw_rad)
    for k in range(11):
        step = Pose2D(poses[-1].x_m + 0.05 * k, poses[-1].y_m + 0.005 * k, poses[-1].yaw_rad)
        slam.process_scan(make_scan(world, step, 10.0 + 0.1 * k, rng))
    assert slam.map_version > version
    changed = slam.changed_tiles(version)
    assert 0 < len(changed) < len(slam.changed_tiles(0))
    assert far.distance_to(slam.pose) < 0.1


def test_map_updates_follow_the_motion_thresholds() -> None:
    world = _off_grid(office_world())
    poses = loop_path(2.0, 0.05)
    rng = np.random.default_rng(2)
    slam = HectorSlam(SlamParams(), poses[0])
    updated = [
        slam.process_scan(make_scan(world, p, 0.1 * k, rng)).map_updated
        for k, p in enumerate(poses)
    ]
    assert updated[0]
    # 2 m in 0.05 m steps with 0.4 m between updates: about five updates, none on consecutive scans.
    assert 4 <= sum(updated) <= 7
    assert not any(a and b for a, b in itertools.pairwise(updated))


def test_gyro_seeds_a_fast_turn() -> None:
    """Turning 0.35 rad between scans on the spot: the gyro prediction makes the match work."""
    world = _off_grid(office_world())
    rng = np.random.default_rng(3)
    start = Pose2D(2.0, 2.0, 0.0)
    slam = HectorSlam(SlamParams(), start)
    rate = 3.5  # rad/s, 0.35 rad per 0.1 s scan
    t = 0.0
    yaw = 0.0
    slam.process_scan(make_scan(world, start, t, rng))
    for _ in range(12):
        for _ in range(10):
            t += 0.01
            yaw += rate * 0.01
            slam.add_imu(ImuSample(t, 0.0, 0.0, yaw, rate_radps=(0.0, 0.0, rate)))
        truth = Pose2D(2.0, 2.0, wrap_angle(yaw))
        update = slam.process_scan(make_scan(world, truth, t, rng))
        assert update.match_ok, update.reason
        assert abs(wrap_angle(update.pose.yaw_rad - truth.yaw_rad)) < 0.01
        assert truth.distance_to(update.pose) < 0.03


def _distorted_scan(world: World, end: Pose2D, rate: float, t_end: float) -> LaserScan:
    """A 0.1 s revolution while turning at ``rate`` rad/s: each beam from its own pose."""
    rng = np.random.default_rng(9)
    beams = 1600
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    times = t_end - 0.1 + 0.1 * (np.arange(beams) + 1) / beams
    ranges = np.empty(beams)
    for chunk in np.array_split(np.arange(beams), 80):
        yaw = end.yaw_rad + rate * (times[chunk[0]] - t_end)
        ranges[chunk] = world.cast(end.x_m, end.y_m, angles[chunk] + yaw, 25.0)
    ranges += rng.normal(0.0, 0.005, beams)
    ranges[~np.isfinite(ranges)] = np.nan
    return LaserScan(t_end, angles, ranges, point_times_s=times)


def test_per_point_times_undo_the_distortion_of_a_turn() -> None:
    world = _off_grid(office_world())
    rng = np.random.default_rng(4)
    start = Pose2D(1.0, 3.0, 0.0)
    rate = 1.5
    errors = {}
    for use_times in (False, True):
        slam = HectorSlam(SlamParams(), start)
        slam.process_scan(make_scan(world, start, 0.0, rng))
        t, yaw = 0.0, 0.0
        for _ in range(20):
            t += 0.01
            yaw += rate * 0.01
            slam.add_imu(ImuSample(t, 0.0, 0.0, yaw, rate_radps=(0.0, 0.0, rate)))
        scan = _distorted_scan(world, Pose2D(1.0, 3.0, yaw), rate, t)
        if not use_times:
            scan = LaserScan(scan.stamp_s, scan.angles_rad, scan.ranges_m)
        update = slam.process_scan(scan)
        errors[use_times] = abs(wrap_angle(update.pose.yaw_rad - yaw))
    assert errors[True] < 0.004
    assert errors[True] < 0.3 * errors[False]


def test_a_last_beam_stamped_a_revolution_early_does_not_move_the_scan_back() -> None:
    # A revolution whose last angle wrapped past 360 deg gets its last beam (and the scan's
    # stamp) timed at the revolution's start; the scan's time must stay its latest beam's, and
    # the poses those of the same scans with their true times.
    world = _off_grid(office_world())
    poses: dict[bool, list[Pose2D]] = {}
    for early in (False, True):
        rng = np.random.default_rng(6)
        pose = Pose2D(1.0, 3.0, 0.0)
        slam = HectorSlam(SlamParams(), pose)
        poses[early] = []
        for k in range(4):
            scan = make_scan(world, pose, 0.1 * k, rng)
            times = np.linspace(0.1 * k - 0.1, 0.1 * k, scan.beam_count)
            stamp = scan.stamp_s
            if early:
                times[-1] -= 0.1
                stamp = float(times[-1])
            update = slam.process_scan(
                LaserScan(stamp, scan.angles_rad, scan.ranges_m, point_times_s=times)
            )
            assert update.match_ok, update.reason
            assert update.stamp_s == pytest.approx(float(times.max()))
            poses[early].append(update.pose)
    for a, b in zip(poses[False], poses[True], strict=True):
        assert a.distance_to(b) < 1e-3


def test_tilted_head_scans_are_matched_but_not_mapped() -> None:
    world = _off_grid(office_world())
    poses = loop_path(1.0, 0.1)
    rng = np.random.default_rng(6)
    slam = HectorSlam(SlamParams(), poses[0])
    t = 0.0
    for k, truth in enumerate(poses):
        t = 0.1 * k
        pitch = math.radians(10.0) if k > 0 else 0.0
        slam.add_imu(ImuSample(t - 0.001, 0.0, pitch, 0.0))
        version = slam.map_version
        scan = make_tilted_scan(world, truth, t, rng, roll_rad=0.0, pitch_rad=pitch)
        update = slam.process_scan(scan)
        if k > 0:
            assert update.gated and not update.map_updated
            assert slam.map_version == version
            assert "tilted" in update.reason
            assert truth.distance_to(update.pose) < 0.05
    slam.add_imu(ImuSample(t + 0.05, math.radians(1.0), 0.0, 0.0))
    level = slam.process_scan(make_scan(world, poses[-1], t + 0.1, rng))
    assert not level.gated and level.map_updated


def test_one_bad_tilted_match_does_not_throw_the_later_predictions_off() -> None:
    """A tilted scan whose match lands 0.12 m off (accepted: within max_correction_m) moves the
    pose, but 1.2 m/s is no motion of this robot (> max_speed_mps): the motion estimate stays,
    and the next level scans match at once. (Taken as motion, clamped to max_speed_mps, each
    later prediction ran 5 cm a scan ahead, too far to match: the SLAM dead-reckoned away.)"""
    world = _off_grid(office_world())
    poses = loop_path(0.6, 0.003)  # creeping, 3 cm/s at 10 Hz
    rng = np.random.default_rng(12)
    slam = HectorSlam(SlamParams(), poses[0])
    bad = 120
    for k, truth in enumerate(poses):
        t = 0.1 * k
        pitch = math.radians(3.0) if k == bad else 0.0
        slam.add_imu(ImuSample(t - 0.001, 0.0, pitch, 0.0))
        if k == bad:
            off = Pose2D(truth.x_m, truth.y_m + 0.12, truth.yaw_rad)
            scan = make_tilted_scan(world, off, t, rng, roll_rad=0.0, pitch_rad=pitch)
        else:
            scan = make_scan(world, truth, t, rng)
        update = slam.process_scan(scan)
        if k == bad:
            assert update.gated and update.match_ok and truth.distance_to(update.pose) > 0.08
            continue
        assert update.match_ok, (k, update.reason)
        if k > bad + 1:
            assert truth.distance_to(update.pose) < 0.01, k


def _bad_scans() -> list[LaserScan]:
    n = 1600
    a = np.linspace(-math.pi, math.pi, n, endpoint=False)
    return [
        LaserScan(1.0, np.empty(0), np.empty(0)),
        LaserScan(1.1, a, np.full(n, np.nan)),
        LaserScan(1.2, a, -np.abs(np.random.default_rng(0).normal(2.0, 1.0, n))),
        LaserScan(1.3, a, np.full(n, 25.0)),
        LaserScan(1.4, a, np.full(n, np.inf)),
        LaserScan(1.5, np.full(n, np.nan), np.full(n, 3.0)),
        LaserScan(1.6, a, np.full(n, 1e9)),
        LaserScan(1.7, a, np.full(n, 0.1)),
    ]


def test_bad_scans_do_not_raise_move_the_pose_or_touch_the_map() -> None:
    world = _off_grid(office_world())
    poses = loop_path(0.5, 0.05)
    slam, _ = _run(world, poses)
    before = slam.occupancy_view()
    pose = slam.pose
    for scan in _bad_scans():
        update = slam.process_scan(scan)
        assert not update.match_ok and not update.map_updated and update.reason
        assert pose.distance_to(update.pose) < 0.5  # dead-reckoned with the last velocity
        assert np.all(np.isfinite(update.covariance))
    np.testing.assert_array_equal(slam.occupancy_view().cells, before.cells)
    back_in_time = slam.process_scan(make_scan(world, poses[-1], 0.0, np.random.default_rng(1)))
    assert not back_in_time.match_ok
    # Good scans again: tracking resumes.
    rng = np.random.default_rng(8)
    for k, truth in enumerate(loop_path(1.0, 0.05)[10:], start=1):
        update = slam.process_scan(make_scan(world, truth, 2.0 + 0.1 * k, rng))
    assert truth.distance_to(update.pose) < 0.03


@pytest.mark.parametrize("jump", [(-2.0, 0.3), (0.0, 2.0), (0.0, -2.0), (2.0, 0.0)])
def test_sudden_2_m_jump_is_rejected_and_the_map_kept(jump: tuple[float, float]) -> None:
    world = _off_grid(office_world())
    poses = loop_path(5.0, 0.05)
    slam, _ = _run(world, poses)
    before = slam.occupancy_view().cells.copy()
    last = poses[-1]
    jumped = Pose2D(last.x_m + jump[0], last.y_m + jump[1], last.yaw_rad)
    rng = np.random.default_rng(11)
    update = slam.process_scan(make_scan(world, jumped, 100.0, rng))
    assert not update.match_ok and not update.map_updated and update.reason
    assert last.distance_to(update.pose) < 0.5
    np.testing.assert_array_equal(slam.occupancy_view().cells, before)
    again = slam.process_scan(make_scan(world, last, 100.1, rng))
    assert again.match_ok and last.distance_to(again.pose) < 0.03


def test_nonsense_imu_samples_are_ignored() -> None:
    slam = HectorSlam(SlamParams())
    slam.add_imu(ImuSample(1.0, math.nan, 0.0, 0.0))
    slam.add_imu(ImuSample(1.0, 0.0, 2.0, 0.0))
    slam.add_imu(ImuSample(math.inf, 0.0, 0.0, 0.0))
    world = _off_grid(office_world())
    update = slam.process_scan(make_scan(world, Pose2D(0, 0, 0), 1.0, np.random.default_rng(0)))
    assert update.match_ok and not update.gated and update.map_updated


def test_localisation_only_on_a_saved_and_loaded_map(
    tmp_path: Path, twenty_metres: tuple[HectorSlam, np.ndarray]
) -> None:
    slam, _ = twenty_metres
    save_map(slam.occupancy_view(), tmp_path / "office.yaml")
    view = load_map(tmp_path / "office.yaml")
    np.testing.assert_array_equal(view.cells, slam.occupancy_view().cells)
    world = _off_grid(office_world())
    poses = loop_path(3.0, 0.05)[20:]
    start = Pose2D(poses[0].x_m + 0.08, poses[0].y_m - 0.06, poses[0].yaw_rad + 0.04)
    loc = HectorSlam.from_map(view, SlamParams(), start)
    version = loc.map_version
    rng = np.random.default_rng(12)
    errors = []
    for k, truth in enumerate(poses):
        update = loc.process_scan(make_scan(world, truth, 0.1 * k, rng))
        assert update.match_ok and not update.map_updated
        errors.append(truth.distance_to(update.pose))
    assert loc.map_version == version
    assert max(errors[3:]) < 0.03


def test_the_map_grows_as_the_robot_explores() -> None:
    world = _off_grid(office_world())
    poses = loop_path(3.0, 0.05)
    params = SlamParams(map_size_m=(4.0, 4.0), map_growth_step_m=2.0)
    slam, errors = _run(world, poses, params=params)
    view = slam.occupancy_view()
    width_m = view.shape[1] * view.resolution_m
    assert width_m >= 16.0
    assert float(np.sqrt(np.mean(errors**2))) < 0.03


def test_fixed_size_map_drops_what_does_not_fit() -> None:
    world = _off_grid(office_world())
    params = SlamParams(map_size_m=(9.6, 9.6), map_grows=False)
    slam, errors = _run(world, loop_path(1.0, 0.05), params=params)
    side = round(9.6 / params.map_resolution_m)
    assert slam.occupancy_view().shape == (side, side)
    assert errors.max() < 0.05


def test_bad_initial_pose_is_refused() -> None:
    with pytest.raises(ValueError):
        HectorSlam(SlamParams(), Pose2D(math.nan, 0.0, 0.0))
    with pytest.raises(ValueError):
        SlamParams(map_size_m=(0.0, 5.0))


def test_an_obstacle_nearer_than_the_match_range_is_mapped_but_not_matched() -> None:
    """Points from map_min_range_m (0.2 m) to min_range_m (0.4 m) reach the map only."""
    base = office_world()
    wall = np.array([[-1.7, -0.3, -1.7, 0.3]])  # 0.3 m in front of the laser
    world = World(np.vstack([base.segments, wall]), base.circles)
    start = Pose2D(-2.0, 0.0, 0.0)

    def wall_cells(params: SlamParams, range_min_m: float = 0.15) -> tuple[int, int]:
        scan = make_scan(world, start, 0.0, np.random.default_rng(3))
        scan = LaserScan(
            scan.stamp_s,
            scan.angles_rad,
            scan.ranges_m,
            range_min_m=range_min_m,
            range_max_m=scan.range_max_m,
        )
        slam = HectorSlam(params, start)
        update = slam.process_scan(scan)
        view = slam.occupancy_view()
        hits = 0
        for y in np.arange(-0.2, 0.21, 0.05):  # all nearer than 0.4 m
            ix, iy = view.world_to_cell(-1.7, float(y))
            hits += int(np.any(view.cells[iy - 1 : iy + 2, ix - 1 : ix + 2] == CELL_OCCUPIED))
        far = int(np.count_nonzero(scan.ranges_m >= max(0.4, range_min_m)))
        assert update.points_used == far  # the near wall's points are not matched
        return hits, update.points_used

    mapped, used = wall_cells(SlamParams())
    assert mapped == 9  # every 5 cm of the wall's face
    assert wall_cells(SlamParams(map_min_range_m=0.4))[0] == 0  # mapped from 0.4 m: a gap
    assert wall_cells(SlamParams(), range_min_m=0.45)[0] == 0  # inside the blind zone
    assert used > 1000
