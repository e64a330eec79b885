"""The RPLIDAR (A3 class) driver: standard scan over serial, one ``LaserScan`` per revolution.

Public API::

    LidarParams(port, baudrate=256000, motor_pwm=660, stall_timeout_s=0.5, ...)
    RplidarDriver(params)
        .run()          long-running task: open, reset, health, info, motor on, scan;
                        stall / unplug / device error -> restart with backoff
        .scans          Mailbox[LaserScan] (bounded, newest wins; .latest = newest scan)
        .info           protocol.rplidar.DeviceInfo | None (from GET_INFO)
        .health()       DeviceHealth (counters: revolutions, stalls, decoder drops, ...)

Start-up (Slamtec's protocol, protocol/rplidar.py): STOP; RESET (optional) and wait
``reset_settle_s`` while the device reboots and prints its banner, which is discarded;
GET_HEALTH (ERROR -> DEVICE_ERROR, retried with backoff; WARNING is noted and scanning goes
on); GET_INFO; SET_MOTOR_PWM; SCAN. Every request waits at most ``request_timeout_s``.

Each revolution becomes a ``LaserScan`` in the laser frame (``onboard.datatypes``): the
device's clockwise angles ``a`` become counter-clockwise ``wrap(mount_yaw_rad - a)``; a
distance of 0 (no return) is ``nan``; beams keep the order they were measured in. Times: the
revolution is complete when the next one's start node is read, at loop time ``t_arr``; with
the measured revolution period ``T`` (smoothed interval between arrivals; ``1 /
nominal_rate_hz`` until measured) beam ``i`` at clockwise angle progress ``f_i`` in [0, 1)
from the first beam was measured at ``t_arr - T (1 - f_i)``; ``stamp_s`` is the last beam's.

Health: STARTING during start-up, RUNNING while revolutions arrive, STALLED when none came
for ``stall_timeout_s`` (``start_timeout_s`` for the first one, motor spin-up) or a request
was not answered, UNPLUGGED when the port vanished (``SerialException`` / ``OSError``: the
port is reopened), DEVICE_ERROR when the device reports a health error. Leaving a session
(restart or cancellation) sends STOP and SET_MOTOR_PWM 0 if the port is still there, so the
motor is stopped. Times are loop seconds, never wall time.
"""

from __future__ import annotations

import asyncio
import math
from typing import TypeVar

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.datatypes import LaserScan
from onboard.drivers.health import (
    TIME_EPS_S,
    Backoff,
    DeviceHealth,
    DeviceState,
    HealthTracker,
    run_sessions,
)
from onboard.drivers.interfaces import RawTap
from onboard.drivers.mailbox import Mailbox
from onboard.drivers.serialport import PortGone, SerialPort, close_port, open_port
from protocol import rplidar

_TWO_PI = 2.0 * math.pi
_E = TypeVar("_E", rplidar.DeviceHealth, rplidar.DeviceInfo)


class LidarParams(BaseModel):
    """Parameters of the RPLIDAR driver (times in seconds on the loop clock)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    port: str = "/dev/snake-lidar"
    baudrate: int = Field(default=256000, gt=0)
    motor_pwm: int = Field(default=660, ge=1, le=1023)
    reset_on_start: bool = True
    reset_settle_s: float = Field(default=0.5, ge=0.0)
    stop_settle_s: float = Field(default=0.01, ge=0.0)
    request_timeout_s: float = Field(default=1.0, gt=0.0)
    start_timeout_s: float = Field(default=3.0, gt=0.0)
    stall_timeout_s: float = Field(default=0.5, gt=0.0)
    nominal_rate_hz: float = Field(default=10.0, gt=0.0)
    mount_yaw_rad: float = 0.0
    range_min_m: float = Field(default=0.2, ge=0.0)
    range_max_m: float = Field(default=25.0, gt=0.0)
    open_timeout_s: float = Field(default=2.0, gt=0.0)
    close_timeout_s: float = Field(default=0.5, gt=0.0)
    backoff_initial_s: float = Field(default=0.2, gt=0.0)
    backoff_max_s: float = Field(default=5.0, gt=0.0)
    queue_capacity: int = Field(default=2, ge=1)

    @model_validator(mode="after")
    def _check(self) -> LidarParams:
        if self.range_max_m <= self.range_min_m:
            raise ValueError("range_max_m must exceed range_min_m")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be >= backoff_initial_s")
        return self


class _Stall(Exception):
    """No revolution or no answer in time: restart the device."""


class _HealthError(Exception):
    """The device reports a health error."""


class RplidarDriver:
    """Reads an RPLIDAR in standard scan mode; see the module docstring."""

    def __init__(self, params: LidarParams | None = None) -> None:
        self.params = params if params is not None else LidarParams()
        self._scans: Mailbox[LaserScan] = Mailbox(self.params.queue_capacity)
        self._decoder = rplidar.ResponseDecoder()
        self._health = HealthTracker("lidar")
        self._backoff = Backoff(self.params.backoff_initial_s, self.params.backoff_max_s)
        self.info: rplidar.DeviceInfo | None = None
        self.device_health: rplidar.DeviceHealth | None = None
        self._revolutions = 0
        self._stalls = 0
        self._empty_revolutions = 0
        self.raw_tap: RawTap | None = None  # the port's bytes both ways (the flight recorder)

    @property
    def scans(self) -> Mailbox[LaserScan]:
        return self._scans

    def health(self) -> DeviceHealth:
        d = self._decoder
        return self._health.snapshot(
            {
                "revolutions": self._revolutions,
                "stalls": self._stalls,
                "empty_revolutions": self._empty_revolutions,
                "nodes": d.nodes,
                "bad_nodes": d.bad_nodes,
                "dropped_nodes": d.dropped_nodes,
                "dropped_bytes": d.dropped_bytes,
                "bad_descriptors": d.bad_descriptors,
                "overwritten": self._scans.overwritten,
            }
        )

    async def run(self) -> None:
        """Scan until cancelled; failures are reported in ``health()`` and retried."""
        loop = asyncio.get_running_loop()
        await run_sessions(
            self._health,
            self._backoff,
            lambda: self._session(loop),
            {
                PortGone: DeviceState.UNPLUGGED,
                _Stall: DeviceState.STALLED,
                _HealthError: DeviceState.DEVICE_ERROR,
            },
        )

    # -- one session: open, start, stream ---------------------------------------------------

    async def _session(self, loop: asyncio.AbstractEventLoop) -> None:
        p = self.params
        self._health.set_state(DeviceState.STARTING, loop.time())
        port: SerialPort | None = None
        try:
            port = await open_port(p.port, p.baudrate, p.open_timeout_s)
            port.tap = self.raw_tap
            await self._start(loop, port)
            await self._stream(loop, port)
        finally:
            if port is not None:
                self._stop_device(port)
            await close_port(port, p.close_timeout_s)

    async def _start(self, loop: asyncio.AbstractEventLoop, port: SerialPort) -> None:
        p = self.params
        port.write(rplidar.encode_request(rplidar.Command.STOP))
        await asyncio.sleep(p.stop_settle_s)
        if p.reset_on_start:
            port.write(rplidar.encode_request(rplidar.Command.RESET))
            await asyncio.sleep(p.reset_settle_s)
        port.discard_input()
        self._decoder.reset()
        health = await self._request(loop, port, rplidar.Command.GET_HEALTH, rplidar.DeviceHealth)
        self.device_health = health
        if health.status == rplidar.HealthStatus.ERROR:
            raise _HealthError(f"LiDAR reports a health error (code 0x{health.error_code:04x})")
        if health.status == rplidar.HealthStatus.WARNING:
            self._health.last_error = f"LiDAR health warning (code 0x{health.error_code:04x})"
        self.info = await self._request(loop, port, rplidar.Command.GET_INFO, rplidar.DeviceInfo)
        port.write(rplidar.encode_set_motor_pwm(p.motor_pwm))
        port.write(rplidar.encode_request(rplidar.Command.SCAN))

    async def _request(
        self,
        loop: asyncio.AbstractEventLoop,
        port: SerialPort,
        command: rplidar.Command,
        answer: type[_E],
    ) -> _E:
        """Send ``command`` and wait for its ``answer`` event (``_Stall`` on timeout)."""
        port.write(rplidar.encode_request(command))
        deadline = loop.time() + self.params.request_timeout_s
        while (now := loop.time()) < deadline - TIME_EPS_S:
            data = await port.read_some(deadline - now)
            for event in self._decoder.feed(data) if data else ():
                if isinstance(event, answer):
                    return event
        self._stalls += 1
        raise _Stall(f"no answer to {command.name} within {self.params.request_timeout_s} s")

    async def _stream(self, loop: asyncio.AbstractEventLoop, port: SerialPort) -> None:
        p = self.params
        self._health.rate.reset()
        last_arrival_s = math.nan
        deadline = loop.time() + p.start_timeout_s
        while True:
            now = loop.time()
            if now >= deadline - TIME_EPS_S:
                waited = p.start_timeout_s if math.isnan(last_arrival_s) else p.stall_timeout_s
                self._stalls += 1
                raise _Stall(f"no revolution for {waited} s")
            data = await port.read_some(deadline - now)
            if not data:
                continue
            now = loop.time()
            for event in self._decoder.feed(data):
                if isinstance(event, rplidar.Revolution):
                    self._deliver(event, now)
                    last_arrival_s = now
                    deadline = now + p.stall_timeout_s

    def _deliver(self, rev: rplidar.Revolution, arrival_s: float) -> None:
        p = self.params
        self._revolutions += 1
        if rev.angles_rad.size == 0:
            self._empty_revolutions += 1
            return
        nominal_s = 1.0 / p.nominal_rate_hz
        self._health.data(arrival_s)
        period_s = self._health.rate.interval_s
        if not (0.25 * nominal_s <= period_s <= 4.0 * nominal_s):  # also nan: not measured
            period_s = nominal_s
        self._health.set_state(DeviceState.RUNNING, arrival_s)
        self._backoff.reset()
        scan = revolution_to_scan(rev, arrival_s, period_s, p)
        self._scans.put(scan)

    def _stop_device(self, port: SerialPort) -> None:
        """Stop scanning and the motor; best effort (the port may already be gone)."""
        try:
            port.write(rplidar.encode_request(rplidar.Command.STOP))
            port.write(rplidar.encode_set_motor_pwm(0))
        except PortGone:
            pass


def revolution_to_scan(
    rev: rplidar.Revolution, arrival_s: float, period_s: float, params: LidarParams
) -> LaserScan:
    """One decoded revolution as a ``LaserScan`` (see the module docstring for the maths).

    ``arrival_s``: loop time at which the revolution was complete (the next start node was
    read); ``period_s``: the revolution period, seconds.
    """
    cw = np.asarray(rev.angles_rad, dtype=np.float64)
    ccw = np.mod(params.mount_yaw_rad - cw + math.pi, _TWO_PI) - math.pi
    ranges = np.asarray(rev.distances_m, dtype=np.float64).copy()
    ranges[~(ranges > 0.0)] = np.nan  # 0 = no return (nan stays nan)
    # progress round the revolution from the start node; unwrapped, so a last beam whose
    # angle wrapped past 360 deg counts as the end of this revolution, not its start
    progress = np.clip((_unwrap(cw) - cw[0]) / _TWO_PI, 0.0, 1.0) if cw.size else cw
    times = arrival_s - period_s * (1.0 - progress)
    return LaserScan(
        stamp_s=float(times.max()) if times.size else arrival_s,
        angles_rad=ccw,
        ranges_m=ranges,
        range_min_m=params.range_min_m,
        range_max_m=params.range_max_m,
        quality=np.asarray(rev.qualities, dtype=np.uint8),
        point_times_s=times,
    )


def _unwrap(angles_rad: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``np.unwrap(angles_rad)``, returning the angles themselves when no step reaches π (a
    revolution wraps at most once, at its end: most have nothing to unwrap)."""
    if (np.abs(np.diff(angles_rad)) < math.pi).all():  # nan steps go to np.unwrap too
        return angles_rad
    return np.unwrap(angles_rad)
