"""Runs the real onboard service against the simulation for the service tests (no tests here).

``run_service(tmp_path, scenario)`` builds a :class:`simbackend.rig.SimRig` on a tiny scene
written to ``tmp_path`` (a 4.5 m x 3 m arena, one goal 1 m straight ahead), starts
:class:`onboard.service.OnboardService` on it exactly as ``snake-sim`` does (its real drivers
open the emulated LiDAR and IMU ptys and find the FPGA through the rig's pyusb backend), binds a
systemd notify socket (an ``AF_UNIX`` datagram socket in ``tmp_path``) for its ``Notifier``,
connects the real host client as the operator, and runs ``scenario(h)`` on the simulated-time
loop. Everything is deterministic for a seed; every figure is simulated time.

While the scenario runs, a recorder samples at every physics step (240 Hz) what the robot did:
the navigator's mode, the emulated FPGA's joint setpoints, its e-stop and holding state and
the measured joint angles; the client collects every uplink event and the notify socket every
datagram, each with the loop time it was seen at.
"""

from __future__ import annotations

import asyncio
import math
import socket
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from hostlink.client import RobotClient
from onboard.navigator import Mode
from onboard.sdnotify import Notifier
from onboard.service import OnboardService
from protocol.uplink import Event, EventKind, Role, TelemetryKind
from simbackend.devices.fpga import FpgaEmuParams
from simbackend.mission import MissionOptions, build_config
from simbackend.rig import SimRig

FloatArray = npt.NDArray[np.float64]

TOKEN = "service-test-token-0123456789"
START_XY = (2.2, 1.5)
GOAL_XY = (3.2, 1.5)
PHYSICS_DT_S = 1.0 / 240.0

SCENE_TOML = f"""
name = "tiny"
description = "a 1 m leg straight ahead in a small walled arena (service tests)"
time_limit_s = 90.0

[arena]
size_m = [4.5, 3.0]

[start]
x = {START_XY[0]}
y = {START_XY[1]}
yaw_deg = 0.0

[[goals]]
x = {GOAL_XY[0]}
y = {GOAL_XY[1]}
"""


def write_scene(directory: Path) -> Path:
    path = directory / "tiny.toml"
    path.write_text(SCENE_TOML, encoding="utf-8")
    return path


@dataclass(slots=True)
class Sample:
    """What the robot did at one physics step (simulated time ``t_s``)."""

    t_s: float
    mode: Mode
    setpoints_rad: FloatArray  # the emulated FPGA's joint setpoints (what it drives)
    measured_rad: FloatArray  # the joints' measured angles
    fpga_estop: bool
    fpga_holding: bool
    head_xy: tuple[float, float]  # ground truth: the LiDAR origin on the floor, world frame (m)


@dataclass(slots=True)
class Harness:
    """The running service, its rig and client, and what was recorded so far."""

    rig: SimRig
    service: OnboardService
    client: RobotClient
    notify_path: Path
    events: list[tuple[float, Event]] = field(default_factory=list)
    notifications: list[tuple[float, str]] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    contacts: int = 0  # collisions with obstacles over the run (ground truth)

    def now(self) -> float:
        return asyncio.get_running_loop().time()

    async def until(
        self, predicate: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.01
    ) -> float:
        """Wait (simulated time) until ``predicate()``; the time it held, or AssertionError."""
        deadline = self.now() + timeout_s
        while not predicate():
            if self.now() >= deadline:
                nav = self.service.navigator
                raise AssertionError(
                    f"{what}: not within {timeout_s} s (mode {nav.mode.value}, "
                    f"faults {nav.faults}, events {self.kinds()})"
                )
            await asyncio.sleep(poll_s)
        return self.now()

    async def until_mode(self, mode: Mode, timeout_s: float) -> float:
        return await self.until(
            lambda: self.service.navigator.mode is mode, timeout_s, f"mode {mode.value}"
        )

    async def start_goal(self, timeout_s: float = 10.0) -> float:
        """Send the scene's goal and wait until the robot tracks it; the time it started."""
        await self.client.set_goal(*GOAL_XY)
        return await self.until_mode(Mode.TRACKING, timeout_s)

    def kinds(self) -> list[str]:
        return [e.kind.value for _, e in self.events if e.kind is not EventKind.MODE_CHANGED]

    def events_of(self, kind: EventKind) -> list[Event]:
        return [e for _, e in self.events if e.kind is kind]

    def samples_between(self, t0_s: float, t1_s: float) -> list[Sample]:
        return [s for s in self.samples if t0_s <= s.t_s <= t1_s]

    def modes_between(self, t0_s: float, t1_s: float) -> set[Mode]:
        return {s.mode for s in self.samples_between(t0_s, t1_s)}

    def notified(self, field_name: str) -> list[tuple[float, str]]:
        """The datagrams that carry ``field_name`` (``READY=1``, ``WATCHDOG=1``, ...)."""
        return [(t, d) for t, d in self.notifications if field_name in d.split("\n")]


def max_setpoint_step_rad(samples: list[Sample]) -> float:
    """The largest change of any FPGA setpoint between consecutive samples (rad)."""
    if len(samples) < 2:
        return 0.0
    stacked = np.stack([s.setpoints_rad for s in samples])
    return float(np.max(np.abs(np.diff(stacked, axis=0))))


async def _record(h: Harness) -> None:
    loop = asyncio.get_running_loop()
    fpga = h.rig.fpga
    t0 = loop.time()
    k = 0
    while True:
        k += 1
        await asyncio.sleep(max(0.0, t0 + k * PHYSICS_DT_S - loop.time()))
        truth = h.rig.world.head_pose_2d()
        h.samples.append(
            Sample(
                t_s=loop.time(),
                mode=h.service.navigator.mode,
                setpoints_rad=fpga.setpoints_rad(),
                measured_rad=np.asarray(h.rig.world.joint_angles(), dtype=np.float64).copy(),
                fpga_estop=fpga.estop,
                fpga_holding=fpga.holding,
                head_xy=(truth.x_m, truth.y_m),
            )
        )


async def _collect_events(h: Harness) -> None:
    loop = asyncio.get_running_loop()
    async for msg in h.client.telemetry(kinds={TelemetryKind.EVENT}):
        if isinstance(msg, Event):
            h.events.append((loop.time(), msg))


async def _read_notify(sock: socket.socket, h: Harness) -> None:
    loop = asyncio.get_running_loop()
    while True:
        data = await loop.sock_recv(sock, 4096)
        h.notifications.append((loop.time(), data.decode()))


Scenario = Callable[[Harness], Awaitable[None]]


def run_service(
    tmp_path: Path,
    scenario: Scenario,
    *,
    overrides: dict[str, Any] | None = None,
    seed: int = 0,
    fpga: FpgaEmuParams | None = None,
    heartbeat_s: float | None = 2.0,
    before_start: Callable[[SimRig], None] | None = None,
) -> Harness:
    """Run ``scenario`` against the live service; returns the harness with its recordings.

    ``overrides`` are dotted configuration keys (``"service.lidar_stale_s": 0.5``);
    ``heartbeat_s`` is the client's ping period (None: a silent operator); ``before_start``
    runs on the rig before the service starts (e.g. to unplug a device).
    """
    scene = write_scene(tmp_path)
    token_file = tmp_path / "token"
    token_file.write_text(TOKEN + "\n", encoding="utf-8")
    token_file.chmod(0o600)
    notify_path = tmp_path / "notify.sock"
    with (
        SimRig(scene, seed=seed, fpga=fpga) as rig,
        socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify_sock,
    ):
        notify_sock.bind(str(notify_path))
        notify_sock.setblocking(False)
        opts = MissionOptions(seed=seed, config_overrides=dict(overrides or {}))
        config = build_config(rig.scene, rig, opts, tmp_path / "state", token_file)
        if before_start is not None:
            before_start(rig)
        service = OnboardService(
            config, usb_backend=rig.usb_backend, notifier=Notifier(str(notify_path))
        )

        async def main() -> Harness:
            loop = asyncio.get_running_loop()
            port_ready: asyncio.Future[int] = loop.create_future()
            service.set_on_started(lambda p: port_ready.done() or port_ready.set_result(p))
            async with asyncio.TaskGroup() as tg:
                svc_task = tg.create_task(service.run(), name="service")
                port = await asyncio.wait_for(port_ready, 10.0)
                client = RobotClient(
                    f"ws://127.0.0.1:{port}/",
                    TOKEN,
                    Role.OPERATOR,
                    name="service-test",
                    open_timeout_s=60.0,
                    heartbeat_s=heartbeat_s,
                )
                h = Harness(rig, service, client, notify_path)
                helpers = [
                    tg.create_task(_record(h)),
                    tg.create_task(_read_notify(notify_sock, h)),
                ]
                await client.connect()
                helpers.append(tg.create_task(_collect_events(h)))
                try:
                    await scenario(h)
                finally:
                    await asyncio.sleep(0.2)  # let the last events arrive
                    await client.close()
                    if not svc_task.done():
                        service.request_shutdown()
                    await svc_task
                    await asyncio.sleep(0.05)  # the STOPPING datagram and last samples
                    h.contacts = rig.world.contact_count()
                    for task in helpers:
                        task.cancel()
            return h

        return rig.run(main())


def wrapped_angle_diff(a: float, b: float) -> float:
    return abs(math.remainder(a - b, math.tau))
