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
problem as ``file: key.path: problem``, one a line (at most :data:`MAX_PROBLEMS`). The file is
read within the limits of :mod:`protocol.userfiles` (:data:`MAX_CONFIG_BYTES`, nesting, value
count). Beyond each key's own range the model refuses any number that is not finite, any path or
text with a NUL or control character, and inconsistent sections (:func:`cross_field_problems`).
:func:`check_files` opens what the service would open at start (the map file, the token file)
and refuses what it would refuse; ``check-config`` and ``run`` both call it.
"""

from __future__ import annotations

import math
import os
import stat
from collections.abc import Iterator, Mapping
from pathlib import Path, PurePath
from typing import Any, Literal, Self

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.control.los import LosParams
from onboard.control.steering import SteeringParams
from onboard.control.target import TargetParams
from onboard.drivers import FpgaParams, ImuParams, LidarParams
from onboard.drivers.quality import DetectionParams
from onboard.errors import ConfigError
from onboard.navigator import NavigatorParams
from onboard.navigator.explore import ExplorerParams
from onboard.planning import PlannerParams
from onboard.planning.frontiers import ExploreParams
from onboard.recorder.params import RecorderParams
from onboard.slam import SlamParams
from onboard.uplink import UplinkParams
from protocol.userfiles import (
    MAX_TOKEN_FILE_BYTES,
    InputFileError,
    load_toml,
    parse_tokens,
    parse_toml,
    printable,
    read_limited,
    secret_mode_problem,
)

ENV_PREFIX = "SNAKE_ONBOARD__"
STATE_DIRECTORY_ENV = "SNAKE_ONBOARD_STATE_DIRECTORY"
DEFAULT_CONFIG_PATH = Path("/etc/snake-onboard/config.toml")
#: The largest configuration file read (the complete default configuration is about 8 kB).
MAX_CONFIG_BYTES = 256 * 1024
#: The most problems one error lists; the rest are counted.
MAX_PROBLEMS = 20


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
    gc_freeze: bool = Field(
        True,
        description="move the objects alive when the service starts into the garbage "
        "collector's permanent generation (gc.freeze), so a full collection walks only what the "
        "run created: 0.4 ms instead of 90-109 ms of the control loop held off",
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
        "epoll",
        description="the event loop's I/O selector: epoll (the default) takes any number of "
        "descriptors and wakes the control loop to the microsecond (onboard.aio); select() "
        "wakes to the microsecond but takes descriptors below 1024 only (a peer opening ~1,000 "
        "connections kills it); poll() rounds every timeout up to a whole millisecond",
    )
    state_directory: Path = Path("/var/lib/snake-onboard")
    save_map_on_exit: bool = True
    detection: DetectionParams = DetectionParams()
    map_quota_mb: float = Field(
        200.0,
        gt=0.0,
        allow_inf_nan=False,
        description="the most the maps folder under state_directory may hold (MB); a save_map "
        "that would exceed it is refused",
    )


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
    recorder: RecorderParams = RecorderParams()

    @model_validator(mode="after")
    def _consistent(self) -> Self:
        problems = [*value_problems(self), *cross_field_problems(self)]
        if problems:
            raise ValueError("\n".join(problems))
        return self


def _leaves(model: BaseModel, prefix: str = "") -> Iterator[tuple[str, Any]]:
    """Every leaf value of a model with its key path (sequences' items as ``key[i]``)."""
    for name in type(model).model_fields:
        value = getattr(model, name)
        key = f"{prefix}.{name}" if prefix else name
        if isinstance(value, BaseModel):
            yield from _leaves(value, key)
        elif isinstance(value, list | tuple):
            for i, item in enumerate(value):
                yield f"{key}[{i}]", item
        else:
            yield key, value


def value_problems(config: BaseModel) -> list[str]:
    """Numbers that are not finite (``inf`` would turn a limit or a staleness rule off, ``nan``
    every comparison), and paths or names with a NUL or control character (the OS refuses
    them when the file is opened, long after start), each as ``key: problem``."""
    problems = []
    for key, value in _leaves(config):
        if isinstance(value, float) and not math.isfinite(value):
            problems.append(f"{key}: must be a finite number, not {value}")
        elif isinstance(value, str | PurePath) and any(
            ord(c) < 0x20 or ord(c) == 0x7F for c in str(value)
        ):
            problems.append(f"{key}: holds a control character (NUL, newline, ...)")
    return problems


def _is_multiple(value: float, unit: float) -> bool:
    factor = round(value / unit)
    return factor >= 1 and abs(factor * unit - value) <= 1e-6 * value


def cross_field_problems(config: OnboardConfig) -> list[str]:
    """Sections that each pass alone but contradict each other, each as ``key: problem``."""
    problems = []
    counts = {
        "gait.joint_count": config.gait.joint_count,
        "devices.fpga.joint_count": config.devices.fpga.joint_count,
        "uplink.joint_count": config.uplink.joint_count,
    }
    if len(set(counts.values())) > 1:
        listed = ", ".join(f"{k} = {v}" for k, v in counts.items())
        problems.append(f"gait.joint_count: the joint counts disagree ({listed})")
    service = config.service
    if service.battery_cutoff_v > service.battery_warn_v:
        problems.append(
            f"service.battery_cutoff_v: {service.battery_cutoff_v} V is above "
            f"service.battery_warn_v = {service.battery_warn_v} V (the warning comes first)"
        )
    view = service.map_view_resolution_m
    fine = config.slam.map_resolution_m
    if view is not None and not _is_multiple(view, fine):
        problems.append(
            f"service.map_view_resolution_m: {view} m is not a whole multiple of "
            f"slam.map_resolution_m = {fine} m"
        )
    period_s = 1.0 / service.control_rate_hz
    if service.imu_stale_s < period_s:
        problems.append(
            f"service.imu_stale_s: {service.imu_stale_s} s is shorter than one control period "
            f"({period_s:g} s at service.control_rate_hz): the IMU would always be stale"
        )
    scan_period_s = 1.0 / config.devices.lidar.nominal_rate_hz
    if service.lidar_stale_s < scan_period_s:
        problems.append(
            f"service.lidar_stale_s: {service.lidar_stale_s} s is shorter than one scan "
            f"({scan_period_s:g} s at devices.lidar.nominal_rate_hz): the LiDAR would always "
            f"be stale"
        )
    return problems


def _parse_env_value(raw: str) -> Any:
    # Through the bounded reader: "[" * 100000 in a variable is a string, not a RecursionError.
    try:
        return parse_toml(f"v = {raw}".encode("utf-8", "surrogateescape"), "environment")["v"]
    except InputFileError:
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
    """One line per problem: ``source: key.path: message``; at most :data:`MAX_PROBLEMS`."""
    lines = []
    for err in exc.errors(include_url=False, include_input=False):
        loc = ".".join(printable(str(p)) for p in err["loc"])
        msg = str(err["msg"]).removeprefix("Value error, ")
        msg = " ".join(msg.split()) if loc else msg
        if err["type"] == "extra_forbidden":
            msg = "unknown key"
        if loc:
            lines.append(f"{source}: {loc}: {msg}")
        else:
            # A model validator's problems already carry their key, one a line.
            lines.extend(f"{source}: {line}" for line in msg.splitlines() if line.strip())
    return _capped(lines)


def _capped(lines: list[str]) -> str:
    if len(lines) > MAX_PROBLEMS:
        rest = len(lines) - MAX_PROBLEMS
        lines = [*lines[:MAX_PROBLEMS], f"... and {rest} more problem(s)"]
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
    name = printable(str(p))
    try:
        if not stat.S_ISREG(p.stat().st_mode):  # a FIFO would block the open, a device not end
            raise ConfigError(f"{name}: cannot read: not a regular file")
        with p.open("rb") as fp:
            data = load_toml(fp, name, max_bytes=MAX_CONFIG_BYTES)
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read: {exc.strerror or exc}") from None
    except (InputFileError, ValueError) as exc:
        # ValueError: a path the OS cannot take (an embedded NUL)
        raise ConfigError(
            str(exc) if isinstance(exc, InputFileError) else f"{p!r}: {exc}"
        ) from None
    return config_from_mapping(data, source=str(p), env=environ)


def check_files(config: OnboardConfig, source: str = "<config>") -> None:
    """Open what the service opens at start and refuse what it would refuse, as
    :class:`ConfigError` lines ``source: key: problem``: the token file (present, a regular
    file readable by its owner only, at most 64 KiB of tokens of at least 16 printable
    characters, :mod:`protocol.userfiles`), the TLS certificate and key when set (loadable, the
    key not encrypted) and ``slam_map_file`` (a readable, valid map whose cell size divides the
    planner's view)."""
    problems = []
    token_problem = token_file_problem(config.uplink.token_file)
    if token_problem is not None:
        problems.append(f"{source}: uplink.token_file: {token_problem}")
    tls_problem = tls_problem_of(config.uplink)
    if tls_problem is not None:
        problems.append(f"{source}: uplink.tls_cert_file: {tls_problem}")
    if config.slam_map_file is not None:
        map_problem = map_file_problem(config)
        if map_problem is not None:
            problems.append(f"{source}: slam_map_file: {map_problem}")
    if problems:
        raise ConfigError("\n".join(problems))


def token_file_problem(path: Path) -> str | None:
    """Why the uplink could not use the token file at ``path`` (None: it can)."""
    try:
        # stat before open: opening a FIFO would wait for a writer
        mode_problem = secret_mode_problem(path.stat().st_mode, str(path))
        if mode_problem is not None:
            return f"{path}: {mode_problem}"
        with path.open("rb") as fp:
            parse_tokens(read_limited(fp, str(path), MAX_TOKEN_FILE_BYTES), str(path))
    except OSError as exc:
        return f"{path}: {exc.strerror or exc}"
    except InputFileError as exc:
        return str(exc)
    return None


def tls_problem_of(uplink: UplinkParams) -> str | None:
    """Why the uplink could not load its TLS certificate and key (None: it can, or no TLS)."""
    import ssl

    if uplink.tls_cert_file is None or uplink.tls_key_file is None:
        return None

    def no_password() -> bytes:
        # the service has no terminal to ask on: an encrypted key cannot be used
        raise ValueError("the key is encrypted; the service cannot ask for its password")

    context = ssl.SSLContext(ssl.PROTOCOL_TLS_SERVER)
    try:
        context.load_cert_chain(uplink.tls_cert_file, uplink.tls_key_file, password=no_password)
    except (OSError, ssl.SSLError, ValueError) as exc:
        return f"certificate or key unusable: {' '.join(str(exc).split())}"
    return None


def map_file_problem(config: OnboardConfig) -> str | None:
    """Why the service could not localise in ``config.slam_map_file`` (None: it can)."""
    from onboard.mapstore import load_map
    from onboard.slam import HectorSlam
    from protocol.mapfile import MapFileError

    assert config.slam_map_file is not None
    try:
        view = load_map(config.slam_map_file)
    except (MapFileError, OSError, ValueError) as exc:
        return " ".join(str(exc).split())
    if view.resolution_m <= 0.0 or not math.isfinite(view.resolution_m):
        return f"{config.slam_map_file}: the map's resolution {view.resolution_m} m is not usable"
    size_m = max(view.cells.shape) * view.resolution_m
    if size_m > config.slam.map_max_size_m:
        return (
            f"{config.slam_map_file}: the map is {size_m:g} m across, more than "
            f"slam.map_max_size_m = {config.slam.map_max_size_m} m"
        )
    wanted = config.service.map_view_resolution_m
    if wanted is not None:
        fine = config.slam.map_resolution_m
        asked = fine * max(1, round(wanted / fine))  # what the service asks the SLAM for
        if not _is_multiple(asked, view.resolution_m):
            return (
                f"{config.slam_map_file}: its cell size {view.resolution_m} m does not divide "
                f"the view's {asked:g} m (service.map_view_resolution_m)"
            )
    try:
        HectorSlam.from_map(view, config.slam, _start_pose(config))
    except ValueError as exc:
        return f"{config.slam_map_file}: {' '.join(str(exc).split())}"
    return None


def _start_pose(config: OnboardConfig) -> Any:
    from onboard.datatypes import Pose2D

    nav = config.navigator
    return Pose2D(nav.start_x_m, nav.start_y_m, math.radians(nav.start_yaw_deg))
