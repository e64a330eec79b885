"""The uplink adapter (onboard.uplink.port) over a ServicePort that is not the service.

The adapter needs only what ServicePort names: a navigator, an uplink, the device
interfaces, loop timing, the pose covariance and an event log, and four requests. Here the
navigator, drivers and uplink are the real classes (nothing runs: no loop, no devices).
"""

from __future__ import annotations

import math
from pathlib import Path as FsPath

import pytest

from onboard.config import OnboardConfig
from onboard.datatypes import Pose2D
from onboard.drivers import FpgaDriver, RplidarDriver, WitImuDriver
from onboard.errors import InvalidParameter, InvalidState
from onboard.navigator import Mode, Navigator
from onboard.service import LoopStats
from onboard.uplink import ClientInfo, UplinkServer
from onboard.uplink.port import RobotAdapter, ServicePort
from protocol.uplink import Estop, SaveMap, SetGoal, SetMode, SetSteering, Stop

CLIENT = ClientInfo(client_id=1, remote="127.0.0.1:5", name="pc", role="operator")


class _Events:
    def __init__(self) -> None:
        self.seen: list[tuple[float, str, str]] = []

    def on_event(self, t_s: float, kind: str, message: str) -> None:
        self.seen.append((t_s, kind, message))


class _Service:
    """A ServicePort: the parts, and a log of what the adapter asked for."""

    def __init__(self) -> None:
        config = OnboardConfig()
        self.navigator = Navigator(
            params=config.navigator.mission,
            gait=config.gait,
            los=config.los,
            steering=config.steering,
            head=config.head,
            target=config.target,
            planner=config.planner,
            start_pose=Pose2D(0.0, 0.0, 0.0),
        )
        self.lidar = RplidarDriver()
        self.imu = WitImuDriver()
        self.fpga = FpgaDriver()
        self.stats = LoopStats.new()
        self.pose_covariance = [0.0] * 9
        self.recorder: _Events | None = _Events()
        self.asked: list[str] = []
        self.t_s = 12.5
        self.robot = RobotAdapter(self)
        self.uplink = UplinkServer(config.uplink, self.robot)

    def now(self) -> float:
        return self.t_s

    def wake_planner(self) -> None:
        self.asked.append("wake_planner")

    def estop_now(self) -> None:
        self.asked.append("estop_now")

    async def save_map(self, name: str | None = None) -> FsPath:
        self.asked.append(f"save_map {name}")
        return FsPath("/state/maps") / f"{name or 'map'}.yaml"


def test_the_service_stand_in_is_a_service_port() -> None:
    port: ServicePort = _Service()  # mypy checks the structure; this checks it runs
    assert port.now() == 12.5


def test_a_goal_goes_to_the_navigator_and_wakes_the_planner() -> None:
    svc = _Service()
    result = svc.robot.handle_command(SetGoal(id=1, x_m=2.0, y_m=-1.0), client=CLIENT)
    assert result == {"goal": [2.0, -1.0]}
    assert svc.navigator.goal == (2.0, -1.0)
    assert svc.asked == ["wake_planner"]


def test_an_estop_reaches_the_navigator_and_the_fpga_at_once() -> None:
    svc = _Service()
    svc.robot.handle_command(Estop(id=2), client=CLIENT)
    assert svc.navigator.mode is Mode.ESTOP
    assert svc.asked == ["estop_now"]


def test_navigate_without_a_goal_is_refused_and_changes_nothing() -> None:
    svc = _Service()
    with pytest.raises(InvalidState, match="navigate needs a goal"):
        svc.robot.handle_command(SetMode(id=3, mode="navigate"), client=CLIENT)
    assert svc.navigator.mode is Mode.IDLE
    assert svc.asked == []


def test_a_bad_steering_value_is_one_parameter_error_and_keeps_the_steering() -> None:
    svc = _Service()
    before = svc.navigator.los_params
    r_ac = before.lookahead_m + 0.5  # valid on the wire, but not below the lookahead
    with pytest.raises(InvalidParameter, match="acceptance_radius_m must be smaller"):
        svc.robot.handle_command(SetSteering(id=4, r_ac_m=r_ac), client=CLIENT)
    assert svc.navigator.los_params == before


async def test_a_map_save_is_the_services_and_its_event_is_recorded() -> None:
    svc = _Service()
    pending = svc.robot.handle_command(SaveMap(id=5, name="hall"), client=CLIENT)
    assert not isinstance(pending, dict) and pending is not None
    assert await pending == {"path": "/state/maps/hall.yaml"}
    assert svc.asked == ["save_map hall"]
    assert svc.recorder is not None
    assert svc.recorder.seen == [(12.5, "map_saved", "map saved to /state/maps/hall.yaml")]


def test_a_stop_names_the_client_in_the_navigators_event() -> None:
    svc = _Service()
    svc.robot.handle_command(SetGoal(id=1, x_m=1.0, y_m=0.0), client=CLIENT)
    svc.robot.handle_command(Stop(id=6), client=CLIENT)
    messages = [ev.message for ev in svc.navigator.drain_events()]
    assert any("stop from pc" in m for m in messages)


def test_the_speed_is_the_pose_history_over_its_span() -> None:
    svc = _Service()
    assert svc.robot.speed_mps() is None
    svc.robot.publish_tick(0.0, [0.0] * 16)
    svc.navigator.on_pose(Pose2D(0.3, 0.4, 0.0), 1.0, None)
    svc.robot.publish_tick(1.0, [0.0] * 16)
    speed = svc.robot.speed_mps()
    assert speed is not None and math.isfinite(speed) and speed > 0.0
