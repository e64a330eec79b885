"""The service's configuration: one pydantic model for every parameter, read from TOML.

The file is ``/etc/snake-onboard/config.toml`` on the robot (``deploy/config.example.toml`` lists
every key with its default). Each section is the parameter model of the component that owns
it (the SLAM's ``SlamParams``, the planner's ``PlannerParams``, ...), so a parameter is defined
in exactly one place. Units are in the key names; angles are degrees in the file.

Environment overrides: ``SNAKE_ONBOARD__<SECTION>__<KEY>=value`` (double underscores between
levels, case-insensitive), e.g. ``SNAKE_ONBOARD__UPLINK__PORT=9000``; values are parsed as TOML
values when they can be (numbers, booleans, arrays), else taken as strings.
``SNAKE_ONBOARD_STATE_DIRECTORY`` (set by the systemd unit) sets ``service.state_directory``.

Errors: :func:`load_config` raises :class:`onboard.errors.ConfigError` whose message lists every
problem as ``file: key.path: problem``.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.control.los import LosParams
from onboard.control.steering import SteeringParams
from onboard.control.target import TargetParams
from onboard.drivers import FpgaParams, ImuParams, LidarParams
from onboard.errors import ConfigError
from onboard.navigator import NavigatorParams
from onboard.navigator.explore import ExplorerParams
from onboard.planning import PlannerParams
from onboard.planning.frontiers import ExploreParams
from onboard.slam import SlamParams
from onboard.uplink import UplinkParams

ENV_PREFIX = "SNAKE_ONBOARD__"
STATE_DIRECTORY_ENV = "SNAKE_ONBOARD_STATE_DIRECTORY"
DEFAULT_CONFIG_PATH = Path("/etc/snake-onboard/config.toml")


class _Section(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class DevicesConfig(_Section):
    """Where the devices are: serial ports and the FPGA's USB ids."""

    lidar: LidarParams = LidarParams()
    imu: ImuParams = ImuParams()
    fpga: FpgaParams = FpgaParams()


class ServiceConfig(_Section):
    """The runtime: rates, safety limits, the state directory."""

    control_rate_hz: float = Field(50.0, ge=10.0, le=500.0)
    lidar_stale_s: float = Field(0.5, gt=0.0, description="no scan for this long -> fault")
    imu_stale_s: float = Field(0.1, gt=0.0, description="no IMU sample for this long -> fault")
    startup_grace_s: float = Field(
        3.0, ge=0.0, description="staleness is not judged while the devices start"
    )
    battery_warn_v: float = Field(7.0, ge=0.0, description="report below this bus voltage")
    battery_cutoff_v: float = Field(6.6, ge=0.0, description="stop below this bus voltage")
    link_loss_timeout_s: float = Field(
        10.0, gt=0.0, description="operator silent this long while moving -> action"
    )
    link_loss_action: Literal["stop", "continue"] = "stop"
    watchdog_max_lateness_ms: float = Field(
        20.0, gt=0.0, description="WATCHDOG=1 only while p99 control lateness is below this"
    )
    map_view_resolution_m: float | None = Field(
        0.05,
        gt=0.0,
        description="cell size of the map the planner and the host see (a whole multiple of "
        "slam.map_resolution_m; None: the SLAM's own); saved maps keep the SLAM's",
    )
    gil_switch_interval_ms: float = Field(
        1.0,
        gt=0.0,
        le=100.0,
        description="the interpreter's thread switch interval while the service runs "
        "(Python's default is 5 ms): how long a worker thread running Python code (SLAM, "
        "planning) can hold the control loop off",
    )
    realtime_priority: int | None = Field(
        None,
        ge=1,
        le=99,
        description="run the event loop's thread (the control loop, the drivers, the head "
        "stabiliser) at SCHED_FIFO with this priority, the worker threads at normal priority; "
        "None: normal priority. A refused priority (no LimitRTPRIO) is logged, not fatal",
    )
    event_loop_selector: Literal["select", "poll", "epoll"] = Field(
        "select",
        description="the event loop's I/O selector: select() wakes the control loop to the "
        "microsecond, poll() and epoll() round every timeout up to a whole millisecond (~0.75 ms "
        "of lateness per tick); select() takes file descriptors below 1024 only",
    )
    state_directory: Path = Path("/var/lib/snake-onboard")
    save_map_on_exit: bool = True


class StartConfig(_Section):
    """The robot's pose at start in the world frame (the map frame is the world frame)."""

    start_x_m: float = 0.0
    start_y_m: float = 0.0
    start_yaw_deg: float = 0.0
    mission: NavigatorParams = NavigatorParams()


class OnboardConfig(_Section):
    """Every parameter of the service, one section per component."""

    robot_name: str = "snake"
    devices: DevicesConfig = DevicesConfig()
    service: ServiceConfig = ServiceConfig()
    navigator: StartConfig = StartConfig()
    slam: SlamParams = SlamParams()
    slam_map_file: Path | None = Field(
        None, description="a saved map (YAML) to localise in without updating it"
    )
    planner: PlannerParams = PlannerParams()
    gait: GaitParams = GaitParams()
    los: LosParams = LosParams()
    steering: SteeringParams = SteeringParams()
    head: HeadParams = HeadParams()
    target: TargetParams = TargetParams()
    explore: ExplorerParams = ExplorerParams()
    frontiers: ExploreParams = ExploreParams()
    uplink: UplinkParams = UplinkParams()


def _parse_env_value(raw: str) -> Any:
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def _apply_env(data: dict[str, Any], env: Mapping[str, str]) -> dict[str, Any]:
    out: dict[str, Any] = {k: (dict(v) if isinstance(v, dict) else v) for k, v in data.items()}
    for key, raw in env.items():
        if key == STATE_DIRECTORY_ENV:
            service = out.setdefault("service", {})
            if isinstance(service, dict):
                service.setdefault("state_directory", raw)
            continue
        if not key.upper().startswith(ENV_PREFIX):
            continue
        parts = [p.lower() for p in key[len(ENV_PREFIX) :].split("__") if p]
        if not parts:
            continue
        node: dict[str, Any] = out
        for p in parts[:-1]:
            child = node.get(p)
            child = dict(child) if isinstance(child, dict) else {}
            node[p] = child
            node = child
        node[parts[-1]] = _parse_env_value(raw)
    return out


def format_validation_error(source: str, exc: ValidationError) -> str:
    """One line per problem: ``source: key.path: message``."""
    lines = []
    for err in exc.errors():
        loc = ".".join(str(p) for p in err["loc"]) or "(top level)"
        msg = err["msg"]
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        lines.append(f"{source}: {loc}: {msg}")
    return "\n".join(lines)


def config_from_mapping(
    data: Mapping[str, Any], *, source: str = "<config>", env: Mapping[str, str] | None = None
) -> OnboardConfig:
    """Validate a parsed configuration (plus environment overrides) into the model."""
    merged = _apply_env(dict(data), env if env is not None else {})
    try:
        return OnboardConfig.model_validate(merged)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(source, exc)) from None


def load_config(
    path: str | os.PathLike[str] | None, *, env: Mapping[str, str] | None = None
) -> OnboardConfig:
    """Read and validate the TOML file at ``path`` (None: defaults plus the environment)."""
    environ = os.environ if env is None else env
    if path is None:
        return config_from_mapping({}, source="<defaults>", env=environ)
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return config_from_mapping(data, source=str(p), env=environ)
