"""A fault mission from a scene file: a mid-run fault of each device (a blind LiDAR, a corrupted
LiDAR stream, a stalled IMU, an unplugged FPGA), each reported, held, resumed by the runner as
an operator would, and the goal reached without collision (simulated time, deterministic)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from simbackend.mission import MissionOptions, run_mission
from simbackend.scenes import SceneError, load_scene, parse_scene

SCENE = """
name = "faults"
time_limit_s = 200.0
[arena]
size_m = [5.5, 3.0]
friction = 1.0
walls = true
[start]
x = 2.0
y = 1.5
yaw_deg = 0.0
[[goals]]
x = 3.6
y = 1.5

[[faults]]
device = "lidar"
kind = "blind"
start_s = 8.0
duration_s = 3.0

[[faults]]
device = "lidar"
kind = "corrupt"
start_s = 20.0
duration_s = 4.0
probability = 0.05

[[faults]]
device = "imu"
kind = "stall"
start_s = 32.0
duration_s = 2.0

[[faults]]
device = "fpga"
kind = "unplug"
start_s = 42.0
duration_s = 2.0
"""

# (device, kind) -> the fault the robot must report
EXPECTED = {
    ("lidar", "blind"): "lidar_blind",
    ("lidar", "corrupt"): "lidar_corrupt",
    ("imu", "stall"): "imu_stale",
    ("fpga", "unplug"): "fpga_link",
}


@pytest.fixture(scope="module")
def report(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    path = tmp_path_factory.mktemp("scenes") / "faults.toml"
    path.write_text(SCENE, encoding="utf-8")
    return run_mission(load_scene(path), MissionOptions(seed=2)).report


def test_every_fault_is_seen_held_resumed_and_the_goal_reached(report: dict[str, Any]) -> None:
    assert report["success"], report["reason"]
    assert report["collisions"] == 0
    faults = report["faults"]
    assert [(f["device"], f["kind"]) for f in faults] == list(EXPECTED)
    for f in faults:
        what = f"{f['device']} {f['kind']}"
        assert f["fault"] == f"fault raised: {EXPECTED[(f['device'], f['kind'])]}", what
        # the blind rule waits lidar_blind_s (1.5 s) plus a scan; the others within 1 s
        assert f["detected_after_s"] is not None and f["detected_after_s"] <= 2.0, what
        assert f["resumed_after_end_s"] is not None and f["resumed_after_end_s"] <= 2.0, what
        assert f["moving_after_end_s"] is not None and f["moving_after_end_s"] <= 2.0, what
        after = f["tracking_after_resume_m"]
        assert after is not None and after["max"] < 0.06, (what, after)
        # back on its path (under 3 cm) soon, and it stays within the tracking goal
        assert f["rejoined_after_s"] is not None and f["rejoined_after_s"] <= 3.0, what
        assert f["tracking_after_rejoin_m"]["max"] < 0.06, what
    # the SLAM kept its pose through the blind and the corrupted spells
    assert report["slam_ate_m"]["rmse"] < 0.03


def test_a_scene_fault_must_name_a_device_and_a_kind_it_has() -> None:
    base = {
        "name": "x",
        "arena": {"size_m": [5.0, 3.0]},
        "start": {"x": 2.0, "y": 1.5},
        "goals": [{"x": 3.0, "y": 1.5}],
    }
    fault = {"device": "imu", "kind": "blind", "start_s": 1.0, "duration_s": 1.0}
    with pytest.raises(SceneError, match="only the lidar can be blind"):
        parse_scene({**base, "faults": [fault]})
    with pytest.raises(SceneError, match="faults"):
        parse_scene({**base, "faults": [{**fault, "device": "gps"}]})
    ok = parse_scene({**base, "faults": [{**fault, "device": "lidar"}]})
    assert ok.faults[0].end_s == 2.0


def test_the_corridor_fault_scene_loads() -> None:
    scene = load_scene(Path(__file__).parent / "scenes" / "corridor-faults.toml")
    assert {(f.device, f.kind) for f in scene.faults} == set(EXPECTED)
