"""A whole mission in simulation: the real onboard service against the emulated devices,
commanded over the uplink by the host's client, measured from ground truth.

``run_mission`` builds the pybullet world and the emulated LiDAR, IMU and FPGA (``SimRig``),
starts :class:`onboard.service.OnboardService` on them exactly as on the robot (the devices are
found through their pty paths and the pyusb backend, nothing else differs), connects a
:class:`hostlink.client.RobotClient` as the operator, sends the scene's goals in order and waits
for each arrival or failure. A recorder samples the ground truth beside the service's own
state; :mod:`simbackend.metrics` turns the samples into the report.

In the default mode everything runs on a :class:`simbackend.simloop.SimEventLoop` in simulated
time (faster than real time, bit-identical for a seed); with ``realtime=True`` the clock is
paced to the wall clock so that ``snake-host`` can connect from another terminal.
"""

from __future__ import annotations

import asyncio
import itertools
import math
import os
import secrets
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path as FsPath
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt

from hostlink.client import CommandError, RobotClient
from onboard.aio import wait_for
from onboard.config import OnboardConfig, config_from_mapping
from onboard.datatypes import OccupancyView, Path
from onboard.navigator import GAIT_MODES, Mode
from onboard.service import OnboardService
from protocol.uplink import Event, EventKind, Role, TelemetryKind
from simbackend.devices.lidar import PROFILES
from simbackend.exploration import ExplorationTruth, coverage_and_accuracy
from simbackend.metrics import Summary, TrackingRecorder, ate, path_length
from simbackend.recording import record_overrides, record_truth
from simbackend.rig import SimRig
from simbackend.scenes import FaultSpec, Scene

FloatArray = npt.NDArray[np.float64]


@dataclass(slots=True)
class MissionOptions:
    """How to run a mission (everything but the scene)."""

    seed: int = 0
    realtime: bool = False
    port: int = 0
    token_file: FsPath | None = None
    time_limit_s: float | None = None  # simulated seconds; None: the scene's or a default
    progress: Callable[[str], None] | None = None
    config_overrides: dict[str, Any] = field(default_factory=dict)
    startup_s: float = 2.0  # simulated seconds for the devices to start and the first map
    record: FsPath | None = None  # the flight recording with ground truth (simbackend.recording)


@dataclass(slots=True)
class FaultRecord:
    """One scripted fault as it went (simulated seconds on the service's clock): injected at
    ``start_s``, lifted at ``end_s``; the robot reported it at ``detected_s`` (its first
    ``fault_raised`` from ``start_s`` on, with ``message``), was resumed at ``resumed_s`` and
    crept again at ``moving_s``."""

    spec: FaultSpec
    start_s: float
    end_s: float
    detected_s: float | None = None
    message: str = ""
    resumed_s: float | None = None
    moving_s: float | None = None


@dataclass(slots=True)
class Recording:
    """What the recorder sampled (control rate) and what the service reported."""

    t_s: list[float] = field(default_factory=list)
    true_xy: list[tuple[float, float]] = field(default_factory=list)
    pitch_deg: list[float] = field(default_factory=list)
    roll_deg: list[float] = field(default_factory=list)
    moving: list[bool] = field(default_factory=list)
    tracking: TrackingRecorder = field(default_factory=TrackingRecorder)
    planned: list[Path] = field(default_factory=list)
    leg_paths: dict[int, Path] = field(default_factory=dict)  # the last path of each goal
    follow_distance_m: list[float] = field(default_factory=list)  # LiDAR to target, following
    slam_est: list[tuple[float, float]] = field(default_factory=list)
    slam_true: list[tuple[float, float]] = field(default_factory=list)
    final_view: OccupancyView | None = None
    faults: list[FaultRecord] = field(default_factory=list)  # the scene's, as they went
    until_s: float = math.inf  # the recorder takes no sample at or after this simulated time
    # exploring: (simulated s from the start, coverage, map accuracy) every COVERAGE_EVERY_S
    coverage: list[tuple[float, float, float]] = field(default_factory=list)
    explore_done_s: float | None = None  # when the exploration said it was done
    frontiers: list[tuple[float, float, float]] = field(default_factory=list)  # (t, x, y) chosen


@dataclass(slots=True)
class MissionResult:
    """The report's figures (see docs/report.md) plus the recording for the plots."""

    report: dict[str, Any]
    recording: Recording


PROGRESS_EVERY_S = 20.0  # simulated seconds between progress lines
COVERAGE_EVERY_S = 10.0  # simulated seconds between an exploration's coverage samples

QUIET_TELEMETRY: dict[str, Any] = {
    "uplink.status_rate_hz": 1.0,
    "uplink.pose_rate_hz": 1.0,
    "uplink.joints_rate_hz": 1.0,
    "uplink.scan_rate_hz": 1.0,
}
"""Telemetry rates of a mission in simulated time. Its only client is the runner's operator,
which reads events and nothing else (a client outside the process cannot follow a clock that
runs faster than the wall's), so the streams are kept alive at 1 Hz rather than sent at the
robot's rates; paths, events and the map go out as on the robot. ``--realtime`` and any
``config_overrides`` keep their own."""


CREEP_SPEED_MPS = 0.03
"""About how fast the snake creeps under the default gait (DESIGN §7: 29 mm/s at A = 30°,
ω_t = 2 rad/s); what the runner's time budgets assume."""

STANDOFF_BAND_M = 0.1
"""A follow run holds its stand-off when the distance stays within this of it, from the first
time the robot has closed in to within the follower's own band (``standoff_band_m``) of it."""


def default_time_limit_s(scene: Scene) -> float:
    """Room for the snake at ~3 cm/s over 3× the straight-line legs, plus start-up; an hour
    for an exploration (its scene's ``time_limit_s`` says otherwise)."""
    if scene.explore is not None:
        return 3600.0
    legs = 0.0
    x, y = scene.start.x, scene.start.y
    for g in scene.goals:
        legs += math.hypot(g.x - x, g.y - y)
        x, y = g.x, g.y
    return 60.0 + 3.0 * legs / CREEP_SPEED_MPS


def _make_token_file(path: FsPath | None, directory: FsPath) -> tuple[FsPath, str]:
    if path is not None and path.exists():
        return path, path.read_text(encoding="utf-8").strip()
    token = secrets.token_urlsafe(24)
    target = path if path is not None else directory / "token"
    target.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(target, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        f.write(token + "\n")
    os.chmod(target, 0o600)
    return target, token


class DeviceAddresses(Protocol):
    """Where the service finds the emulated devices: a SimRig, or a rig in another process
    (``simbackend.remote.RigProcess``)."""

    @property
    def lidar_port(self) -> str: ...

    @property
    def imu_port(self) -> str: ...

    @property
    def usb_ids(self) -> tuple[int, int]: ...


def build_config(
    scene: Scene,
    rig: DeviceAddresses,
    opts: MissionOptions,
    state_dir: FsPath,
    token_file: FsPath,
) -> OnboardConfig:
    """The onboard configuration for this rig: device paths, start pose, uplink on loopback."""
    vid, pid = rig.usb_ids
    data: dict[str, Any] = {
        "robot_name": f"sim-{scene.name}",
        "devices": {
            "lidar": {"port": str(rig.lidar_port), "baudrate": PROFILES[scene.lidar_profile].baud},
            "imu": {"port": str(rig.imu_port)},
            "fpga": {"vendor_id": vid, "product_id": pid},
        },
        "service": {"state_directory": str(state_dir)},
        "navigator": {
            "start_x_m": scene.start.x,
            "start_y_m": scene.start.y,
            "start_yaw_deg": scene.start.yaw_deg,
        },
        "uplink": {
            "host": "127.0.0.1",
            "port": opts.port,
            "token_file": str(token_file),
            "ping_interval_s": None,
            "open_timeout_s": 60.0,
            "close_timeout_s": 10.0,
        },
    }
    if scene.explore is not None:
        # the scene's own limit for the explorer; the scene's time_limit_s still ends the run
        data["explore"] = {"max_duration_s": scene.explore.max_duration_s}
    for key, value in opts.config_overrides.items():
        node = data
        parts = key.split(".")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return config_from_mapping(data, source=f"simulation of {scene.name}", env={})


async def _record(
    service: OnboardService, rig: SimRig, rec: Recording, leg: list[int], period_s: float
) -> None:
    """Sample ground truth beside the service's state at the control rate, until ``rec.until_s``.

    The samples fall half a period after the control loop's ticks: two timers due at the same
    instant run in the timer heap's order, which other timers' comings and goings (a read's
    timeout) can change, and a sample taken just before or just after a tick that changes the
    mode would count differently. So the same run records the same samples every time.
    """
    loop = asyncio.get_running_loop()
    t0 = loop.time() - 0.5 * period_s
    k = 0
    world = rig.world
    last_path: Path | None = None
    while True:
        k += 1
        await asyncio.sleep(max(0.0, t0 + k * period_s - loop.time()))
        t = loop.time()
        if t >= rec.until_s:
            return
        truth = world.head_pose_2d()
        head = world.head_state()
        nav = service.navigator
        rec.t_s.append(t)
        rec.true_xy.append((truth.x_m, truth.y_m))
        rec.roll_deg.append(math.degrees(float(head.rpy_rad[0])))
        rec.pitch_deg.append(math.degrees(float(head.rpy_rad[1])))
        rec.moving.append(nav.mode in GAIT_MODES)
        for fault in rec.faults:
            if fault.resumed_s is not None and fault.moving_s is None and rec.moving[-1]:
                fault.moving_s = t
        path = nav.path
        if path is not None and path is not last_path:
            rec.planned.append(path)
            rec.leg_paths[leg[0]] = path
            last_path = path
        if nav.mode is Mode.TRACKING and path is not None:
            rec.tracking.add(t, leg[0], (truth.x_m, truth.y_m), path.curve)
        target = world.target_position()
        if nav.mode is Mode.FOLLOWING and target is not None:
            rec.follow_distance_m.append(math.hypot(target[0] - truth.x_m, target[1] - truth.y_m))


def _slam_against_truth(service: OnboardService, rig: SimRig, rec: Recording) -> None:
    """Pair each SLAM pose with the true LiDAR position at its scan's stamp (interpolated)."""
    gt = rig.ground_truth()
    if gt.time_s.size < 2:
        return
    for stamp, est in service.slam_history:
        if not gt.time_s[0] <= stamp <= gt.time_s[-1]:
            continue
        rec.slam_est.append((est.x_m, est.y_m))
        rec.slam_true.append(
            (float(np.interp(stamp, gt.time_s, gt.x_m)), float(np.interp(stamp, gt.time_s, gt.y_m)))
        )


async def _drive(
    client: RobotClient,
    scene: Scene,
    leg: list[int],
    deadline_s: float,
    say: Callable[[str], None],
    service: OnboardService,
    faults: list[FaultRecord],
) -> tuple[int, str]:
    """Send the goals in order; wait for each arrival. Returns (goals reached, failure reason).

    A fault holds the robot; once every fault has cleared the runner resumes, as an operator
    would, and the robot goes on to its goal (the time limit still counts)."""
    loop = asyncio.get_running_loop()
    reached = 0
    events = client.telemetry(kinds={TelemetryKind.EVENT})
    for i, goal in enumerate(scene.goals):
        leg[0] = i
        try:
            await client.set_goal(goal.x, goal.y, getattr(goal, "yaw_deg", None))
        except CommandError as exc:
            return reached, f"goal {i + 1} ({goal.x}, {goal.y}) refused: {exc.message}"
        say(f"goal {i + 1}/{len(scene.goals)} ({goal.x:.2f}, {goal.y:.2f}) sent")
        while True:
            remaining = deadline_s - loop.time()
            if remaining <= 1e-3:
                return reached, (
                    f"time limit reached on goal {i + 1} in mode {service.navigator.mode.value}"
                )
            try:
                msg = await wait_for(anext(events), min(remaining, PROGRESS_EVERY_S))
            except TimeoutError:
                pose = service.navigator.pose
                say(
                    f"t={loop.time():7.1f}s goal {i + 1}/{len(scene.goals)} "
                    f"mode={service.navigator.mode.value} pose=({pose.x_m:.2f}, {pose.y_m:.2f})"
                )
                continue
            if not isinstance(msg, Event):
                continue
            kind = msg.kind
            if kind not in (EventKind.MODE_CHANGED, EventKind.OPERATOR_CHANGED):
                say(f"t={loop.time():7.1f}s event {kind.value}: {msg.message}")
            if kind is EventKind.GOAL_REACHED:
                reached += 1
                say(f"t={loop.time():7.1f}s goal {i + 1} reached")
                break
            if kind is EventKind.PLANNING_FAILED and service.navigator.mode is Mode.STOPPED:
                return reached, f"goal {i + 1}: planning failed: {msg.message}"
            if kind is EventKind.FAULT_RAISED:
                _fault_seen(faults, loop.time(), msg.message)
                continue
            if kind is EventKind.FAULT_CLEARED:
                await _resume_when_clear(client, service, faults, loop.time(), say)
                continue
            if kind is EventKind.STOPPED:
                return reached, f"goal {i + 1}: stopped: {msg.message}"
            if kind is EventKind.ESTOP:
                return reached, f"goal {i + 1}: e-stopped: {msg.message}"
    return reached, ""


async def _inject_faults(
    rig: SimRig,
    specs: list[FaultSpec],
    sim0: float,
    records: list[FaultRecord],
    say: Callable[[str], None],
) -> None:
    """Apply the scene's faults at their times (simulated seconds after ``sim0``) and lift
    them when they end."""
    loop = asyncio.get_running_loop()
    timeline: list[tuple[float, int, FaultSpec, bool]] = []
    for n, spec in enumerate(specs):
        timeline.append((sim0 + spec.start_s, n, spec, True))
        timeline.append((sim0 + spec.end_s, n, spec, False))
    timeline.sort(key=lambda e: (e[0], e[1], e[3]))
    active: dict[int, FaultRecord] = {}
    for at_s, n, spec, begin in timeline:
        await asyncio.sleep(max(0.0, at_s - loop.time()))
        if begin:
            _apply_fault(rig, spec, True)
            active[n] = FaultRecord(spec, loop.time(), sim0 + spec.end_s)
            records.append(active[n])
            say(f"t={loop.time():7.1f}s fault injected: {spec.device} {spec.kind}")
        else:
            _apply_fault(rig, spec, False)
            active[n].end_s = loop.time()
            say(f"t={loop.time():7.1f}s fault lifted: {spec.device} {spec.kind}")


def _apply_fault(rig: SimRig, spec: FaultSpec, on: bool) -> None:
    """Switch one scripted fault on or off through the rig's fault injection."""
    injector = getattr(rig.faults, spec.device)
    if spec.kind == "blind":
        lidar = rig.lidar
        if on:
            _BLIND_SAVED[id(lidar)] = lidar.params
            lidar.params = lidar.params.model_copy(update={"range_max_m": spec.range_m})
        elif id(lidar) in _BLIND_SAVED:
            lidar.params = _BLIND_SAVED.pop(id(lidar))
    elif not on:
        {"stall": injector.resume, "unplug": injector.replug}.get(spec.kind, injector.clear)()
    elif spec.kind == "drop":
        injector.drop_bytes(spec.probability)
    elif spec.kind == "corrupt":
        injector.corrupt_bytes(spec.probability)
    elif spec.kind == "delay":
        injector.delay_bytes(spec.delay_s)
    elif spec.kind == "stall":
        injector.stall()
    else:
        injector.unplug()


_BLIND_SAVED: dict[int, Any] = {}
"""A blinded LiDAR's own parameters, until the fault is lifted."""


def _fault_seen(records: list[FaultRecord], t_s: float, message: str) -> None:
    """The robot reported a fault: the detection of each active scripted fault not yet seen."""
    for fault in records:
        if fault.detected_s is None and fault.start_s <= t_s:
            fault.detected_s = t_s
            fault.message = message


async def _resume_when_clear(
    client: RobotClient,
    service: OnboardService,
    records: list[FaultRecord],
    t_s: float,
    say: Callable[[str], None],
) -> None:
    """Once the robot holds in FAULT with every fault cleared, resume as an operator would."""
    nav = service.navigator
    if nav.mode is not Mode.FAULT or nav.faults:
        return
    try:
        await client.resume()
    except CommandError as exc:
        say(f"t={t_s:7.1f}s resume refused: {exc.message}")
        return
    say(f"t={t_s:7.1f}s faults cleared: resumed")
    for fault in records:
        if fault.detected_s is not None and fault.resumed_s is None:
            fault.resumed_s = t_s


REJOINED_M = 0.03
"""After a resume the robot has rejoined its path once the cross-track error is under this
(the paper's mean on the real robot is 2.54 cm)."""


def _fault_report(rec: Recording) -> list[dict[str, Any]]:
    """Each scripted fault: when it came and went, how soon the robot reported it, when it
    went on, how closely it tracked its path in the 20 s after the resume, how soon it was
    back on its path (``REJOINED_M``) and how closely it tracked in the 20 s after that."""
    out = []
    times = np.asarray(rec.tracking.times_s)
    errors = np.asarray(rec.tracking.errors_m)

    def window(t0: float) -> dict[str, float | None] | None:
        inside = errors[(times >= t0) & (times < t0 + 20.0)]
        return _rounded(Summary.of(inside)) if inside.size else None

    for f in rec.faults:
        after = rejoined = None
        rejoined_s: float | None = None
        if f.moving_s is not None and times.size:
            after = window(f.moving_s)
            back = np.flatnonzero((times >= f.moving_s) & (errors < REJOINED_M))
            if back.size:
                rejoined_s = float(times[back[0]])
                rejoined = window(rejoined_s)
        out.append(
            {
                "device": f.spec.device,
                "kind": f.spec.kind,
                "start_s": _r(f.start_s),
                "end_s": _r(f.end_s),
                "detected_after_s": _r(f.detected_s - f.start_s) if f.detected_s else None,
                "fault": f.message,
                "resumed_after_end_s": _r(f.resumed_s - f.end_s) if f.resumed_s else None,
                "moving_after_end_s": _r(f.moving_s - f.end_s) if f.moving_s else None,
                "tracking_after_resume_m": after,
                "rejoined_after_s": _r(rejoined_s - f.moving_s)
                if rejoined_s is not None and f.moving_s is not None
                else None,
                "tracking_after_rejoin_m": rejoined,
            }
        )
    return out


def follow_duration_s(scene: Scene) -> float:
    """How long to follow: the target's whole motion plus 20 s of holding at the end. A target
    that stops (``mode = "stop"``) faster than the snake creeps is waited for as long as the
    snake needs at ~3 cm/s from its start to the first waypoint and along the route, so that
    the run is judged on the stand-off the robot reaches, not cut off while it closes in."""
    tgt = scene.target
    if tgt is None:
        return 0.0
    pts = [tuple(p) for p in tgt.waypoints]
    length = sum(math.dist(a, b) for a, b in itertools.pairwise(pts))
    speed = max(tgt.speed_mps, 1e-3)
    motion = tgt.start_delay_s + length / speed
    if tgt.mode == "stop":
        start = (scene.start.x, scene.start.y)
        motion = max(motion, (math.dist(start, pts[0]) + length) / CREEP_SPEED_MPS)
    return motion + 20.0


def judge_standoff(
    distances_m: FloatArray, standoff_m: float, closed_in_m: float
) -> tuple[Summary, str]:
    """The stand-off error from the first sample within ``closed_in_m`` of ``standoff_m`` on
    (the robot has closed in: the follower's own band, so a robot still creeping up at the
    target's speed just outside it is not judged yet), and why the run fails on it ('' if it
    held within ``STANDOFF_BAND_M``): the robot never closed in (and how near it came), or
    the error left the band after it did (how far)."""
    d = np.asarray(distances_m, dtype=np.float64)
    inside = np.nonzero(np.abs(d - standoff_m) <= closed_in_m)[0]
    if not inside.size:
        if not d.size:
            return Summary.of(d), "no distance to the target was measured"
        nearest = float(np.min(np.abs(d - standoff_m)))
        return Summary.of(np.zeros(0)), (
            f"the robot never came within {closed_in_m:g} m of its {standoff_m:.2f} m "
            f"stand-off (nearest {nearest:.2f} m off it; a target faster than the snake "
            "creeps cannot be held)"
        )
    held = np.abs(d[inside[0] :] - standoff_m)
    err = Summary.of(held)
    if err.max > STANDOFF_BAND_M:
        return err, (
            f"stand-off not held within {STANDOFF_BAND_M:g} m: {err.max:.2f} m off at worst"
        )
    return err, ""


async def _follow(
    client: RobotClient,
    scene: Scene,
    deadline_s: float,
    say: Callable[[str], None],
    service: OnboardService,
) -> str:
    """Follow the scene's target for its whole motion; returns a failure reason or ''."""
    loop = asyncio.get_running_loop()
    events = client.telemetry(kinds={TelemetryKind.EVENT})
    try:
        await client.set_mode("follow")
    except CommandError as exc:
        return f"follow refused: {exc.message}"
    say("following the target")
    end = min(deadline_s, loop.time() + follow_duration_s(scene))
    while True:
        remaining = end - loop.time()
        if remaining <= 1e-3:
            return ""
        try:
            msg = await wait_for(anext(events), min(remaining, PROGRESS_EVERY_S))
        except TimeoutError:
            say(f"t={loop.time():7.1f}s following, mode={service.navigator.mode.value}")
            continue
        if isinstance(msg, Event) and msg.kind in (
            EventKind.TARGET_LOST,
            EventKind.FAULT_RAISED,
            EventKind.ESTOP,
        ):
            return f"{msg.kind.value}: {msg.message}"


async def _explore(
    client: RobotClient,
    scene: Scene,
    deadline_s: float,
    say: Callable[[str], None],
    service: OnboardService,
    rec: Recording,
) -> str:
    """Explore until the robot says it is done; returns a failure reason or ''."""
    spec = scene.explore
    assert spec is not None
    loop = asyncio.get_running_loop()
    events = client.telemetry(kinds={TelemetryKind.EVENT})
    try:
        await client.set_mode("explore", return_home=spec.return_home)
    except CommandError as exc:
        return f"explore refused: {exc.message}"
    say("exploring" + (", then back to the start" if spec.return_home else ""))
    while True:
        remaining = deadline_s - loop.time()
        if remaining <= 1e-3:
            return f"time limit reached while exploring, mode {service.navigator.mode.value}"
        try:
            msg = await wait_for(anext(events), min(remaining, PROGRESS_EVERY_S))
        except TimeoutError:
            pose = service.navigator.pose
            cov = f", coverage {100 * rec.coverage[-1][1]:.0f} %" if rec.coverage else ""
            say(
                f"t={loop.time():7.1f}s exploring, mode={service.navigator.mode.value} "
                f"pose=({pose.x_m:.2f}, {pose.y_m:.2f}){cov}"
            )
            continue
        if not isinstance(msg, Event):
            continue
        if msg.kind in (EventKind.FRONTIER_CHOSEN, EventKind.EXPLORATION_DONE):
            say(f"t={loop.time():7.1f}s {msg.kind.value}: {msg.message}")
        if msg.kind is EventKind.EXPLORATION_DONE:
            rec.explore_done_s = loop.time()
            return ""
        if msg.kind in (EventKind.FAULT_RAISED, EventKind.ESTOP):
            return f"{msg.kind.value}: {msg.message}"


async def _sample_coverage(
    service: OnboardService, truth: ExplorationTruth, rec: Recording, t0: float
) -> None:
    """The exploration's coverage and map accuracy every COVERAGE_EVERY_S (simulated)."""
    loop = asyncio.get_running_loop()
    k = 0
    while loop.time() < rec.until_s:
        cov, acc = coverage_and_accuracy(service.view, truth)
        rec.coverage.append((round(loop.time() - t0, 3), cov, acc))
        k += 1
        await asyncio.sleep(max(0.0, t0 + k * COVERAGE_EVERY_S - loop.time()))


async def _mission(
    scene: Scene, rig: SimRig, opts: MissionOptions, workdir: FsPath
) -> MissionResult:
    say = opts.progress or (lambda _m: None)
    token_file, token = _make_token_file(opts.token_file, workdir)
    opts = replace(
        opts, config_overrides={**record_overrides(opts.record), **opts.config_overrides}
    )
    if not opts.realtime:
        overrides = {**QUIET_TELEMETRY, **opts.config_overrides}
        opts = replace(opts, config_overrides=overrides)
    config = build_config(scene, rig, opts, workdir / "state", token_file)
    service = OnboardService(config, usb_backend=rig.usb_backend)
    port_ready = asyncio.get_running_loop().create_future()

    def started(port: int) -> None:
        if not port_ready.done():
            port_ready.set_result(port)

    service.set_on_started(started)
    rec = Recording()
    leg = [0]
    time_limit = (
        opts.time_limit_s or getattr(scene, "time_limit_s", None) or (default_time_limit_s(scene))
    )
    loop = asyncio.get_running_loop()
    wall0 = time.perf_counter()
    sim0 = loop.time()
    reached = 0
    reason = ""
    async with asyncio.TaskGroup() as tg:
        svc_task = tg.create_task(service.run(), name="service")
        port = await port_ready
        url = f"ws://127.0.0.1:{port}/"
        if opts.realtime:
            say(f"uplink {url}  token file {token_file}")
        rec_task = tg.create_task(
            _record(service, rig, rec, leg, 1.0 / config.service.control_rate_hz)
        )
        truth_task = tg.create_task(record_truth(service, rig.world))
        fault_task = (
            tg.create_task(_inject_faults(rig, scene.faults, sim0, rec.faults, say))
            if scene.faults
            else None
        )
        await asyncio.sleep(opts.startup_s)
        cov_task = None
        if scene.explore is not None:
            truth = ExplorationTruth.of(scene, config.planner.inflation_m)
            cov_task = tg.create_task(_sample_coverage(service, truth, rec, sim0))
        async with RobotClient(
            url, token, Role.OPERATOR, name="snake-sim", ping_interval_s=None, open_timeout_s=60.0
        ) as client:
            if scene.goals:
                reached, reason = await _drive(
                    client, scene, leg, sim0 + time_limit, say, service, rec.faults
                )
            elif scene.explore is not None:
                reason = await _explore(client, scene, sim0 + time_limit, say, service, rec)
            else:
                reason = await _follow(client, scene, sim0 + time_limit, say, service)
            # the recording ends half a second on, whatever closing the link then takes
            rec.until_s = loop.time() + 0.5
            await asyncio.sleep(0.5)
        rec.final_view = service.view
        if cov_task is not None:
            cov_task.cancel()
        rec_task.cancel()
        truth_task.cancel()
        if fault_task is not None:
            fault_task.cancel()
        service.request_shutdown()
        await svc_task
    _slam_against_truth(service, rig, rec)
    explorer = service.navigator.exploration
    if explorer is not None:
        rec.frontiers = [(t - sim0, f.goal[0], f.goal[1]) for t, f in explorer.chosen]
    sim_time = loop.time() - sim0
    wall = time.perf_counter() - wall0
    report = _report(scene, opts, rig, service, rec, reached, reason, sim_time, wall)
    return MissionResult(report, rec)


def _report(
    scene: Scene,
    opts: MissionOptions,
    rig: SimRig,
    service: OnboardService,
    rec: Recording,
    reached: int,
    reason: str,
    sim_time: float,
    wall: float,
) -> dict[str, Any]:
    tracking = rec.tracking.summary()
    if rec.slam_est:
        rmse, mx = ate(np.array(rec.slam_est), np.array(rec.slam_true))
    else:
        rmse, mx = math.nan, math.nan
    moving = np.array(rec.moving, dtype=bool)
    pitch = np.abs(np.array(rec.pitch_deg))[moving] if moving.any() else np.array([])
    roll = np.abs(np.array(rec.roll_deg))[moving] if moving.any() else np.array([])
    collisions = rig.world.contact_count()
    target_contacts = rig.world.target_contact_count()
    follow: dict[str, Any] | None = None
    standoff_ok = True
    exploration: dict[str, Any] | None = None
    if scene.explore is not None:
        exploration, why = _exploration_report(scene, service, rec)
        if not reason and why:
            reason = why
    elif not scene.goals:
        standoff = service.config.target.standoff_m
        # judged once the robot has closed in: from its first time within the band
        band = service.config.target.standoff_band_m
        err, why = judge_standoff(np.array(rec.follow_distance_m), standoff, band)
        standoff_ok = not why
        follow = {
            "standoff_m": standoff,
            "standoff_error_m": _rounded(err),
            "samples": err.n,
            "target_contacts": target_contacts,
        }
        if not reason and why:
            reason = why
    success = (
        reached == len(scene.goals)
        and collisions == 0
        and target_contacts == 0
        and standoff_ok
        and not reason
    )
    if not reason and (collisions or target_contacts):
        reason = f"{collisions} collision(s) with obstacles, {target_contacts} with the target"
    times = service.planning_times_s
    return {
        "scene": scene.name,
        "seed": opts.seed,
        "reached_goals": reached,
        "goals": len(scene.goals),
        "success": success,
        "reason": reason,
        "collisions": collisions,
        "sim_time_s": round(sim_time, 3),
        "wall_time_s": round(wall, 3),
        "realtime_factor": round(sim_time / wall, 2) if wall > 0 else None,
        "tracking_error_m": _rounded(tracking),
        "tracking_samples": tracking.n,
        "slam_ate_m": {"rmse": _r(rmse), "max": _r(mx)},
        "slam_updates": len(rec.slam_est),
        "head_pitch_deg": {"p95": _r(float(np.percentile(pitch, 95)) if pitch.size else 0.0)},
        "head_roll_deg": {"p95": _r(float(np.percentile(roll, 95)) if roll.size else 0.0)},
        "path_length_m": _r(sum(p.length_m() for p in rec.leg_paths.values())),
        "travelled_m": _r(path_length(np.array(rec.true_xy))),
        "replans": service.navigator.replans,
        "backups": service.navigator.backups,
        "plans": service.plans_done,
        "planning_time_s": {"median": _r(float(np.median(times)) if times else 0.0)},
        "follow": follow,
        "faults": _fault_report(rec),
        "exploration": exploration,
        "control_lateness_ms": {
            "p50": _r(service.stats.p50_lateness_ms()),
            "p99": _r(service.stats.p99_lateness_ms()),
        },
    }


def _exploration_report(
    scene: Scene, service: OnboardService, rec: Recording
) -> tuple[dict[str, Any], str]:
    """The report's ``exploration`` block (docs/report.md) and why it fails ('' if not)."""
    spec = scene.explore
    assert spec is not None
    truth = ExplorationTruth.of(scene, service.config.planner.inflation_m)
    coverage, accuracy = coverage_and_accuracy(rec.final_view, truth)
    t90 = next((t for t, c, _ in rec.coverage if c >= 0.9), None)
    explorer = service.navigator.exploration
    home_m = None
    if rec.true_xy:
        x, y = rec.true_xy[-1]
        home_m = math.hypot(x - scene.start.x, y - scene.start.y)
    done = explorer is not None and explorer.done_s is not None
    came_home = bool(spec.return_home and home_m is not None and home_m <= spec.home_tolerance_m)
    block = {
        "coverage": _r(coverage),
        "map_accuracy": _r(accuracy),
        "reachable_m2": _r(truth.reachable_m2),
        "time_to_90_s": None if t90 is None else round(t90, 1),
        "time_s": None if rec.explore_done_s is None else round(rec.explore_done_s, 1),
        "travelled_m": _r(path_length(np.array(rec.true_xy))),
        "return_home": spec.return_home,
        "came_home": came_home,
        "home_distance_m": None if home_m is None else _r(home_m),
        "frontiers_chosen": 0 if explorer is None else len(explorer.chosen),
        "frontiers_put_aside": 0 if explorer is None else len(explorer.excluded),
        "done_reason": "" if explorer is None else explorer.done_reason,
        "coverage_over_time": [[t, _r(c), _r(a)] for t, c, a in rec.coverage],
    }
    why = ""
    if not done:
        why = "the exploration did not finish"
    elif spec.return_home and not came_home:
        why = f"not back home: {home_m if home_m is not None else math.nan:.2f} m from the start"
    elif not coverage >= spec.min_coverage:
        why = f"coverage {100 * coverage:.1f} % below {100 * spec.min_coverage:.0f} %"
    elif not accuracy >= spec.min_accuracy:
        why = f"map accuracy {100 * accuracy:.1f} % below {100 * spec.min_accuracy:.0f} %"
    return block, why


def _r(v: float) -> float | None:
    return None if not math.isfinite(v) else round(v, 4)


def _rounded(s: Summary) -> dict[str, float | None]:
    return {k: _r(v) for k, v in s.as_dict().items()}


def run_mission(scene: Scene, opts: MissionOptions) -> MissionResult:
    """Run one mission to its end (arrival, failure or the time limit)."""
    with (
        tempfile.TemporaryDirectory(prefix="snake-sim-") as tmp,
        SimRig(scene, seed=opts.seed, realtime=opts.realtime) as rig,
    ):
        return rig.run(_mission(scene, rig, opts, FsPath(tmp)))
