"""Scene files: every shipped scene loads and is passable; bad files name file, key, problem."""

from __future__ import annotations

import itertools
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage

from simbackend.groundtruth import occupancy_view
from simbackend.scenes import (
    CylinderObstacle,
    Scene,
    SceneError,
    TargetSpec,
    list_scenes,
    load_scene,
    parse_scene,
)

REQUIRED = {"open", "corridor", "rooms", "cluttered", "target", "unreachable"}
GOOD = """
name = "t"
[arena]
size_m = [6.0, 5.0]
[start]
x = 2.0
y = 1.0
[[goals]]
x = 4.0
y = 4.0
"""


def _write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "x.toml"
    path.write_text(text)
    return path


def _reachable(scene: Scene, goal: tuple[float, float], clearance_m: float) -> bool:
    """Whether a disc of ``clearance_m`` can move from the start to ``goal`` on the true map."""
    view = occupancy_view(scene, 0.05)
    free = ndimage.distance_transform_edt(~view.occupied()) * view.resolution_m > clearance_m
    labels, _ = ndimage.label(free)
    sx, sy = view.world_to_cell(scene.start.x, scene.start.y)
    gx, gy = view.world_to_cell(*goal)
    return bool(labels[sy, sx] != 0 and labels[sy, sx] == labels[gy, gx])


def test_required_scenes_are_shipped() -> None:
    assert set(list_scenes()) >= REQUIRED


@pytest.mark.parametrize("name", list_scenes())
def test_every_shipped_scene_loads_and_is_sized_for_the_snake(name: str) -> None:
    scene = load_scene(name)
    assert scene.name == name
    assert scene.description
    assert all(o.height_m >= 0.4 for o in scene.obstacles)  # above the LiDAR plane
    assert scene.arena.wall_height_m >= 0.4
    if scene.explore is not None:
        # an exploring scene: a place to map in tens of minutes of creeping, not hours
        from simbackend.exploration import ExplorationTruth

        assert 8.0 <= ExplorationTruth.of(scene, clearance_m=0.2).reachable_m2 <= 60.0
        return
    points = [(scene.start.x, scene.start.y), *scene.goals_or_start()]
    if scene.target is not None:
        points.extend(scene.target.waypoints)
    path_m = sum(math.dist(a, b) for a, b in itertools.pairwise(points))
    assert 2.0 <= path_m <= 10.0  # minutes of simulated creeping at 3-6 cm/s


@pytest.mark.parametrize("name", sorted(set(list_scenes()) - {"unreachable"}))
def test_goals_are_reachable_through_1_2_m_openings(name: str) -> None:
    scene = load_scene(name)
    goals = [(g.x, g.y) for g in scene.goals]
    if scene.target is not None:
        goals.extend(scene.target.waypoints)
    for goal in goals:
        assert _reachable(scene, goal, clearance_m=0.55), goal


HOLDOUTS = sorted((Path(__file__).resolve().parents[2] / "bench" / "holdout").glob("*.toml"))


@pytest.mark.parametrize("path", HOLDOUTS, ids=[p.stem for p in HOLDOUTS])
def test_the_hold_out_scenes_load_and_their_goals_are_reachable(path: Path) -> None:
    # bench/holdout's scenes are run by hand (bench/README.md); a format change must not
    # leave them behind. Their openings may be narrower than the shipped scenes' (1.0 m), down
    # to 0.6 m (narrowdoor): a disc of the planner's inflation (0.2 m) and a cell must pass.
    assert len(HOLDOUTS) >= 8
    scene = load_scene(path)
    assert scene.name == path.stem and scene.description
    for goal in [(g.x, g.y) for g in scene.goals]:
        assert _reachable(scene, goal, clearance_m=0.25), goal


def test_unreachable_goal_is_enclosed() -> None:
    scene = load_scene("unreachable")
    assert not _reachable(scene, (scene.goals[0].x, scene.goals[0].y), clearance_m=0.05)


def test_cluttered_floor_is_rubber() -> None:
    assert load_scene("cluttered").arena.friction > load_scene("open").arena.friction


def test_load_by_path(tmp_path: Path) -> None:
    scene = load_scene(_write(tmp_path, GOOD))
    assert scene.goals[0].tolerance_m > 0.0
    assert scene.obstacles == []
    assert scene.body.module_count == 16


def test_body_overrides(tmp_path: Path) -> None:
    scene = load_scene(_write(tmp_path, GOOD + "[body]\nfriction = 1.2\n"))
    assert scene.body.friction == 1.2
    with pytest.raises(SceneError, match=r"body\.frction"):
        load_scene(_write(tmp_path, GOOD + "[body]\nfrction = 1.2\n"))


@pytest.mark.parametrize(
    ("extra", "key", "problem"),
    [
        (
            '[[obstacles]]\nshape = "box"\ncenter = [1.0, 4.0]\nsize = [0.2, 0.2, 0.5]\n'
            '[[obstacles]]\nshape = "box"\ncenter = [5.0, 4.0]\nsize = [0.2, 0.2, 0.5]\n'
            '[[obstacles]]\nshape = "cylinder"\ncenter = [3.0, 3.0]\nradius = -0.2\n',
            r"obstacles\[2\]\.radius",
            "greater than 0",
        ),
        ('[[obstacles]]\nshape = "cone"\ncenter = [1.0, 1.0]\n', r"obstacles\[0\]", "shape"),
        ("[[goals]]\nx = 9.0\ny = 1.0\n", r"goals\[1\]", "outside the arena"),
        (
            '[[obstacles]]\nshape = "cylinder"\ncenter = [4.0, 4.0]\nradius = 0.3\n',
            r"goals\[0\]",
            "inside an obstacle",
        ),
        ("colour = 3\n", "colour", "Extra inputs"),
        ("time_limit_s = 0\n", "time_limit_s", "greater than 0"),
        (
            "[target]\nspeed_mps = 0.1\nwaypoints = [[3.0, 3.0], [7.0, 3.0]]\n",
            r"target\.waypoints\[1\]",
            "outside",
        ),
    ],
)
def test_bad_file_names_file_key_and_problem(
    tmp_path: Path, extra: str, key: str, problem: str
) -> None:
    with pytest.raises(SceneError, match=rf"x\.toml: {key}.*{problem}"):
        # Top-level keys must come before the first table in TOML.
        text = GOOD + extra if extra.startswith("[") else extra + GOOD
        load_scene(_write(tmp_path, text))


def test_start_must_leave_room_for_the_body(tmp_path: Path) -> None:
    text = GOOD.replace("x = 2.0", "x = 1.0")  # the 1.68 m body would poke through x = 0
    with pytest.raises(SceneError, match=r"x\.toml: start: .*body"):
        load_scene(_write(tmp_path, text))


def test_missing_key_invalid_toml_missing_file_and_unknown_name(tmp_path: Path) -> None:
    with pytest.raises(SceneError, match=r"x\.toml: start: Field required"):
        load_scene(_write(tmp_path, GOOD.replace("[start]\nx = 2.0\ny = 1.0\n", "")))
    with pytest.raises(SceneError, match=r"x\.toml: not valid TOML"):
        load_scene(_write(tmp_path, "name = \n"))
    with pytest.raises(SceneError, match="cannot read"):
        load_scene(tmp_path / "nope.toml")
    with pytest.raises(SceneError, match=r"shipped scenes: .*corridor"):
        load_scene("no-such-scene")


def test_target_path_modes() -> None:
    wps = [(0.0, 0.0), (1.0, 0.0)]
    stop = TargetSpec(speed_mps=0.5, waypoints=wps, start_delay_s=1.0)
    assert stop.position_at(0.5) == (0.0, 0.0)  # still waiting
    assert stop.position_at(2.0) == pytest.approx((0.5, 0.0))
    assert stop.position_at(100.0) == pytest.approx((1.0, 0.0))
    loop = TargetSpec(speed_mps=1.0, waypoints=[*wps, (1.0, 1.0)], mode="loop")
    h = 1.0 - 0.5 / math.sqrt(2.0)  # half a metre down the diagonal back to the first point
    assert loop.position_at(2.5) == pytest.approx((h, h))
    pingpong = TargetSpec(speed_mps=1.0, waypoints=wps, mode="pingpong")
    assert pingpong.position_at(1.25) == pytest.approx((0.75, 0.0))
    assert pingpong.position_at(2.25) == pytest.approx((0.25, 0.0))
    still = TargetSpec(speed_mps=0.0, waypoints=wps)
    assert still.position_at(10.0) == (0.0, 0.0)


def test_obstacle_distances() -> None:
    cyl = CylinderObstacle(shape="cylinder", center=(1.0, 1.0), radius=0.5)
    assert cyl.distance_m(1.0, 1.2) == 0.0
    assert cyl.distance_m(3.0, 1.0) == pytest.approx(1.5)
    scene = load_scene("cluttered")
    box = scene.obstacles[3]  # 0.4 x 0.8 m, turned 30 degrees
    c, s = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    corner = (box.center[0] + 0.2 * c - 0.4 * s, box.center[1] + 0.2 * s + 0.4 * c)
    assert box.distance_m(*corner) == pytest.approx(0.0, abs=1e-9)
    assert box.distance_m(corner[0] + 0.3 * c, corner[1] + 0.3 * s) == pytest.approx(0.3)


def test_ground_truth_view_marks_walls_and_obstacles() -> None:
    scene = load_scene("rooms")
    view = occupancy_view(scene, 0.05)
    occ = view.occupied()
    ix, iy = view.world_to_cell(4.0, 1.0)  # inside the x = 4 wall
    assert occ[iy, ix]
    ix, iy = view.world_to_cell(4.0, 1.9)  # in the door
    assert not occ[iy, ix]
    ix, iy = view.world_to_cell(-0.05, 3.0)  # the arena wall
    assert occ[iy, ix]
    assert np.count_nonzero(view.unknown()) == 0
    with pytest.raises(ValueError, match="resolution_m"):
        occupancy_view(scene, 0.0)


def test_the_documented_example_is_a_valid_scene() -> None:
    doc = Path(__file__).parents[2] / "docs" / "scenes.md"
    example = doc.read_text().split("```toml", 1)[1].split("```", 1)[0]
    scene = parse_scene(tomllib.loads(example), source=str(doc))
    assert scene.target is not None
    assert {o.shape for o in scene.obstacles} == {"box", "cylinder"}
