"""The analytic ray caster against Bullet's rayTestBatch, in shipped and random scenes.

Rays come from LiDAR-like fans at random poses (tilted heads whose beams hit the floor and the
tops of short obstacles, origins above the obstacles), fans from just inside the arena's
corners and just outside the boxes' corners, and beams aimed at box edges, cylinder
silhouettes and rims with tiny offsets (grazing). Both casters must hit with the same beams,
at ranges within Bullet's own tolerance (its GJK ray cast: < 1 mm on boxes and the floor, up
to ~1 cm on a cylinder at grazing incidence, a few mm otherwise). A beam whose analytic hit
changes (hit or miss, or by more than 1 cm) when its direction moves by 1e-4 rad grazes an
edge: there the two may differ in which side of the edge they take, so it only counts
towards a small allowed share.
"""

from __future__ import annotations

import math

import numpy as np
import numpy.typing as npt
import pybullet as pb
import pytest
from pydantic import ValidationError

from simbackend.body import ROBOT_COLLISION_GROUP
from simbackend.raycast import SceneCaster
from simbackend.scenes import (
    BoxObstacle,
    CylinderObstacle,
    Scene,
    SceneError,
    list_scenes,
    load_scene,
)
from simbackend.world import SimWorld

FloatArray = npt.NDArray[np.float64]
MAX_RANGE_M = 25.0


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.linalg.norm(v, axis=-1, keepdims=True), dtype=np.float64)


def _rot(roll: float, pitch: float, yaw: float) -> FloatArray:
    q = pb.getQuaternionFromEuler([roll, pitch, yaw])
    return np.array(pb.getMatrixFromQuaternion(q), dtype=np.float64).reshape(3, 3)


def _fan(rng: np.random.Generator, n: int, tilt_std: float) -> FloatArray:
    """Beam directions (n, 3) of a LiDAR whose head is tilted by random roll and pitch."""
    rot = _rot(rng.normal(0.0, tilt_std), rng.normal(0.0, tilt_std), rng.uniform(-math.pi, math.pi))
    a = rng.uniform(0.0, 2.0 * math.pi, n)
    return np.asarray(np.outer(np.cos(a), rot[:, 0]) + np.outer(np.sin(a), rot[:, 1]))


def _corners(scene: Scene) -> list[tuple[float, float, float, float, float]]:
    """The vertical edges of every box: (x, y) of the edge, the box's height and centre."""
    out = []
    for obs in scene.obstacles:
        if isinstance(obs, BoxObstacle):
            yaw = math.radians(obs.yaw_deg)
            c, s = math.cos(yaw), math.sin(yaw)
            for ex, ey in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                lx, ly = ex * obs.size[0] / 2.0, ey * obs.size[1] / 2.0
                x, y = obs.center[0] + c * lx - s * ly, obs.center[1] + s * lx + c * ly
                out.append((x, y, obs.size[2], *obs.center))
    return out


def _ray_sets(rng: np.random.Generator, scene: Scene) -> list[tuple[FloatArray, FloatArray]]:
    """(origin (3,), directions (N, 3)) pairs covering the cases in the module docstring."""
    sx, sy = scene.arena.size_m
    sets: list[tuple[FloatArray, FloatArray]] = []
    for _ in range(6):  # LiDAR fans, level-ish and strongly tilted, low and high
        z = rng.choice([rng.uniform(0.05, 0.25), rng.uniform(0.3, 1.2)])
        origin = np.array([rng.uniform(0.05, sx - 0.05), rng.uniform(0.05, sy - 0.05), z])
        sets.append((origin, _fan(rng, 150, rng.choice([0.05, 0.3]))))
    for cx, cy in ((0.0, 0.0), (sx, 0.0), (0.0, sy), (sx, sy)):  # just inside arena corners
        inward = np.array([sx / 2.0 - cx, sy / 2.0 - cy])
        xy = np.array([cx, cy]) + inward / np.linalg.norm(inward) * rng.uniform(0.01, 0.2)
        sets.append((np.array([*xy, rng.uniform(0.05, 0.3)]), _fan(rng, 60, 0.1)))
    for x, y, h, cx, cy in _corners(scene):
        # Just outside a box corner (a fan), and beams aimed at the vertical edge and at the
        # top corner from afar, offset by tiny angles (grazing both faces).
        away = np.array([x - cx, y - cy])
        out_xy = np.array([x, y]) + _unit(away + rng.normal(0.0, 0.3, 2)) * rng.uniform(0.01, 0.05)
        sets.append((np.array([*out_xy, rng.uniform(0.05, h + 0.3)]), _fan(rng, 40, 0.1)))
        bearing = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(0.5, 4.0)
        origin = np.array(
            [x + dist * math.cos(bearing), y + dist * math.sin(bearing), rng.uniform(0.05, 1.0)]
        )
        for target_z in (rng.uniform(0.0, h), h):
            aim = _unit(np.array([x, y, target_z]) - origin)
            offsets = rng.choice([-1.0, 1.0], (30, 3)) * 10.0 ** rng.uniform(-7.0, -2.0, (30, 3))
            sets.append((origin, _unit(aim + offsets)))
    for obs in scene.obstacles:
        if isinstance(obs, CylinderObstacle):
            # Beams tangent to the silhouette and at the rim, offset by tiny angles.
            bearing = rng.uniform(-math.pi, math.pi)
            dist = obs.radius + rng.uniform(0.3, 4.0)
            cx, cy = obs.center
            origin = np.array(
                [
                    cx + dist * math.cos(bearing),
                    cy + dist * math.sin(bearing),
                    rng.uniform(0.05, 1.0),
                ]
            )
            half = math.asin(obs.radius / dist)
            for side in (-1.0, 1.0):
                b = bearing + math.pi + side * half
                for z in (rng.uniform(0.0, obs.height), obs.height):
                    flat = dist * math.cos(half)  # to the tangent point
                    aim = _unit(np.array([math.cos(b) * flat, math.sin(b) * flat, z - origin[2]]))
                    offsets = rng.choice([-1.0, 1.0], (30, 3)) * 10.0 ** rng.uniform(
                        -7, -2, (30, 3)
                    )
                    sets.append((origin, _unit(aim + offsets)))
    return sets


def _bullet(world: SimWorld, origin: FloatArray, dirs: FloatArray) -> FloatArray:
    """Ranges (inf for no hit) of a full-length rayTestBatch, the robot masked out."""
    ends = origin + dirs * MAX_RANGE_M
    hits = pb.rayTestBatch(
        [origin.tolist()] * len(dirs),
        ends.tolist(),
        numThreads=1,
        collisionFilterMask=~ROBOT_COLLISION_GROUP,
        physicsClientId=world.client_id,
    )
    return np.array([h[2] * MAX_RANGE_M if h[0] >= 0 else math.inf for h in hits])


def _perturbed(
    caster: SceneCaster, origin: FloatArray, dirs: FloatArray, target: tuple[float, float] | None
) -> FloatArray:
    """Analytic ranges (14, N) with the origin moved by 3 mm along each axis and each cube
    diagonal, both ways: a beam that passes within ~1.7 mm of an edge or a surface flips."""
    moves = [*np.eye(3), *(_unit(np.array([1.0, sy, sz])) for sy in (-1, 1) for sz in (-1, 1))]
    return np.array(
        [
            caster.cast(origin + s * 3e-3 * axis, dirs, MAX_RANGE_M, target)
            for axis in moves
            for s in (-1.0, 1.0)
        ]
    )


def _solid_distances(
    scene: Scene, point: FloatArray, target: tuple[float, float] | None
) -> list[float]:
    """Signed distance (m, negative inside) from ``point`` to each solid of the scene: the
    walls and boxes in their own frames, the cylinders as a 2D box in (radius, z)."""
    x, y, z = (float(v) for v in point)

    def sdf(q: tuple[float, ...]) -> float:
        return math.sqrt(sum(max(v, 0.0) ** 2 for v in q)) + min(max(q), 0.0)

    boxes = [(cx, cy, 0.0, hx, hy, h) for cx, cy, hx, hy, h in scene.arena.wall_boxes()]
    cylinders: list[tuple[float, float, float, float]] = []
    for obs in scene.obstacles:
        if isinstance(obs, BoxObstacle):
            sx, sy, sz = obs.size
            boxes.append((*obs.center, math.radians(obs.yaw_deg), sx / 2, sy / 2, sz))
        else:
            cylinders.append((*obs.center, obs.radius, obs.height))
    if scene.target is not None and target is not None:
        cylinders.append((*target, scene.target.radius, scene.target.height))
    out = []
    for cx, cy, yaw, hx, hy, h in boxes:
        c, s = math.cos(yaw), math.sin(yaw)
        lx, ly = c * (x - cx) + s * (y - cy), -s * (x - cx) + c * (y - cy)
        out.append(sdf((abs(lx) - hx, abs(ly) - hy, abs(z - h / 2) - h / 2)))
    for cx, cy, r, h in cylinders:
        out.append(sdf((math.hypot(x - cx, y - cy) - r, abs(z - h / 2) - h / 2)))
    return out


def _inside(scene: Scene, point: FloatArray, target: tuple[float, float] | None) -> bool:
    """Whether ``point`` lies in a solid, below the floor, or within 5 mm of either."""
    return point[2] < 5e-3 or min(_solid_distances(scene, point, target), default=1.0) < 5e-3


def _surface_distance(scene: Scene, point: FloatArray, target: tuple[float, float] | None) -> float:
    """Distance (m) from ``point`` to the nearest surface of the floor or a solid."""
    return min([abs(float(point[2]))] + [abs(d) for d in _solid_distances(scene, point, target)])


def _compare(scene: Scene, rng: np.random.Generator, poses: int = 2) -> dict[str, list[float]]:
    """Analytic vs Bullet over the ray sets at ``poses`` target positions: each caster's hit
    points' distances to the exact surface, the range differences, and the beam counts."""
    caster = SceneCaster(scene)
    out: dict[str, list[float]] = {"ours_off_m": [], "bullet_off_m": [], "range_diff_m": []}
    beams = grazing = 0
    with SimWorld(scene) as world:
        for _ in range(poses):
            for _ in range(int(rng.integers(0, 120))):
                world.step()  # the target moves (the robot does not matter: never hit)
            target = world.target_position()
            for origin, dirs in _ray_sets(rng, scene):
                if _inside(scene, origin, target):
                    continue
                ours = caster.cast(origin, dirs, MAX_RANGE_M, target)
                theirs = _bullet(world, origin, dirs)
                near = _perturbed(caster, origin, dirs, target)
                with np.errstate(invalid="ignore"):
                    jump = np.where(np.isfinite(ours), np.abs(near - ours), 0.0).max(axis=0)
                edge = (np.isfinite(near) != np.isfinite(ours)).any(axis=0) | (jump > 0.05)
                beams += len(dirs)
                grazing += int(edge.sum())
                clear = ~edge
                same = np.isfinite(ours[clear]) == np.isfinite(theirs[clear])
                assert same.all(), (scene.name, origin.tolist(), dirs[clear][~same].tolist())
                for i in np.flatnonzero(clear & np.isfinite(ours)):
                    out["ours_off_m"].append(
                        _surface_distance(scene, origin + ours[i] * dirs[i], target)
                    )
                    out["bullet_off_m"].append(
                        _surface_distance(scene, origin + theirs[i] * dirs[i], target)
                    )
                    out["range_diff_m"].append(abs(float(ours[i] - theirs[i])))
    out["beams"], out["grazing"] = [float(beams)], [float(grazing)]
    return out


def _check(diffs: dict[str, list[float]]) -> None:
    # Beams within ~2 mm of an edge are a minority even in these edge-seeking sets.
    assert diffs["grazing"][0] < 0.35 * diffs["beams"][0]
    assert len(diffs["ours_off_m"]) > 1000
    # Ours lies on the exact surface; Bullet's within its 1 mm GJK tolerance of it. Along the
    # beam that is 1 mm / sin(incidence): a few mm at shallow incidence, no different surface.
    assert max(diffs["ours_off_m"]) < 1e-9
    assert max(diffs["bullet_off_m"]) < 1.01e-3
    assert max(diffs["range_diff_m"]) < 0.05
    assert np.median(diffs["range_diff_m"]) < 1e-4


@pytest.mark.parametrize("name", list_scenes())
def test_analytic_matches_bullet_in_shipped_scenes(name: str) -> None:
    _check(_compare(load_scene(name), np.random.default_rng(sum(map(ord, name)))))


def _random_scene(rng: np.random.Generator) -> Scene:
    """A random valid scene: yawed boxes and cylinders of any height, walls or none, a fast
    target half the time."""
    while True:
        sx, sy = rng.uniform(4.0, 10.0, 2)
        obstacles: list[dict[str, object]] = []
        for _ in range(int(rng.integers(2, 12))):
            center = [float(rng.uniform(0.3, sx - 0.3)), float(rng.uniform(0.3, sy - 0.3))]
            if rng.random() < 0.6:
                size = [*rng.uniform(0.05, 1.5, 2).tolist(), float(rng.uniform(0.05, 1.0))]
                obstacles.append(
                    {
                        "shape": "box",
                        "center": center,
                        "size": size,
                        "yaw_deg": float(rng.uniform(-180, 180)),
                    }
                )
            else:
                obstacles.append(
                    {
                        "shape": "cylinder",
                        "center": center,
                        "radius": float(rng.uniform(0.03, 0.6)),
                        "height": float(rng.uniform(0.05, 1.0)),
                    }
                )
        data: dict[str, object] = {
            "name": "random",
            "arena": {
                "size_m": [float(sx), float(sy)],
                "walls": bool(rng.random() < 0.8),
                "wall_height_m": float(rng.uniform(0.2, 1.0)),
                "wall_thickness_m": float(rng.uniform(0.05, 0.3)),
            },
            "start": {
                "x": float(rng.uniform(0.3, sx - 0.3)),
                "y": float(rng.uniform(0.3, sy - 0.3)),
                "yaw_deg": float(rng.uniform(-180, 180)),
            },
            "goals": [
                {"x": float(rng.uniform(0.3, sx - 0.3)), "y": float(rng.uniform(0.3, sy - 0.3))}
            ],
            "obstacles": obstacles,
        }
        if rng.random() < 0.5:
            data["target"] = {
                "radius": float(rng.uniform(0.05, 0.4)),
                "height": float(rng.uniform(0.1, 1.0)),
                "speed_mps": 1.0,
                "mode": "pingpong",
                "waypoints": [[1.0, 1.0], [float(sx - 1.0), float(sy - 1.0)]],
            }
        try:
            return Scene.model_validate(data)
        except (ValidationError, SceneError):
            continue


@pytest.mark.parametrize("seed", range(5))
def test_analytic_matches_bullet_in_random_scenes(seed: int) -> None:
    rng = np.random.default_rng(100 + seed)
    _check(_compare(_random_scene(rng), rng))
