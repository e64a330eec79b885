"""SimWorld ground truth: LiDAR ranges, head state, contacts, target, determinism, lifetime."""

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
    CylinderObstacle,
    Goal,
    Scene,
    SceneError,
    StartPose,
    TargetSpec,
    load_scene,
)
from simbackend.world import LidarCaster, SimWorld
from tests.simbackend.creeping import creep_step, flat_scene, run_gait

FloatArray = npt.NDArray[np.float64]


def _scene(**kw: object) -> Scene:
    base: dict[str, object] = {
        "name": "test",
        "arena": Arena(size_m=(8.0, 6.0)),
        "start": StartPose(x=2.5, y=3.0),
        "goals": [Goal(x=6.0, y=3.0)],
    }
    base.update(kw)
    return Scene.model_validate(base)


def _settle(world: SimWorld, seconds: float = 0.5) -> None:
    for _ in range(round(seconds / world.dt_s)):
        world.step()


def _arena_ranges(origin: FloatArray, dirs: FloatArray, sx: float, sy: float) -> FloatArray:
    """Distances from origin along unit dirs (N, 3) to the walls x=0, x=sx, y=0, y=sy, floor."""
    out = np.full(len(dirs), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for axis, hi in ((0, sx), (1, sy)):
            d = dirs[:, axis]
            t = np.where(d > 0, (hi - origin[axis]) / d, (0.0 - origin[axis]) / d)
            out = np.minimum(out, np.where(np.abs(d) > 1e-12, t, np.inf))
        tz = np.where(dirs[:, 2] < -1e-12, -origin[2] / dirs[:, 2], np.inf)
    return np.asarray(np.minimum(out, tz), dtype=np.float64)


@pytest.fixture(params=["analytic", "bullet"])
def arena_world(request: pytest.FixtureRequest) -> Iterator[SimWorld]:
    w = SimWorld(_scene(start=StartPose(x=2.5, y=3.0, yaw_deg=30.0)), lidar_caster=request.param)
    _settle(w)
    yield w
    w.close()


def test_lidar_caster_is_chosen_by_name() -> None:
    with SimWorld(flat_scene()) as w:
        assert w.lidar_caster == "analytic"
    with SimWorld(flat_scene(), lidar_caster="bullet") as w:
        assert w.lidar_caster == "bullet"
    with pytest.raises(ValueError, match="lidar_caster"):
        SimWorld(flat_scene(), lidar_caster="gjk")  # type: ignore[arg-type]


@pytest.mark.parametrize("caster", ["analytic", "bullet"])
def test_captured_beams_cast_later_in_one_go_equal_casts_at_each_step(caster: LidarCaster) -> None:
    # The beams of each step, from that step's pose and target position, bit for bit.
    base = load_scene("target")
    assert base.target is not None
    fast = base.target.model_copy(update={"speed_mps": 0.5, "start_delay_s": 0.0})
    scene = base.model_copy(update={"target": fast})
    with SimWorld(scene, lidar_caster=caster) as now, SimWorld(scene, lidar_caster=caster) as later:
        assert later.uses_range_hints == (caster == "bullet")
        expected, shots = [], []
        for k in range(60):
            for w in (now, later):
                creep_step(w)
            angles = np.arange(k * 67, (k + 1) * 67) * (2.0 * math.pi / 1600.0)
            expected.append(now.cast_lidar(angles))
            shots.append(later.capture_lidar(angles))
        later.resolve_lidar(shots)
        assert all(
            np.array_equal(shot.ranges, ranges)  # type: ignore[arg-type]
            for shot, ranges in zip(shots, expected, strict=True)
        )
        assert np.isfinite(np.concatenate(expected)).mean() > 0.9


def test_beams_of_kept_poses_cast_in_one_go_equal_casts_at_each_step() -> None:
    # What the LiDAR emulator does: keep each step's pose, cast the chunk when it is sent.
    base = load_scene("target")
    assert base.target is not None
    fast = base.target.model_copy(update={"speed_mps": 0.5, "start_delay_s": 0.0})
    scene = base.model_copy(update={"target": fast})
    with SimWorld(scene) as now, SimWorld(scene) as later:
        assert later.casts_later
        expected, poses, counts, angles = [], [], [], []
        for k in range(60):
            for w in (now, later):
                creep_step(w)
            n = 66 + k % 3  # steps hold 66 to 68 beams
            step_angles = np.arange(k * 67, k * 67 + n) * (2.0 * math.pi / 1600.0)
            expected.append(now.cast_lidar(step_angles))
            poses.append(later.capture_lidar_pose())
            counts.append(n)
            angles.append(step_angles)
        ranges = later.cast_lidar_poses(np.concatenate(angles), poses, counts)
        assert np.array_equal(ranges, np.concatenate(expected))
        assert np.isfinite(ranges).mean() > 0.9
        # one pose alone, and no beams at all
        assert np.array_equal(
            later.cast_lidar_poses(angles[-1], poses[-1:], counts[-1:]), ranges[-68:]
        )
        assert later.cast_lidar_poses(np.empty(0), [], []).shape == (0,)


def test_casting_kept_poses_refuses_bad_input_and_bullets_caster() -> None:
    with SimWorld(flat_scene()) as w:
        pose = w.capture_lidar_pose()
        with pytest.raises(ValueError, match="counts"):
            w.cast_lidar_poses(np.zeros(3), [pose], [2])
        with pytest.raises(ValueError, match="counts"):
            w.cast_lidar_poses(np.zeros(3), [pose, pose], [3])
        with pytest.raises(ValueError, match="finite"):
            w.cast_lidar_poses(np.array([0.0, math.nan]), [pose], [2])
        with pytest.raises(ValueError, match="max_range_m"):
            w.cast_lidar_poses(np.zeros(2), [pose], [2], max_range_m=0.0)
    with SimWorld(flat_scene(), lidar_caster="bullet") as w:
        assert not w.casts_later
        with pytest.raises(RuntimeError, match="pose of now"):
            w.cast_lidar_poses(np.zeros(1), [w.capture_lidar_pose()], [1])


def test_lidar_ranges_to_known_walls_are_exact(arena_world: SimWorld) -> None:
    origin, rot = arena_world.lidar_pose()
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    ranges = arena_world.cast_lidar(angles)
    local = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    expected = _arena_ranges(origin, local @ rot.T, 8.0, 6.0)
    assert np.all(np.isfinite(ranges))
    assert np.max(np.abs(ranges - expected)) < 1e-3


def test_lidar_beyond_max_range_is_inf(arena_world: SimWorld) -> None:
    r = arena_world.cast_lidar(np.array([0.0, math.pi]), max_range_m=0.5)
    assert np.all(np.isinf(r))


def test_lidar_rejects_bad_input_and_accepts_empty(arena_world: SimWorld) -> None:
    assert arena_world.cast_lidar(np.array([])).shape == (0,)
    with pytest.raises(ValueError, match="finite"):
        arena_world.cast_lidar(np.array([0.0, math.nan]))
    with pytest.raises(ValueError, match="max_range_m"):
        arena_world.cast_lidar(np.array([0.0]), max_range_m=0.0)


def test_range_hints_change_cost_not_ranges() -> None:
    # Good, short, long, missing and nonsense hints, from poses all over a scene with
    # boxes, yawed boxes and cylinders: the same beams hit, at the same range within
    # Bullet's GJK ray-cast tolerance (a full-length cast is itself up to ~1 cm off a true
    # cylinder at grazing incidence, p99 3 mm; boxes well under 1 mm).
    rng = np.random.default_rng(3)
    diffs: list[float] = []
    with SimWorld(load_scene("cluttered"), lidar_caster="bullet") as w:
        sx, sy = w.scene.arena.size_m
        for _ in range(40):
            pos = [rng.uniform(0.3, sx - 0.3), rng.uniform(0.3, sy - 0.3), 0.04]
            rpy = [rng.normal(0.0, 0.05), rng.normal(0.0, 0.05), rng.uniform(-math.pi, math.pi)]
            pb.resetBasePositionAndOrientation(
                w.robot_id, pos, pb.getQuaternionFromEuler(rpy), physicsClientId=w.client_id
            )
            w.step()
            angles = rng.uniform(0.0, 2.0 * math.pi, 120)
            full = w.cast_lidar(angles)
            offsets = rng.choice([0.0, -0.5, -3.0, 0.2, 4.0, math.nan, math.inf], size=120)
            hint = np.where(np.isfinite(full), full, 3.0) + offsets
            hinted = w.cast_lidar(angles, range_hint_m=hint)
            assert np.array_equal(np.isfinite(full), np.isfinite(hinted))
            hit = np.isfinite(full)
            diffs += np.abs(full[hit] - hinted[hit]).tolist()
        with pytest.raises(ValueError, match="range_hint_m"):
            w.cast_lidar(np.array([0.0, 1.0]), range_hint_m=np.array([1.0]))
    assert len(diffs) > 3000
    assert max(diffs) < 0.02
    assert np.percentile(diffs, 99) < 2e-3


@pytest.mark.parametrize("caster", ["analytic", "bullet"])
def test_rays_never_hit_the_robot(caster: LidarCaster) -> None:
    # With the LiDAR sunk into the head, backward beams cross the whole body.
    body = BodyParams(lidar_height_m=0.0)
    with SimWorld(_scene(), body=body, lidar_caster=caster) as w:
        _settle(w)
        origin, _ = w.lidar_pose()
        back = w.cast_lidar(np.array([math.pi, math.pi - 0.01, math.pi + 0.01]))
        assert back[0] == pytest.approx(origin[0], abs=2e-3)  # the wall at x = 0
        assert np.all(back > 2.0)


def test_lidar_sees_a_cylinder_and_its_radius() -> None:
    cyl = CylinderObstacle(shape="cylinder", center=(5.0, 3.0), radius=0.25, height=0.5)
    with SimWorld(_scene(obstacles=[cyl])) as w:
        _settle(w)
        origin, _ = w.lidar_pose()
        r = w.cast_lidar(np.array([0.0]))[0]
        assert r == pytest.approx(math.hypot(5.0 - origin[0], 3.0 - origin[1]) - 0.25, abs=1e-3)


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
    with SimWorld(_scene(obstacles=[box])) as w:
        run_gait(w, 8.0)
        assert w.contact_count() > 0
    with SimWorld(_scene()) as w:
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
    scene = _scene(arena=Arena(size_m=(12.0, 10.0)), start=StartPose(x=6.0, y=5.0), target=target)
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
    with SimWorld(_scene(target=target)) as w:
        assert w.target_position() == pytest.approx((5.0, 3.0))
        _settle(w, 2.0)
        tx, ty = w.target_position() or (math.nan, math.nan)
        assert (tx, ty) == pytest.approx((5.0, 4.0), abs=1e-6)
        origin, rot = w.lidar_pose()
        heading = math.atan2(rot[1, 0], rot[0, 0])
        bearing = math.atan2(ty - origin[1], tx - origin[0]) - heading
        r = w.cast_lidar(np.array([bearing]))[0]
        assert r == pytest.approx(math.hypot(tx - origin[0], ty - origin[1]) - 0.12, abs=2e-3)
        _settle(w, 4.0)
        assert w.target_position() == pytest.approx((5.0, 5.0))  # mode "stop"
    with SimWorld(_scene()) as w:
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
        _settle(w, 1.0)
        assert w.step_count == 240
        assert w.time_s == pytest.approx(1.0)


def test_closed_world_refuses_calls_and_close_is_idempotent() -> None:
    w = SimWorld(flat_scene())
    w.close()
    w.close()
    with pytest.raises(RuntimeError, match="closed"):
        w.step()
    with pytest.raises(RuntimeError, match="closed"):
        w.cast_lidar(np.array([0.0]))


def test_body_override_that_does_not_fit_is_refused() -> None:
    with pytest.raises(SceneError, match="start"):
        SimWorld(load_scene("open"), body=BodyParams(module_length_m=0.3))
