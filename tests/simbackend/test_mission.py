"""A whole mission on a tiny scene: the real service, drivers, uplink and client, simulated."""

from __future__ import annotations

import asyncio
import itertools
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from onboard.navigator import Mode
from simbackend import simloop
from simbackend.cli import main as sim_main
from simbackend.cli import summary_lines
from simbackend.mission import (
    CREEP_SPEED_MPS,
    MissionOptions,
    Recording,
    _record,
    build_config,
    follow_duration_s,
    judge_standoff,
    run_mission,
)
from simbackend.scenes import load_scene

TINY = """
name = "tiny"
time_limit_s = 90.0
[arena]
size_m = [5.0, 3.0]
friction = 1.0
walls = true
[start]
x = 2.0
y = 1.5
yaw_deg = 0.0
[[goals]]
x = 2.7
y = 1.5
[[obstacles]]
shape = "box"
center = [4.2, 1.5]
size = [0.2, 1.0, 0.4]
yaw_deg = 0.0
"""


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("scenes") / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    return path


@pytest.fixture(scope="module")
def first_run(tiny: Path) -> dict[str, object]:
    return run_mission(load_scene(tiny), MissionOptions(seed=3)).report


def test_the_tiny_mission_arrives_without_collision(first_run: dict[str, object]) -> None:
    rep = first_run
    assert rep["success"], rep
    assert rep["reached_goals"] == 1 and rep["collisions"] == 0
    te = rep["tracking_error_m"]
    assert isinstance(te, dict) and te["max"] is not None and te["max"] < 0.06
    ate = rep["slam_ate_m"]
    assert isinstance(ate, dict) and ate["rmse"] is not None and ate["rmse"] < 0.03
    for key in ("sim_time_s", "wall_time_s", "realtime_factor", "head_pitch_deg", "replans"):
        assert key in rep
    assert rep["backups"] == 0  # its start leaves room to turn


def test_the_same_seed_gives_the_same_report(tiny: Path, first_run: dict[str, object]) -> None:
    again = run_mission(load_scene(tiny), MissionOptions(seed=3)).report
    drop = {"wall_time_s", "realtime_factor", "planning_time_s"}  # wall-clock figures
    assert {k: v for k, v in again.items() if k not in drop} == {
        k: v for k, v in first_run.items() if k not in drop
    }


def test_a_goal_on_an_obstacle_is_refused_at_once(tiny: Path, tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    # the goal sits on the box's near face, in plain view of the LiDAR from the start
    bad.write_text(TINY.replace("x = 2.7\ny = 1.5", "x = 4.1\ny = 1.5"), encoding="utf-8")
    report = tmp_path / "r.json"
    code = sim_main(["run", str(bad), "--seed", "1", "--report", str(report)])
    assert code == 1
    text = report.read_text(encoding="utf-8")
    assert '"success": false' in text and "refused" in text
    assert '"sim_time_s": 2.' in text  # ended right after the start-up wait, not at the limit


def test_a_bad_scene_is_one_clear_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "broken.toml"
    bad.write_text(TINY.replace("radius", "").replace("size_m = [5.0, 3.0]", "size_m = -1"))
    assert sim_main(["run", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "broken.toml" in err[0] and "size_m" in err[0]


def test_the_summary_names_back_ups_only_when_there_were_some(
    first_run: dict[str, object],
) -> None:
    assert not any("back-up" in line for line in summary_lines(dict(first_run)))
    lines = summary_lines({**first_run, "backups": 2})
    assert any(", 2 back-ups, planning median" in line for line in lines)


def test_the_summary_says_what_was_not_measured(first_run: dict[str, object]) -> None:
    assert any("tracking error  mean" in line for line in summary_lines(dict(first_run)))
    follow = {"standoff_m": 0.6, "target_contacts": 0}
    never = {"mean": 0.0, "p95": 0.0, "max": 0.0}
    lines = summary_lines(
        {
            **first_run,
            "tracking_samples": 0,
            "follow": {**follow, "standoff_error_m": never, "samples": 0},
        }
    )
    assert "  tracking error  none measured (no path was tracked)" in lines
    assert "  following       stand-off 0.60 m, never held, 0 target contacts" in lines
    held = {"mean": 0.0571, "p95": 0.08, "max": 0.0998}
    lines = summary_lines(
        {**first_run, "follow": {**follow, "standoff_error_m": held, "samples": 9}}
    )
    assert any("stand-off 0.60 m, error mean 5.71 cm max 9.98 cm, 0 target" in ln for ln in lines)


def test_a_stopping_target_faster_than_the_snake_is_waited_for() -> None:
    scene = load_scene("target")
    tgt = scene.target
    assert tgt is not None and tgt.mode == "stop"
    route = sum(math.dist(a, b) for a, b in itertools.pairwise([tuple(p) for p in tgt.waypoints]))
    slow = follow_duration_s(scene)
    assert slow == pytest.approx(tgt.start_delay_s + route / tgt.speed_mps + 20.0)
    fast = scene.model_copy(update={"target": tgt.model_copy(update={"speed_mps": 0.2})})
    reach = math.dist((scene.start.x, scene.start.y), tuple(tgt.waypoints[0])) + route
    assert follow_duration_s(fast) == pytest.approx(reach / CREEP_SPEED_MPS + 20.0)
    looping = scene.model_copy(
        update={"target": tgt.model_copy(update={"speed_mps": 0.2, "mode": "loop"})}
    )
    # a target that keeps moving cannot be caught by waiting: one pass, as before
    assert follow_duration_s(looping) == pytest.approx(tgt.start_delay_s + route / 0.2 + 20.0)


def test_the_stand_off_is_judged_once_the_robot_has_closed_in() -> None:
    # judged from the first sample within the follower's band (0.05 m): 0.69 and 0.702, a
    # robot still creeping up at the target's speed round 0.7 m, are not judged yet
    err, why = judge_standoff(np.array([2.0, 1.2, 0.69, 0.702, 0.645, 0.58, 0.62, 0.61]), 0.6, 0.05)
    assert why == "" and err.n == 4 and err.max == pytest.approx(0.045)
    err, why = judge_standoff(np.array([1.5, 0.9, 0.69, 0.72]), 0.6, 0.05)
    assert err.n == 0 and "never came within 0.05 m of its 0.60 m stand-off" in why
    assert "nearest 0.09 m off it" in why
    err, why = judge_standoff(np.array([0.9, 0.6, 0.64, 0.95, 0.7]), 0.6, 0.05)
    assert err.max == pytest.approx(0.35) and "0.35 m off at worst" in why
    err, why = judge_standoff(np.zeros(0), 0.6, 0.05)
    assert err.n == 0 and why == "no distance to the target was measured"


def test_the_recorder_samples_between_control_ticks_and_stops_by_its_own_clock() -> None:
    # Samples due at a control tick's instant would run before or after the tick in the timer
    # heap's order; the recorder samples half a period after the ticks and stops at until_s.
    head = SimpleNamespace(rpy_rad=np.zeros(3))
    world = SimpleNamespace(
        head_pose_2d=lambda: SimpleNamespace(x_m=0.0, y_m=0.0),
        head_state=lambda: head,
        target_position=lambda: None,
    )
    service = SimpleNamespace(navigator=SimpleNamespace(mode=Mode.STOPPED, path=None))
    rec = Recording()

    async def main() -> None:
        task = asyncio.create_task(_record(service, SimpleNamespace(world=world), rec, [0], 0.02))  # type: ignore[arg-type]
        await asyncio.sleep(0.105)
        rec.until_s = asyncio.get_running_loop().time() + 0.1  # 0.205 s
        await asyncio.sleep(1.0)
        assert task.done()  # it ended by itself

    simloop.run(main())
    assert rec.t_s == pytest.approx([0.01 + 0.02 * k for k in range(10)])
    assert max(rec.t_s) < 0.205


def test_the_scenes_explore_limit_reaches_the_explorer(tmp_path: Path) -> None:
    """``[explore] max_duration_s`` is the service's ``explore.max_duration_s``; a config
    override still wins, as for every other key."""
    goal = "[[goals]]\nx = 2.7\ny = 1.5\n"
    scene_text = TINY.replace(goal, "[explore]\nmax_duration_s = 600.0\n")
    path = tmp_path / "tiny_explore.toml"
    path.write_text(scene_text, encoding="utf-8")
    scene = load_scene(path)
    rig = SimpleNamespace(lidar_port="/dev/null", imu_port="/dev/null", usb_ids=(1, 2))
    token = tmp_path / "token"
    config = build_config(scene, rig, MissionOptions(), tmp_path / "state", token)
    assert config.explore.max_duration_s == 600.0
    override = MissionOptions(config_overrides={"explore.max_duration_s": 60.0})
    assert build_config(scene, rig, override, tmp_path / "s", token).explore.max_duration_s == 60.0
