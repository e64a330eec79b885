"""The LiDAR casters behind one interface: chosen by name, exact on known geometry, agreeing
with each other, bit for bit across instants, refusing bad input."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import numpy.typing as npt
import pybullet as pb
import pytest

from simbackend.body import BodyParams
from simbackend.lidarcast import CASTER_NAMES, CasterName, LidarCaster, open_caster
from simbackend.lidarcast.analytic import AnalyticCaster
from simbackend.lidarcast.bullet import BulletCaster
from simbackend.rig import SimRig
from simbackend.scenes import (
    CylinderObstacle,
    StartPose,
    TargetSpec,
    load_scene,
)
from simbackend.world import SimWorld
from tests.simbackend.creeping import creep_step, flat_scene, settle, small_scene

FloatArray = npt.NDArray[np.float64]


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


@pytest.fixture(params=CASTER_NAMES)
def arena(request: pytest.FixtureRequest) -> Iterator[tuple[SimWorld, LidarCaster]]:
    w = SimWorld(small_scene(start=StartPose(x=2.5, y=3.0, yaw_deg=30.0)))
    settle(w)
    yield w, open_caster(request.param, w)
    w.close()


def test_casters_are_chosen_by_name() -> None:
    assert CASTER_NAMES == ("analytic", "bullet")
    with SimWorld(flat_scene()) as w:
        analytic, bullet = (open_caster(name, w) for name in CASTER_NAMES)
        assert isinstance(analytic, AnalyticCaster) and analytic.name == "analytic"
        assert isinstance(bullet, BulletCaster) and bullet.name == "bullet"
        assert analytic.casts_later and not analytic.uses_range_hints
        assert not bullet.casts_later and bullet.uses_range_hints
    with SimRig("open", seed=1) as rig:
        assert rig.caster.name == "analytic"  # the default
    with SimRig("open", seed=1, lidar_caster="bullet") as rig:
        assert rig.caster.name == "bullet"


def test_an_unknown_caster_name_is_a_one_line_error() -> None:
    with SimWorld(flat_scene()) as w, pytest.raises(ValueError) as err:
        open_caster("gjk", w)
    message = str(err.value)
    assert "\n" not in message
    assert "'gjk'" in message and "'analytic'" in message and "'bullet'" in message
    with pytest.raises(ValueError, match="unknown LiDAR caster 'gjk'"):
        SimRig("open", seed=1, lidar_caster="gjk")  # type: ignore[arg-type]


def _at_an_edge(
    caster: LidarCaster, angles: FloatArray, ranges: FloatArray, near_m: FloatArray
) -> FloatArray:
    """Whether each beam lies within ~3 mm of an edge ``near_m`` away: nudged sideways by
    3 mm there, the caster's answer jumps (a hit turns into a miss, or a range moves by more
    than 2 cm)."""
    reach = np.maximum(near_m, 0.1)
    edge = np.zeros(angles.shape, dtype=bool)
    for side in (-1.0, 1.0):
        nudged = caster.cast(angles + side * 3e-3 / reach)
        with np.errstate(invalid="ignore"):
            jump = np.abs(np.where(np.isfinite(ranges), nudged - ranges, 0.0))
        edge |= (np.isfinite(nudged) != np.isfinite(ranges)) | (jump > 0.02)
    return edge


@pytest.mark.parametrize("name", ["cluttered", "rooms", "target"])
def test_both_casters_agree_on_a_scene_within_their_tolerance(name: str) -> None:
    # The documented agreement (simbackend.lidarcast): the same beams hit, at the same
    # range within Bullet's GJK tolerance (well under 1 mm on boxes, up to ~1 cm on a
    # cylinder's flank at grazing incidence), but for beams within ~2 mm of an edge, which
    # may pass one and hit the other: a handful of a revolution's 1600.
    angles = np.linspace(0.0, 2.0 * math.pi, 1600, endpoint=False)
    beams = disagree = 0
    diffs: list[float] = []
    with SimWorld(load_scene(name)) as w:
        analytic, bullet = open_caster("analytic", w), open_caster("bullet", w)
        for _ in range(8):
            for _ in range(60):
                creep_step(w)
            ours, theirs = analytic.cast(angles), bullet.cast(angles)
            with np.errstate(invalid="ignore"):
                diff = np.abs(ours - theirs)
            off = (np.isfinite(ours) != np.isfinite(theirs)) | (diff > 0.02)
            near = np.fmin(ours, theirs)[off]
            assert _at_an_edge(analytic, angles[off], ours[off], near).all(), (
                angles[off].tolist(),
                ours[off].tolist(),
                theirs[off].tolist(),
            )
            both = np.isfinite(ours) & ~off
            diffs += diff[both].tolist()
            beams += angles.size
            disagree += int(off.sum())
    assert len(diffs) > 0.5 * beams
    assert disagree <= 0.005 * beams
    assert np.percentile(diffs, 99) < 3e-3
    assert np.median(diffs) < 1e-4


@pytest.mark.parametrize("caster", CASTER_NAMES)
def test_beams_of_kept_poses_cast_in_one_go_equal_casts_at_each_step(caster: CasterName) -> None:
    # What the LiDAR emulator does with a caster that casts later: keep each step's pose,
    # cast the chunk when it is sent; the beams of each step, from that step's pose and
    # target position, bit for bit. Bullet's casts the pose of now only (and is as
    # deterministic as the analytic one: two worlds give the same ranges).
    base = load_scene("target")
    assert base.target is not None
    fast = base.target.model_copy(update={"speed_mps": 0.5, "start_delay_s": 0.0})
    scene = base.model_copy(update={"target": fast})
    with SimWorld(scene) as now, SimWorld(scene) as later:
        cast_now, cast_later = open_caster(caster, now), open_caster(caster, later)
        expected, poses, counts, angles, twins = [], [], [], [], []
        for k in range(60):
            for w in (now, later):
                creep_step(w)
            n = 66 + k % 3  # steps hold 66 to 68 beams
            step_angles = np.arange(k * 67, k * 67 + n) * (2.0 * math.pi / 1600.0)
            expected.append(cast_now.cast(step_angles))
            if cast_later.casts_later:
                poses.append(cast_later.pose())
            else:
                twins.append(cast_later.cast(step_angles))
            counts.append(n)
            angles.append(step_angles)
        if not cast_later.casts_later:
            assert np.array_equal(np.concatenate(twins), np.concatenate(expected))
            with pytest.raises(RuntimeError, match="pose of now"):
                cast_later.cast_poses(np.zeros(1), [cast_later.pose()], [1])
            return
        ranges = cast_later.cast_poses(np.concatenate(angles), poses, counts)
        assert np.array_equal(ranges, np.concatenate(expected))
        assert np.isfinite(ranges).mean() > 0.9
        # one pose alone, and no beams at all
        assert np.array_equal(
            cast_later.cast_poses(angles[-1], poses[-1:], counts[-1:]), ranges[-68:]
        )
        assert cast_later.cast_poses(np.empty(0), [], []).shape == (0,)


def test_casting_kept_poses_refuses_bad_input() -> None:
    with SimWorld(flat_scene()) as w:
        caster = open_caster("analytic", w)
        pose = caster.pose()
        assert pose == w.capture_lidar_pose()
        with pytest.raises(ValueError, match="counts"):
            caster.cast_poses(np.zeros(3), [pose], [2])
        with pytest.raises(ValueError, match="counts"):
            caster.cast_poses(np.zeros(3), [pose, pose], [3])
        with pytest.raises(ValueError, match="finite"):
            caster.cast_poses(np.array([0.0, math.nan]), [pose], [2])
        with pytest.raises(ValueError, match="max_range_m"):
            caster.cast_poses(np.zeros(2), [pose], [2], max_range_m=0.0)


def test_lidar_ranges_to_known_walls_are_exact(arena: tuple[SimWorld, LidarCaster]) -> None:
    world, caster = arena
    origin, rot = world.lidar_pose()
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    ranges = caster.cast(angles)
    local = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
    expected = _arena_ranges(origin, local @ rot.T, 8.0, 6.0)
    assert np.all(np.isfinite(ranges))
    assert np.max(np.abs(ranges - expected)) < 1e-3


def test_lidar_beyond_max_range_is_inf(arena: tuple[SimWorld, LidarCaster]) -> None:
    r = arena[1].cast(np.array([0.0, math.pi]), max_range_m=0.5)
    assert np.all(np.isinf(r))


def test_lidar_rejects_bad_input_and_accepts_empty(arena: tuple[SimWorld, LidarCaster]) -> None:
    caster = arena[1]
    assert caster.cast(np.array([])).shape == (0,)
    with pytest.raises(ValueError, match="finite"):
        caster.cast(np.array([0.0, math.nan]))
    with pytest.raises(ValueError, match="max_range_m"):
        caster.cast(np.array([0.0]), max_range_m=0.0)
    with pytest.raises(ValueError, match="range_hint_m"):
        caster.cast(np.array([0.0, 1.0]), range_hint_m=np.array([1.0]))


def test_range_hints_change_cost_not_ranges() -> None:
    # Good, short, long, missing and nonsense hints, from poses all over a scene with
    # boxes, yawed boxes and cylinders: the same beams hit, at the same range within
    # Bullet's GJK ray-cast tolerance (a full-length cast is itself up to ~1 cm off a true
    # cylinder at grazing incidence, p99 3 mm; boxes well under 1 mm).
    rng = np.random.default_rng(3)
    diffs: list[float] = []
    with SimWorld(load_scene("cluttered")) as w:
        caster = open_caster("bullet", w)
        sx, sy = w.scene.arena.size_m
        for _ in range(40):
            pos = [rng.uniform(0.3, sx - 0.3), rng.uniform(0.3, sy - 0.3), 0.04]
            rpy = [rng.normal(0.0, 0.05), rng.normal(0.0, 0.05), rng.uniform(-math.pi, math.pi)]
            pb.resetBasePositionAndOrientation(
                w.robot_id, pos, pb.getQuaternionFromEuler(rpy), physicsClientId=w.client_id
            )
            w.step()
            angles = rng.uniform(0.0, 2.0 * math.pi, 120)
            full = caster.cast(angles)
            offsets = rng.choice([0.0, -0.5, -3.0, 0.2, 4.0, math.nan, math.inf], size=120)
            hint = np.where(np.isfinite(full), full, 3.0) + offsets
            hinted = caster.cast(angles, range_hint_m=hint)
            assert np.array_equal(np.isfinite(full), np.isfinite(hinted))
            hit = np.isfinite(full)
            diffs += np.abs(full[hit] - hinted[hit]).tolist()
        with pytest.raises(ValueError, match="range_hint_m"):
            caster.cast(np.array([0.0, 1.0]), range_hint_m=np.array([1.0]))
    assert len(diffs) > 3000
    assert max(diffs) < 0.02
    assert np.percentile(diffs, 99) < 2e-3


@pytest.mark.parametrize("caster", CASTER_NAMES)
def test_rays_never_hit_the_robot(caster: CasterName) -> None:
    # With the LiDAR sunk into the head, backward beams cross the whole body.
    body = BodyParams(lidar_height_m=0.0)
    with SimWorld(small_scene(), body=body) as w:
        settle(w)
        origin, _ = w.lidar_pose()
        back = open_caster(caster, w).cast(np.array([math.pi, math.pi - 0.01, math.pi + 0.01]))
        assert back[0] == pytest.approx(origin[0], abs=2e-3)  # the wall at x = 0
        assert np.all(back > 2.0)


@pytest.mark.parametrize("caster", CASTER_NAMES)
def test_lidar_sees_a_cylinder_and_its_radius(caster: CasterName) -> None:
    cyl = CylinderObstacle(shape="cylinder", center=(5.0, 3.0), radius=0.25, height=0.5)
    with SimWorld(small_scene(obstacles=[cyl])) as w:
        settle(w)
        origin, _ = w.lidar_pose()
        r = open_caster(caster, w).cast(np.array([0.0]))[0]
        assert r == pytest.approx(math.hypot(5.0 - origin[0], 3.0 - origin[1]) - 0.25, abs=1e-3)


@pytest.mark.parametrize("caster", CASTER_NAMES)
def test_lidar_sees_the_target_where_it_is(caster: CasterName) -> None:
    target = TargetSpec(radius=0.12, speed_mps=0.5, waypoints=[(5.0, 3.0), (5.0, 5.0)])
    with SimWorld(small_scene(target=target)) as w:
        settle(w, 2.0)
        tx, ty = w.target_position() or (math.nan, math.nan)
        origin, rot = w.lidar_pose()
        heading = math.atan2(rot[1, 0], rot[0, 0])
        bearing = math.atan2(ty - origin[1], tx - origin[0]) - heading
        r = open_caster(caster, w).cast(np.array([bearing]))[0]
        assert r == pytest.approx(math.hypot(tx - origin[0], ty - origin[1]) - 0.12, abs=2e-3)


@pytest.mark.parametrize("caster", CASTER_NAMES)
def test_a_closed_world_refuses_casts(caster: CasterName) -> None:
    w = SimWorld(flat_scene())
    lidar = open_caster(caster, w)
    w.close()
    with pytest.raises(RuntimeError, match="closed"):
        lidar.cast(np.array([0.0]))
    with pytest.raises(RuntimeError, match="closed"):
        lidar.pose()
