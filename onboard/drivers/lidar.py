"""The RPLIDAR (A-series) driver: the configured scan mode over serial, one ``LaserScan`` per
revolution.

Public API::

    LidarParams(port, baudrate=256000, scan_mode="typical", motor_pwm=None, ...)
    RplidarDriver(params)
        .run()          long-running task: open, reset, health, info, motor, modes, scan;
                        stall / unplug / device error -> restart with backoff
        .scans          Mailbox[LaserScan] (bounded, newest wins; .latest = newest scan)
        .info           protocol.rplidar.DeviceInfo | None (from GET_INFO)
        .scan_mode      protocol.rplidar.ScanMode | None (the mode in use)
        .health()       DeviceHealth (counters: revolutions, stalls, decoder drops, the mode's
                        id, sample rate and beams per revolution, ...)
    probe_lidar(params) -> LidarProbe   one-shot: info, health, motor control, scan modes
                                        (for ``snake-onboard probe``); raises DeviceError

Start-up, as Slamtec's SDK does it (protocol/rplidar.py): open the port and clear DTR (the
SDK's serial channel does: on an adapter whose motor follows DTR that starts it; a pty has no
modem lines, ENOTTY is ignored); STOP; RESET (optional) and wait ``reset_settle_s`` while the
device reboots and prints its banner, which is discarded; GET_HEALTH (ERROR -> DEVICE_ERROR,
retried with backoff; WARNING is noted and scanning goes on); GET_INFO; for an A2/A3-class
model (major id 2 or more) GET_ACC_BOARD_FLAG: bit 0 set means the adapter drives the motor by
SET_MOTOR_PWM, otherwise by DTR. The scan modes: firmware 1.24 and later answer
GET_LIDAR_CONF (mode count, typical mode, each mode's µs per sample, max distance, answer type
and name); older firmware has the two legacy modes (Standard and Express, from
GET_SAMPLERATE, 16 m). The mode is ``scan_mode`` ("typical", or a mode name, matched without
case; one the device does not offer is a DEVICE_ERROR naming those it does). Motor on: PWM
``motor_pwm``, or the device's own reference PWM (GET_LIDAR_CONF DESIRED_ROT_FREQ, 600 when it
has none), or DTR cleared. Then SCAN (a mode answered with standard nodes) or EXPRESS_SCAN with
the mode id (0 on legacy firmware). Every request waits at most ``request_timeout_s``.

Each revolution becomes a ``LaserScan`` in the laser frame (``onboard.datatypes``): the
device's clockwise angles ``a`` become counter-clockwise ``wrap(mount_yaw_rad - a)``; a
distance of 0 (no return) is ``nan``; beams keep the order they were measured in. Times: the
revolution is decoded when the next one's first sample is read, at loop time ``t_read``; it
ended ``t_arr = t_read - trailing samples x µs per sample - the last node's or capsule's
line time`` (``revolution_end_s``: in capsule modes the decoder holds one capsule back); with
the measured revolution period ``T`` (smoothed interval between arrivals; ``1 /
nominal_rate_hz`` until measured) beam ``i`` at clockwise angle progress ``f_i`` in [0, 1)
from the first beam was measured at ``t_arr - T (1 - f_i)``; ``stamp_s`` is the last beam's.

Health: STARTING during start-up, RUNNING while revolutions arrive, STALLED when none came
for ``stall_timeout_s`` (``start_timeout_s`` for the first one, motor spin-up) or a request
was not answered, UNPLUGGED when the port vanished (``SerialException`` / ``OSError``: the
port is reopened), DEVICE_ERROR when the device reports a health error. Leaving a session
(restart or cancellation) sends STOP and stops the motor (SET_MOTOR_PWM 0, or DTR set) if the
port is still there. Ranges beyond the mode's max distance are reported as ``range_max_m``
(the smaller of the configured and the mode's). Times are loop seconds, never wall time.
"""

from __future__ import annotations

import asyncio
import contextlib
import errno
import math
from dataclasses import dataclass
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
from onboard.errors import DeviceError
from protocol import rplidar
from protocol import rplidar_capsules as caps

_TWO_PI = 2.0 * math.pi
_E = TypeVar(
    "_E",
    rplidar.DeviceHealth,
    rplidar.DeviceInfo,
    rplidar.SampleRate,
    rplidar.LidarConf,
    rplidar.AccBoardFlag,
)
#: Firmware (major << 8 | minor) from which GET_LIDAR_CONF is answered (the SDK's test).
CONF_FIRMWARE = (1 << 8) | 24
#: Model major id from which the SDK asks GET_ACC_BOARD_FLAG (A2, A3).
ACC_BOARD_MAJOR = 2
#: The SDK's PWM when the device names no reference PWM.
FALLBACK_PWM = 600


class LidarParams(BaseModel):
    """Parameters of the RPLIDAR driver (times in seconds on the loop clock)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    port: str = "/dev/snake-lidar"
    baudrate: int = Field(default=256000, gt=0)
    scan_mode: str = Field(default="typical", min_length=1, max_length=63)
    motor_pwm: int | None = Field(default=None, ge=1, le=1023)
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
    """The device reports a health error (or cannot scan as configured)."""


@dataclass(frozen=True, slots=True)
class LidarProbe:
    """What the device says about itself: GET_INFO, GET_HEALTH, how its motor is driven
    (``"pwm"`` or ``"dtr"``), its scan modes and the typical one's id."""

    info: rplidar.DeviceInfo
    health: rplidar.DeviceHealth
    motor_control: str
    modes: tuple[rplidar.ScanMode, ...]
    typical_mode: int
    #: The device's reference PWM (None: it names none).
    pwm_ref: int | None

    @property
    def model_name(self) -> str:
        return f"A{self.info.model >> 4}M{self.info.model & 0xF}"

    @property
    def serial_hex(self) -> str:
        return self.info.serial_number.hex().upper()

    def describe(self) -> list[str]:
        """Lines for a person: model, firmware, serial, health, motor, modes."""
        i, h = self.info, self.health
        lines = [
            f"RPLIDAR {self.model_name} (model 0x{i.model:02X}), firmware "
            f"{i.firmware_major}.{i.firmware_minor:02d}, hardware {i.hardware}, "
            f"serial {self.serial_hex}",
            f"health {rplidar.HealthStatus(h.status).name if h.status < 3 else h.status}"
            f" (error code 0x{h.error_code:04x}), motor by {self.motor_control}",
        ]
        for m in self.modes:
            typical = " (typical)" if m.mode_id == self.typical_mode else ""
            lines.append(
                f"mode {m.mode_id} {m.name}{typical}: {m.us_per_sample:g} us/sample "
                f"({m.sample_rate_hz / 1000:.1f} kHz), {m.max_distance_m:g} m, "
                f"answer 0x{m.answer_type:02X}"
            )
        return lines


def _set_dtr(port: SerialPort, value: bool) -> bool:
    """Set the DTR line as the SDK's serial channel does; False where the port has no modem
    lines (a pty: ENOTTY) or no serial object."""
    serial_obj = getattr(port.writer.transport, "serial", None)
    if serial_obj is None:
        return False
    try:
        serial_obj.dtr = value
    except OSError as exc:
        if exc.errno in (errno.ENOTTY, errno.EINVAL):
            return False
        raise PortGone(f"setting DTR failed: {exc}") from exc
    except Exception as exc:  # pyserial's SerialException on a vanished port
        raise PortGone(f"setting DTR failed: {exc}") from exc
    return True


def pick_mode(
    modes: tuple[rplidar.ScanMode, ...], typical: int, wanted: str
) -> rplidar.ScanMode | None:
    """The mode named ``wanted`` ("typical": the device's typical mode), None if none."""
    if wanted.lower() == "typical":
        return next((m for m in modes if m.mode_id == typical), None)
    return next((m for m in modes if m.name.lower() == wanted.lower()), None)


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
        self.probe: LidarProbe | None = None
        self.scan_mode: rplidar.ScanMode | None = None
        self._beams_last = 0
        self._motor_pwm_on = False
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
                "capsules": d.capsules,
                "bad_capsules": d.bad_capsules,
                "dropped_capsules": d.dropped_capsules,
                "overwritten": self._scans.overwritten,
                # the mode in use (-1 before one is chosen), its sample rate (Hz) and the
                # beams of the last revolution
                "scan_mode_id": self.scan_mode.mode_id if self.scan_mode is not None else -1,
                "sample_rate_hz": round(self.scan_mode.sample_rate_hz) if self.scan_mode else 0,
                "beams_per_revolution": self._beams_last,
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
        probe = await self._probe(loop, port)
        health = probe.health
        if health.status == rplidar.HealthStatus.ERROR:
            raise _HealthError(f"LiDAR reports a health error (code 0x{health.error_code:04x})")
        if health.status == rplidar.HealthStatus.WARNING:
            self._health.last_error = f"LiDAR health warning (code 0x{health.error_code:04x})"
        mode = pick_mode(probe.modes, probe.typical_mode, p.scan_mode)
        if mode is None:
            offered = ", ".join(m.name for m in probe.modes)
            raise _HealthError(f"LiDAR has no scan mode {p.scan_mode!r} (it offers {offered})")
        self.scan_mode = mode
        if probe.motor_control == "pwm":
            pwm = p.motor_pwm or probe.pwm_ref or FALLBACK_PWM
            port.write(rplidar.encode_set_motor_pwm(pwm))
            self._motor_pwm_on = True
        else:
            _set_dtr(port, False)  # the motor runs while DTR is clear
        self._decoder.sample_duration_us = mode.us_per_sample
        if mode.answer_type == rplidar.DataType.SCAN:
            port.write(rplidar.encode_request(rplidar.Command.SCAN))
        else:
            conf = _firmware(probe.info) >= CONF_FIRMWARE
            port.write(rplidar.encode_express_scan(mode.mode_id if conf else 0))

    async def _probe(self, loop: asyncio.AbstractEventLoop, port: SerialPort) -> LidarProbe:
        """Stop, reset, and ask the device what it is (see the module docstring)."""
        p = self.params
        _set_dtr(port, False)  # as the SDK's serial channel does on open
        port.write(rplidar.encode_request(rplidar.Command.STOP))
        await asyncio.sleep(p.stop_settle_s)
        if p.reset_on_start:
            port.write(rplidar.encode_request(rplidar.Command.RESET))
            await asyncio.sleep(p.reset_settle_s)
        port.discard_input()
        self._decoder.reset()
        health = await self._request(loop, port, rplidar.Command.GET_HEALTH, rplidar.DeviceHealth)
        self.device_health = health
        info = await self._request(loop, port, rplidar.Command.GET_INFO, rplidar.DeviceInfo)
        self.info = info
        motor = "dtr"
        if info.model >> 4 >= ACC_BOARD_MAJOR:
            flag = await self._request(
                loop,
                port,
                rplidar.Command.GET_ACC_BOARD_FLAG,
                rplidar.AccBoardFlag,
                rplidar.encode_get_acc_board_flag(),
            )
            motor = "pwm" if flag.motor_pwm else "dtr"
        pwm_ref: int | None = None
        if _firmware(info) >= CONF_FIRMWARE:
            count = (await self._conf(loop, port, rplidar.ConfType.SCAN_MODE_COUNT)).u16() or 0
            typical = (await self._conf(loop, port, rplidar.ConfType.SCAN_MODE_TYPICAL)).u16()
            modes = tuple([await self._mode_conf(loop, port, i) for i in range(count)])
            desired = await self._conf(loop, port, rplidar.ConfType.DESIRED_ROT_FREQ)
            if len(desired.data) >= 4:
                pwm_ref = int.from_bytes(desired.data[2:4], "little") or None
            typical_id = typical if typical is not None else 0
        else:
            rate = await self._request(
                loop, port, rplidar.Command.GET_SAMPLERATE, rplidar.SampleRate
            )
            modes = (
                rplidar.ScanMode(0, "Standard", rate.standard_us, 16.0, rplidar.DataType.SCAN),
                rplidar.ScanMode(
                    1, "Express", rate.express_us, 16.0, rplidar.DataType.EXPRESS_CAPSULE
                ),
            )
            typical_id = 1  # the SDK's typical mode of a legacy unit
        self.probe = LidarProbe(info, health, motor, modes, typical_id, pwm_ref)
        return self.probe

    async def _conf(
        self,
        loop: asyncio.AbstractEventLoop,
        port: SerialPort,
        conf_type: rplidar.ConfType,
        mode_id: int | None = None,
    ) -> rplidar.LidarConf:
        wire = rplidar.encode_get_lidar_conf(conf_type, mode_id)
        for _ in range(2):  # (a late answer to an earlier query is skipped once)
            answer = await self._request(
                loop, port, rplidar.Command.GET_LIDAR_CONF, rplidar.LidarConf, wire
            )
            if answer.conf_type == conf_type:
                return answer
        raise _HealthError(
            f"LiDAR answers GET_LIDAR_CONF 0x{conf_type:02X} with entry 0x{answer.conf_type:X}"
        )

    async def _mode_conf(
        self, loop: asyncio.AbstractEventLoop, port: SerialPort, mode_id: int
    ) -> rplidar.ScanMode:
        us = await self._conf(loop, port, rplidar.ConfType.SCAN_MODE_US_PER_SAMPLE, mode_id)
        dist = await self._conf(loop, port, rplidar.ConfType.SCAN_MODE_MAX_DISTANCE, mode_id)
        ans = await self._conf(loop, port, rplidar.ConfType.SCAN_MODE_ANS_TYPE, mode_id)
        name = await self._conf(loop, port, rplidar.ConfType.SCAN_MODE_NAME, mode_id)
        us_q8, dist_q8 = us.u32(), dist.u32()
        if us_q8 is None or dist_q8 is None or not ans.data or not name.data:
            raise _HealthError(f"LiDAR describes scan mode {mode_id} incompletely")
        return rplidar.ScanMode(mode_id, name.text(), us_q8 / 256.0, dist_q8 / 256.0, ans.data[0])

    async def _request(
        self,
        loop: asyncio.AbstractEventLoop,
        port: SerialPort,
        command: rplidar.Command,
        answer: type[_E],
        wire: bytes | None = None,
    ) -> _E:
        """Send ``command`` (or the request ``wire``) and wait for its ``answer`` event
        (``_Stall`` on timeout)."""
        port.write(wire if wire is not None else rplidar.encode_request(command))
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
        mode = self.scan_mode
        # the rate and period from the revolutions' ends: their arrival varies with where
        # the end falls in a capsule
        end_s = revolution_end_s(rev, arrival_s, mode, p.baudrate)
        self._health.data(end_s)
        period_s = self._health.rate.interval_s
        if not (0.25 * nominal_s <= period_s <= 4.0 * nominal_s):  # also nan: not measured
            period_s = nominal_s
        self._health.set_state(DeviceState.RUNNING, arrival_s)
        self._backoff.reset()
        self._beams_last = int(rev.angles_rad.size)
        range_max_m = min(p.range_max_m, mode.max_distance_m) if mode else p.range_max_m
        scan = revolution_to_scan(rev, end_s, period_s, p, range_max_m=range_max_m)
        self._scans.put(scan)

    def _stop_device(self, port: SerialPort) -> None:
        """Stop scanning and the motor; best effort (the port may already be gone)."""
        try:
            port.write(rplidar.encode_request(rplidar.Command.STOP))
            if self._motor_pwm_on:
                port.write(rplidar.encode_set_motor_pwm(0))
            elif self.probe is not None:
                _set_dtr(port, True)  # the DTR-driven motor stops
        except PortGone:
            pass
        self._motor_pwm_on = False


def revolution_end_s(
    rev: rplidar.Revolution,
    arrival_s: float,
    mode: rplidar.ScanMode | None,
    baudrate: int,
) -> float:
    """When ``rev``'s last beam was measured, for a revolution decoded at ``arrival_s``: the
    samples the decoder had received after it (``trailing_samples``: the next revolution's
    first ones, a capsule kept back) took their sample periods, and the last node or capsule
    its time on the line (8N1). Without a known mode, ``arrival_s``."""
    if mode is None or mode.us_per_sample <= 0:
        return arrival_s
    wire_bytes = caps.CAPSULE_LENGTH.get(int(mode.answer_type), rplidar.NODE_LENGTH)
    return arrival_s - rev.trailing_samples * mode.us_per_sample * 1e-6 - wire_bytes * 10 / baudrate


def revolution_to_scan(
    rev: rplidar.Revolution,
    arrival_s: float,
    period_s: float,
    params: LidarParams,
    *,
    range_max_m: float | None = None,
) -> LaserScan:
    """One decoded revolution as a ``LaserScan`` (see the module docstring for the maths).

    ``arrival_s``: loop time at which the revolution was complete (the next start node was
    read); ``period_s``: the revolution period, seconds; ``range_max_m`` the scan's maximum
    range (default ``params.range_max_m``; returns beyond it are no returns).
    """
    range_max = params.range_max_m if range_max_m is None else range_max_m
    cw = np.asarray(rev.angles_rad, dtype=np.float64)
    ccw = np.mod(params.mount_yaw_rad - cw + math.pi, _TWO_PI) - math.pi
    ranges = np.asarray(rev.distances_m, dtype=np.float64).copy()
    ranges[~((ranges > 0.0) & (ranges <= range_max))] = np.nan  # 0 = no return (nan stays)
    # progress round the revolution from the start node; unwrapped, so a last beam whose
    # angle wrapped past 360 deg counts as the end of this revolution, not its start
    progress = np.clip((_unwrap(cw) - cw[0]) / _TWO_PI, 0.0, 1.0) if cw.size else cw
    times = arrival_s - period_s * (1.0 - progress)
    return LaserScan(
        stamp_s=float(times.max()) if times.size else arrival_s,
        angles_rad=ccw,
        ranges_m=ranges,
        range_min_m=params.range_min_m,
        range_max_m=range_max,
        quality=np.asarray(rev.qualities, dtype=np.uint8),
        point_times_s=times,
    )


def _unwrap(angles_rad: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """``np.unwrap(angles_rad)``, returning the angles themselves when no step reaches π (a
    revolution wraps at most once, at its end: most have nothing to unwrap)."""
    if (np.abs(np.diff(angles_rad)) < math.pi).all():  # nan steps go to np.unwrap too
        return angles_rad
    return np.unwrap(angles_rad)


def _firmware(info: rplidar.DeviceInfo) -> int:
    return (info.firmware_major << 8) | info.firmware_minor


async def probe_lidar(params: LidarParams) -> LidarProbe:
    """Open the port, ask the device what it is (info, health, motor control, scan modes;
    see the module docstring), stop it and close the port. One attempt, no retries; raises
    ``DeviceError`` with a one-line reason when the port cannot be opened or the device does
    not answer."""
    driver = RplidarDriver(params)
    loop = asyncio.get_running_loop()
    port: SerialPort | None = None
    try:
        port = await open_port(params.port, params.baudrate, params.open_timeout_s)
        return await driver._probe(loop, port)
    except _Stall as exc:
        raise DeviceError(f"LiDAR at {params.port}: {exc}") from exc
    except _HealthError as exc:
        raise DeviceError(f"LiDAR at {params.port}: {exc}") from exc
    except PortGone as exc:
        raise DeviceError(f"LiDAR at {params.port}: {exc}") from exc
    finally:
        if port is not None:
            with contextlib.suppress(PortGone):
                port.write(rplidar.encode_request(rplidar.Command.STOP))
        await close_port(port, params.close_timeout_s)
