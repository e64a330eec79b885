"""The service's side of the uplink: commands into the navigator, telemetry out.

:class:`RobotAdapter` implements :class:`onboard.uplink.RobotPort`. Commands become navigator
calls (whose :mod:`onboard.errors` exceptions the uplink turns into wire codes); the service
calls the ``publish_*`` methods from its loops, and the uplink throttles each stream to its
configured rate per client, so publishing is cheap and never waits.

The adapter sees the service only through :class:`ServicePort`, the few things it reads
(the navigator, the devices' interfaces, the loop timing) and asks for (the time, a planner
wake-up, an e-stop now, a map save); the service implements it, and imports this module,
never the other way round.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from collections.abc import Awaitable
from pathlib import Path as FsPath
from typing import Protocol, TypeVar

from pydantic import BaseModel, ValidationError

from onboard.datatypes import JointReading, LaserScan, OccupancyView, Path, Pose2D
from onboard.drivers.interfaces import ImuDevice, JointBus, LidarDevice
from onboard.errors import InvalidParameter, InvalidState
from onboard.navigator import Fault, Mode, Navigator
from onboard.uplink.convert import joints_message, path_message, pose_message, scan_message
from onboard.uplink.maptiles import MapChange
from onboard.uplink.server import ClientInfo, CommandResult, UplinkServer
from protocol import rplidar
from protocol.uplink import (
    Cancel,
    Command,
    CommandMode,
    Estop,
    Event,
    EventKind,
    LidarScanStatus,
    ReleaseEstop,
    Resume,
    RobotMode,
    SaveMap,
    SetGait,
    SetGoal,
    SetMode,
    SetSteering,
    Status,
    Stop,
    TelemetryKind,
)

M = TypeVar("M", bound=BaseModel)


class LoopTiming(Protocol):
    """The control loop's timing figures, ms, over the service's sliding window."""

    def p99_lateness_ms(self) -> float: ...

    def p99_lag_ms(self) -> float: ...


class EventLog(Protocol):
    """Where events are kept besides the uplink and the journal (the flight recorder)."""

    def on_event(self, t_s: float, kind: str, message: str) -> None: ...


class ServicePort(Protocol):
    """What :class:`RobotAdapter` reads of the service and asks it to do.

    Times are the event loop's (s); ``pose_covariance`` is the SLAM's 3x3 (x, y, yaw)
    covariance, row-major; ``recorder`` is None when the flight recorder is off.
    """

    @property
    def navigator(self) -> Navigator: ...

    @property
    def uplink(self) -> UplinkServer: ...

    @property
    def lidar(self) -> LidarDevice: ...

    @property
    def imu(self) -> ImuDevice: ...

    @property
    def fpga(self) -> JointBus: ...

    @property
    def stats(self) -> LoopTiming: ...

    @property
    def pose_covariance(self) -> list[float]: ...

    @property
    def recorder(self) -> EventLog | None: ...

    def now(self) -> float: ...

    def wake_planner(self) -> None:
        """The navigator may want a plan (or a frontier decision): let the planner look."""

    def estop_now(self) -> None:
        """Send the FPGA's e-stop at once (after ``navigator.estop``)."""

    async def save_map(self, name: str | None = None) -> FsPath:
        """Save the map under the state directory; the YAML's path."""
        ...


def _updated(model: M, changes: dict[str, object]) -> M:
    """A copy of ``model`` with ``changes``, validated (a bad value -> InvalidParameter)."""
    data = model.model_dump()
    data.update({k: v for k, v in changes.items() if v is not None})
    try:
        return type(model).model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"])
        raise InvalidParameter(f"{where}: {first['msg']}") from None


_journal = logging.getLogger("onboard.events")
_WARNING_EVENTS = frozenset(
    {
        EventKind.FAULT_RAISED,
        EventKind.ESTOP,
        EventKind.LINK_LOST,
    }
)
_WARNING_NAMES = frozenset({"battery_low", "device_degraded"})


def _journal_event(t_s: float, name: str, kind: EventKind, message: str, mode: Mode) -> None:
    """Every event the uplink hears also goes to the journal (onboard.journal), with fields;
    ``name`` is the service's own name for it (``battery_low`` travels as ``info``)."""
    warn = kind in _WARNING_EVENTS or name in _WARNING_NAMES
    level = logging.WARNING if warn else logging.INFO
    fields = {"event": name, "mode": mode.value, "t_s": f"{t_s:.3f}"}
    _journal.log(level, "%s", message, extra={"fields": fields})


class RobotAdapter:
    """Implements the uplink's ``RobotPort`` over the service's navigator."""

    def __init__(self, service: ServicePort) -> None:
        self._svc = service
        self._last_path: Path | None = None
        self._poses: deque[tuple[float, float, float]] = deque(maxlen=64)
        self._started_s: float | None = None

    # ----------------------------------------------------------- RobotPort
    def handle_command(
        self, command: Command, *, client: ClientInfo
    ) -> CommandResult | Awaitable[CommandResult]:
        svc = self._svc
        nav = svc.navigator
        t = svc.now()
        match command:
            case SetGoal():
                yaw = None if command.yaw_deg is None else math.radians(command.yaw_deg)
                nav.set_goal(command.x_m, command.y_m, yaw, t)
                svc.wake_planner()
                return {"goal": [command.x_m, command.y_m]}
            case Cancel():
                nav.cancel(t)
            case Stop():
                nav.stop(t, f"stop from {client.name or client.remote}")
            case Estop():
                nav.estop(t, f"e-stop from {client.name or client.remote}")
                svc.estop_now()
            case ReleaseEstop():
                nav.release_estop(t)
            case Resume():
                nav.resume(t)
                svc.wake_planner()
            case SetMode():
                self._set_mode(command.mode, t, command.return_home)
            case SetGait():
                params = _updated(
                    nav.gait_params,
                    {
                        "amplitude_deg": command.amplitude_deg,
                        "temporal_freq_radps": command.temporal_freq_radps,
                        "spatial_freq_rad": command.spatial_freq_rad,
                    },
                )
                nav.set_gait(params, t)
                return {"gait": params.model_dump(mode="json")}
            case SetSteering():
                los = _updated(
                    nav.los_params,
                    {"lookahead_m": command.r_los_m, "acceptance_radius_m": command.r_ac_m},
                )
                steering = _updated(
                    nav.steering_params,
                    {"k_p": command.k_p, "k_d_s": command.k_d_s, "u_lim_deg": command.u_lim_deg},
                )
                nav.set_steering(los, steering)
                return {
                    "los": los.model_dump(mode="json"),
                    "steering": steering.model_dump(mode="json"),
                }
            case SaveMap():
                return self._save_map(command.name)
            case _:
                raise InvalidState(f"{command.type} is not handled by the robot")
        return None

    async def _save_map(self, name: str | None) -> CommandResult:
        path = await self._svc.save_map(name)
        self.event(self._svc.now(), "map_saved", f"map saved to {path}")
        return {"path": str(path)}

    def _set_mode(self, mode: CommandMode, t: float, return_home: bool | None = None) -> None:
        nav = self._svc.navigator
        if mode is CommandMode.IDLE:
            nav.idle(t)
        elif mode is CommandMode.FOLLOW:
            nav.follow(t)
        elif mode is CommandMode.EXPLORE:
            nav.explore(t, return_home)
            self._svc.wake_planner()
        else:
            goal = nav.goal
            if goal is None:
                raise InvalidState("navigate needs a goal: send set_goal")
            nav.set_goal(goal[0], goal[1], None, t)
            self._svc.wake_planner()

    def on_operator_change(self, present: bool) -> None:
        t = self._svc.now()
        self.event(t, "operator_changed", "operator connected" if present else "operator left")

    # ------------------------------------------------------------ telemetry
    def event(self, t_s: float, kind: str, message: str) -> None:
        try:
            k = EventKind(kind)
        except ValueError:
            k = EventKind.INFO
        _journal_event(t_s, kind, k, message, self._svc.navigator.mode)
        self._svc.uplink.publish(Event(stamp_s=max(0.0, t_s), kind=k, message=message[:1000]))
        if self._svc.recorder is not None:
            self._svc.recorder.on_event(t_s, kind, message)

    def publish_tick(self, t_s: float, targets_rad: list[float]) -> None:
        """Each control tick: pose and joints, built only when the uplink's rate gates will
        pass them (they are offered at the control rate and sent at their own)."""
        svc = self._svc
        uplink = svc.uplink
        if self._started_s is None:
            self._started_s = t_s
        pose = svc.navigator.pose
        self._poses.append((t_s, pose.x_m, pose.y_m))
        if uplink.wants(TelemetryKind.POSE):
            uplink.publish(pose_message(pose, t_s, svc.pose_covariance))
        if uplink.wants(TelemetryKind.JOINTS):
            reading = svc.fpga.latest
            actual = list(reading.angles_rad) if reading is not None else []
            uplink.publish(joints_message(t_s, targets_rad, actual))
        path = svc.navigator.path
        if path is not self._last_path:
            self._last_path = path
            svc.uplink.publish(path_message(path, t_s))

    def on_scan(self, scan: LaserScan, pose: Pose2D) -> None:
        svc = self._svc
        if svc.uplink.wants(TelemetryKind.SCAN):
            svc.uplink.publish(scan_message(scan, pose, svc.uplink.params.scan_max_beams))

    def on_map(self, view: OccupancyView, change: MapChange | None = None) -> None:
        self._svc.uplink.publish_map(view, change)

    def speed_mps(self) -> float | None:
        if len(self._poses) < 2:
            return None
        t0, x0, y0 = self._poses[0]
        t1, x1, y1 = self._poses[-1]
        if t1 - t0 <= 0.0:
            return None
        return min(100.0, math.hypot(x1 - x0, y1 - y0) / (t1 - t0))

    def _target_xy(self) -> tuple[float, float] | None:
        """The tracked target's centre in the map frame (its detection is in the laser frame,
        placed with the current pose), or None."""
        nav = self._svc.navigator
        det = nav.tracked_target
        if det is None:
            return None
        pose = nav.pose
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        x = pose.x_m + c * det.x_m - s * det.y_m
        y = pose.y_m + s * det.x_m + c * det.y_m
        if not (math.isfinite(x) and math.isfinite(y)) or max(abs(x), abs(y)) > 1e5:
            return None
        return (x, y)

    def publish_status(self, t_s: float) -> None:
        svc = self._svc
        if not svc.uplink.wants(TelemetryKind.STATUS):
            return
        nav = svc.navigator
        goal = nav.goal
        status = Status(
            stamp_s=max(0.0, t_s),
            mode=RobotMode(nav.mode.value),
            estopped=nav.mode is Mode.ESTOP,
            battery_v=_battery_v(svc.fpga.latest),
            faults=[
                f.name.lower() for f in Fault if f.name and f is not Fault.NONE and f in nav.faults
            ],
            loop_lateness_p99_ms=svc.stats.p99_lateness_ms(),
            loop_lag_ms=svc.stats.p99_lag_ms(),
            operator_present=svc.uplink.counters().operator_present,
            uptime_s=max(0.0, t_s - (self._started_s if self._started_s is not None else t_s)),
            speed_mps=self.speed_mps(),
            cross_track_m=_cross_track_m(nav),
            goal=goal,
            target=self._target_xy(),
            devices={
                h.device: h.state.value
                for h in (svc.lidar.health(), svc.imu.health(), svc.fpga.health())
            },
            lidar=_lidar_scan_status(svc.lidar),
        )
        svc.uplink.publish(status)


def _battery_v(reading: JointReading | None) -> float | None:
    """The FPGA's bus voltage for the status, V, bounded to the wire's range (None: unknown)."""
    if reading is not None and math.isfinite(reading.battery_v):
        return min(1000.0, max(0.0, reading.battery_v))
    return None


def _cross_track_m(nav: Navigator) -> float | None:
    """The tracker's cross-track error, m, while tracking a path (None otherwise)."""
    los = nav.last_los
    if los is not None and nav.mode is Mode.TRACKING and math.isfinite(los.cross_track_m):
        return los.cross_track_m
    return None


def _lidar_scan_status(lidar: object) -> LidarScanStatus | None:
    """The LiDAR's mode, sample rate and beams per revolution, from its health counters (and
    its mode's name where the driver has one)."""
    health = getattr(lidar, "health", None)
    if health is None:
        return None
    counters = health().counters
    if counters.get("scan_mode_id", -1) < 0:
        return None
    mode = getattr(lidar, "scan_mode", None)
    return LidarScanStatus(
        mode=mode.name[:64] if isinstance(mode, rplidar.ScanMode) and mode.name else None,
        sample_rate_hz=float(counters.get("sample_rate_hz", 0)),
        beams_per_revolution=int(counters.get("beams_per_revolution", 0)),
    )
