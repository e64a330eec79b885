"""The body's clearance in a U-turn next to a wall, in pybullet with the real service.

The robot faces a wall 0.36 m off it with its goal behind it, through a door. With back-ups
off (as when it arrives at an explorer's goal with its body bent) no curve leaves along its
heading, so it swings round to one it could not leave along, off the curve; the body trails
the head's track. explore_rooms at seed 2 rubbed the door's jamb 30 times that way.
"""

from __future__ import annotations

from pathlib import Path

from simbackend.mission import MissionOptions, run_mission
from simbackend.scenes import load_scene

SCENE = Path(__file__).with_name("scenes") / "uturn_wall.toml"


def test_a_u_turn_by_a_wall_keeps_the_body_clear_of_the_door_beyond() -> None:
    scene = load_scene(SCENE)
    opts = MissionOptions(seed=1, config_overrides={"navigator.mission.backup_step_m": 0.0})
    result = run_mission(scene, opts)
    rep = result.report
    assert rep["success"], rep["reason"]
    assert rep["collisions"] == 0
    # the head's true track, which the body follows, keeps the planner's inflation (0.2 m)
    # from every obstacle (without the replan once turned round: 0.16 m from the jamb, and
    # the tail rubbed it 8 times)
    clearance = min(
        o.distance_m(x, y) for o in scene.obstacles for x, y in result.recording.true_xy
    )
    assert clearance >= 0.2, clearance


WALL_END = Path(__file__).with_name("scenes") / "uturn_wallend.toml"


def test_a_turn_round_just_past_a_wall_end_keeps_the_body_off_it() -> None:
    # The robot stops 0.2 m from a partition's end and turns round to a goal behind it. A
    # curve that turns round at once swings the body, still lying beside the wall's end, out
    # onto it (without the stretch before each arc keeping the outer room: 25 contacts, links
    # 10-12, as bench/long/explore_building.toml did); this one goes on 0.8 m first.
    scene = load_scene(WALL_END)
    result = run_mission(scene, MissionOptions(seed=1))
    rep = result.report
    assert rep["success"], rep["reason"]
    assert rep["collisions"] == 0
