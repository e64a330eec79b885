"""SimWorld ground truth: the LiDAR's pose, head state, contacts, target, determinism, lifetime.

What the LiDAR sees from its pose is the casters' (tests/simbackend/test_lidarcast.py)."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
import pybullet as pb
import pytest

from simbackend.body import BodyParams
from simbackend.scenes import (
    Arena,
    BoxObstacle,
    SceneError,
    StartPose,
    TargetSpec,
    load_scene,
)
from simbackend.world import SimWorld
from tests.simbackend.creeping import creep_step, flat_scene, run_gait, settle, small_scene

FloatArray = npt.NDArray[np.float64]


@pytest.fixture
def arena_world() -> Iterator[SimWorld]:
    w = SimWorld(small_scene(start=StartPose(x=2.5, y=3.0, yaw_deg=30.0)))
    settle(w)
    yield w
    w.close()


def test_head_state_at_rest(arena_world: SimWorld) -> None:
    hs = arena_world.head_state()
    assert hs.position_m == pytest.approx([2.5, 3.0, 0.0325], abs=2e-3)
    assert hs.rpy_rad == pytest.approx([0.0, 0.0, math.radians(30.0)], abs=1e-3)
    assert hs.specific_force_body_mps2 == pytest.approx([0.0, 0.0, 9.81], abs=0.05)
    assert hs.angular_velocity_body_radps == pytest.approx([0.0, 0.0, 0.0], abs=1e-3)
    assert np.linalg.norm(hs.quaternion_xyzw) == pytest.approx(1.0)
    origin, rot = arena_world.lidar_pose()
    assert origin == pytest.approx(hs.position_m + rot @ [0.0, 0.0, 0.12], abs=1e-9)
    pose = arena_world.head_pose_2d()
    assert (pose.x_m, pose.y_m) == pytest.approx((origin[0], origin[1]))
    assert pose.yaw_rad == pytest.approx(math.radians(30.0), abs=1e-3)


def test_specific_force_averages_to_gravity_while_creeping() -> None:
    with SimWorld(flat_scene()) as w:
        forces = []
        for _ in range(round(6.0 / w.dt_s)):
            creep_step(w)
            if w.time_s > 2.9:  # after the ramp, over whole gait periods (pi s)
                hs = w.head_state()
                _, rot = w.lidar_pose()
                forces.append(rot @ hs.specific_force_body_mps2)
        mean = np.mean(forces, axis=0)
        assert mean == pytest.approx([0.0, 0.0, 9.81], abs=0.3)
        assert np.std(np.array(forces)[:, 2]) > 0.05  # the gait does shake the head


def test_contact_count_counts_obstacle_touches() -> None:
    box = BoxObstacle(shape="box", center=(2.75, 3.0), size=(0.2, 1.0, 0.5))
    with SimWorld(small_scene(obstacles=[box])) as w:
        run_gait(w, 8.0)
        assert w.contact_count() > 0
    with SimWorld(small_scene()) as w:
        run_gait(w, 4.0)
        assert w.contact_count() == 0  # the floor is not an obstacle


def test_the_contact_shortcut_never_misses_a_contact() -> None:
    # The world asks Bullet for the robot's contacts with each body whose box comes within
    # the robot's reach, one body at a time, and skips even that test while the robot is
    # clear by a known gap. At every step, every contact Bullet has must have been found
    # near, and the pairs found must be Bullet's. The robot starts clear of the walls and the
    # box, by metres; the target then sweeps through its body.
    box = BoxObstacle(shape="box", center=(6.0, 1.0), size=(1.0, 0.2, 0.5))
    target = TargetSpec(radius=0.12, speed_mps=0.4, waypoints=[(11.0, 5.0), (1.0, 5.0)])
    scene = small_scene(
        arena=Arena(size_m=(12.0, 10.0)), start=StartPose(x=6.0, y=5.0), target=target
    )
    with SimWorld(scene.model_copy(update={"obstacles": [box]})) as w:
        assert w._near_bodies() == ()
        touching = 0
        for _ in range(round(20.0 / w.dt_s)):
            creep_step(w)
            points = pb.getContactPoints(bodyA=w.robot_id, physicsClientId=w.client_id)
            pairs = {
                (pt[3], pt[2], pt[4]) for pt in points if pt[2] not in (w._floor_id, w.robot_id)
            }
            others = {body for _, body, _ in pairs}
            if others:
                touching += 1
                missed = others - set(w._near_bodies())
                assert not missed, f"missed {missed} at t = {w.time_s:.3f} s"
            # the world's own per-body queries found exactly the pairs Bullet has
            assert w._pairs == pairs, f"t = {w.time_s:.3f} s"
        assert touching > 0
        assert w.target_contact_count() > 0


def test_target_moves_and_is_seen() -> None:
    target = TargetSpec(radius=0.12, speed_mps=0.5, waypoints=[(5.0, 3.0), (5.0, 5.0)])
    with SimWorld(small_scene(target=target)) as w:
        assert w.target_position() == pytest.approx((5.0, 3.0))
        settle(w, 2.0)
        tx, ty = w.target_position() or (math.nan, math.nan)
        assert (tx, ty) == pytest.approx((5.0, 4.0), abs=1e-6)
        assert w.capture_lidar_pose().target_xy_m == (tx, ty)
        settle(w, 4.0)
        assert w.target_position() == pytest.approx((5.0, 5.0))  # mode "stop"
    with SimWorld(small_scene()) as w:
        assert w.target_position() is None


def test_same_seed_gives_identical_trajectories_and_worlds_do_not_interfere() -> None:
    def drive(worlds: list[SimWorld], seconds: float) -> list[list[FloatArray]]:
        logs: list[list[FloatArray]] = [[] for _ in worlds]
        for _ in range(round(seconds / worlds[0].dt_s)):
            for w, log in zip(worlds, logs, strict=True):
                creep_step(w, yaw_offset_deg=10.0)
                log.append(np.concatenate([w.head_state().position_m, w.joint_angles()]))
        return logs

    with SimWorld(flat_scene(), seed=7) as a, SimWorld(flat_scene(), seed=7) as b:
        log_a, log_b = drive([a, b], 4.0)  # interleaved in one process
    with SimWorld(flat_scene(), seed=7) as c:
        (log_c,) = drive([c], 4.0)
    assert np.array_equal(np.array(log_a), np.array(log_b))
    assert np.array_equal(np.array(log_a), np.array(log_c))
    assert np.linalg.norm(log_a[-1][:2] - log_a[0][:2]) > 0.02  # it moved


def test_seed_feeds_the_rng() -> None:
    with SimWorld(flat_scene(), seed=3) as a, SimWorld(flat_scene(), seed=3) as b:
        assert a.rng.normal() == b.rng.normal()


def test_time_advances_by_the_step() -> None:
    with SimWorld(flat_scene()) as w:
        assert w.dt_s == pytest.approx(1.0 / 240.0)
        settle(w, 1.0)
        assert w.step_count == 240
        assert w.time_s == pytest.approx(1.0)


def test_closed_world_refuses_calls_and_close_is_idempotent() -> None:
    w = SimWorld(flat_scene())
    w.close()
    w.close()
    with pytest.raises(RuntimeError, match="closed"):
        w.step()
    with pytest.raises(RuntimeError, match="closed"):
        w.capture_lidar_pose()


def test_body_override_that_does_not_fit_is_refused() -> None:
    with pytest.raises(SceneError, match="start"):
        SimWorld(load_scene("open"), body=BodyParams(module_length_m=0.3))
