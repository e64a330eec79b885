"""``snake-onboard probe``: open each device of a configuration and say what it is.

Public API::

    DeviceReport(device, where, ok, lines, reason)     one device's answer (frozen)
    probe_lidar(params, timeout_s) -> DeviceReport
    probe_imu(params, timeout_s, samples=3) -> DeviceReport
    probe_fpga(params, timeout_s, backend=None) -> DeviceReport
    probe_devices(devices, timeout_s, usb_backend=None) -> list[DeviceReport]   all three
    format_report(report) -> str                       what the command prints for one

The first command a lab runs after wiring the robot. Each device is opened by its production
driver, run as the service runs it (the same start-up: the LiDAR reset, health and info
requests and its motor; the IMU stream; the FPGA's Ping/Info, gains and posture hold), until
it delivers (a revolution, ``samples`` IMU samples, a joint state) or fails; then the driver
is cancelled, which leaves the device as the service leaves it (LiDAR motor stopped, FPGA
holding its posture). The three run concurrently on whatever loop runs the coroutine (the
ordinary asyncio loop on the robot, ``simbackend.simloop.SimEventLoop`` against the
simulation); every wait is on the loop clock.

A device fails with one line: a serial port that does not exist ("no such port"), the
driver's first failure state and its error (unplugged, stalled: "no answer to GET_HEALTH",
device error: a joint count or protocol version mismatch, garbage on the line), or, when it
neither delivers nor fails, "no answer within T s". What each device reports is built by
one small function per device (``_lidar_lines``, ``_imu_lines``, ``_fpga_lines``).
"""

from __future__ import annotations

import asyncio
import math
import os
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from onboard.config import DevicesConfig
from onboard.datatypes import ImuSample, LaserScan
from onboard.drivers import (
    DeviceState,
    FpgaDriver,
    FpgaParams,
    ImuParams,
    LidarParams,
    RplidarDriver,
    WitImuDriver,
)
from onboard.drivers.health import DeviceHealth
from protocol import fpga as fpga_link
from protocol import rplidar

__all__ = [
    "DeviceReport",
    "format_report",
    "probe_devices",
    "probe_fpga",
    "probe_imu",
    "probe_lidar",
]

_POLL_S = 0.02  # how often the driver's state is looked at (loop seconds)
_FAILED = (DeviceState.UNPLUGGED, DeviceState.STALLED, DeviceState.DEVICE_ERROR)
# The series in an RPLIDAR model byte's high nibble (A1 reports 0x18, S1 0x61).
_LIDAR_SERIES = {0x1: "A1", 0x2: "A2", 0x3: "A3", 0x6: "S1"}


@dataclass(frozen=True, slots=True)
class DeviceReport:
    """One device's answer: ``where`` it was looked for (port or USB ids), ``lines`` what
    it is when ``ok``, else ``reason`` (one line)."""

    device: str
    where: str
    ok: bool
    lines: tuple[str, ...] = ()
    reason: str | None = None


async def _drive(
    run: Callable[[], Awaitable[None]],
    health: Callable[[], DeviceHealth],
    ready: Callable[[], bool],
    timeout_s: float,
) -> str | None:
    """Run a driver until ``ready()`` (None), its first failure state, or the timeout (the
    reason); the driver is cancelled either way."""
    loop = asyncio.get_running_loop()
    task = asyncio.ensure_future(run())
    deadline = loop.time() + timeout_s
    try:
        while True:
            if ready():
                return None
            h = health()
            if h.state in _FAILED:
                detail = f": {h.last_error}" if h.last_error else ""
                return f"{h.state.value}{detail}"
            if task.done():  # run() ended on its own: a bug, say what
                exc = task.exception()
                return f"driver stopped: {exc!r}"
            if loop.time() >= deadline:
                return f"no answer within {timeout_s:g} s"
            await asyncio.sleep(_POLL_S)
    finally:
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)


def _missing_port(port: str) -> str | None:
    if os.path.exists(port):
        return None
    return f"no such port {port} (plugged in? udev rule installed?)"


# -- LiDAR ---------------------------------------------------------------------------------


def _lidar_model(info: rplidar.DeviceInfo) -> str:
    series = _LIDAR_SERIES.get(info.model >> 4)
    return f"RPLIDAR {series}" if series else f"RPLIDAR model 0x{info.model:02x}"


def _lidar_lines(driver: RplidarDriver, scan: LaserScan) -> tuple[str, ...]:
    info = driver.info
    assert info is not None  # ready() waited for it
    lines = [
        f"{_lidar_model(info)} (model 0x{info.model:02x}), firmware "
        f"{info.firmware_major}.{info.firmware_minor:02d}, hardware {info.hardware}, "
        f"serial {info.serial_number.hex().upper()}"
    ]
    dh = driver.device_health
    if dh is not None:
        status = rplidar.HealthStatus(dh.status).name if dh.status in (0, 1, 2) else dh.status
        lines.append(f"health {status} (code 0x{dh.error_code:04x})")
    lines.append(_lidar_scan_line(driver, scan))
    probe = driver.probe
    if probe is not None:
        modes = ", ".join(
            f"{m.mode_id} {m.name} {m.sample_rate_hz / 1000:.1f} kHz {m.max_distance_m:g} m"
            + (" (typical)" if m.mode_id == probe.typical_mode else "")
            for m in probe.modes
        )
        lines.append(f"scan modes: {modes}; motor by {probe.motor_control}")
    return tuple(lines)


def _lidar_scan_line(driver: RplidarDriver, scan: LaserScan) -> str:
    """The scan the driver runs: beams a revolution, returns, revolution rate."""
    returns = int(np.count_nonzero(np.isfinite(scan.ranges_m)))
    rate = driver.health().rate_hz
    rate_text = f"{rate:.1f} Hz" if rate > 0.0 else "rate not measured yet"
    mode = driver.scan_mode
    name = f"{mode.name} scan ({mode.sample_rate_hz / 1000:.1f} kHz)" if mode else "scan"
    return f"{name}: {scan.beam_count} beams a revolution ({returns} returns), {rate_text}"


async def probe_lidar(params: LidarParams, timeout_s: float) -> DeviceReport:
    """Reset, query and scan until two revolutions came (the second gives the rate)."""
    missing = _missing_port(params.port)
    if missing is not None:
        return DeviceReport("lidar", params.port, False, reason=missing)
    driver = RplidarDriver(params)
    scans: list[LaserScan] = []

    def ready() -> bool:
        scan = driver.scans.get_nowait()
        if scan is not None:
            scans.append(scan)
        return driver.info is not None and len(scans) >= 2

    reason = await _drive(driver.run, driver.health, ready, timeout_s)
    if reason is not None:
        return DeviceReport("lidar", params.port, False, reason=reason)
    return DeviceReport("lidar", params.port, True, _lidar_lines(driver, scans[-1]))


# -- IMU -----------------------------------------------------------------------------------


def _imu_sample_line(sample: ImuSample) -> str:
    roll, pitch, yaw = (
        math.degrees(a) for a in (sample.roll_rad, sample.pitch_rad, sample.yaw_rad)
    )
    rate = ", ".join(f"{v:+.3f}" for v in sample.rate_radps)
    accel = ", ".join(f"{v:+.2f}" for v in sample.accel_mps2)
    return (
        f"t={sample.stamp_s:.3f} s roll {roll:+.2f}° pitch {pitch:+.2f}° yaw {yaw:+.2f}°, "
        f"rate ({rate}) rad/s, accel ({accel}) m/s²"
    )


def _imu_lines(driver: WitImuDriver, samples: list[ImuSample], shown: int) -> tuple[str, ...]:
    h = driver.health()
    frames, count = h.counters.get("frames", 0), h.counters.get("samples", 0)
    per_sample = f"{frames / count:.1f} frames a sample" if count else "no sample"
    span_s = samples[-1].stamp_s - samples[0].stamp_s
    rate = f"{(len(samples) - 1) / span_s:.0f} samples/s" if span_s > 0.0 else "rate unknown"
    s = driver.settings  # what the sensor reported at connect (after any configuration)
    baud = s.baudrate if s is not None else driver.params.baudrate
    lines = [
        f"{baud} baud, {rate}, {per_sample} "
        f"({frames} frames, {h.counters.get('bad_checksums', 0)} bad checksums)"
    ]
    if s is not None:
        set_rate = f"{s.rate_hz:g} Hz" if s.rate_hz is not None else "rate unknown"
        content = "+".join(s.content_names) or "content unknown"
        version = f"0x{s.version:04X}" if s.version is not None else "unknown"
        lines.append(f"set to {set_rate}, frames {content}, firmware version {version}")
    lines.extend(_imu_sample_line(s) for s in samples[-shown:])
    return tuple(lines)


async def probe_imu(
    params: ImuParams, timeout_s: float, samples: int = 3, rate_window_s: float = 0.5
) -> DeviceReport:
    """Stream for ``rate_window_s`` of samples (the rate is counted over them) and show the
    last ``samples``."""
    missing = _missing_port(params.port)
    if missing is not None:
        return DeviceReport("imu", params.port, False, reason=missing)
    driver = WitImuDriver(params)
    got: list[ImuSample] = []

    def ready() -> bool:
        while (sample := driver.samples.get_nowait()) is not None:
            got.append(sample)
        return len(got) > samples and got[-1].stamp_s - got[0].stamp_s >= rate_window_s

    reason = await _drive(driver.run, driver.health, ready, timeout_s)
    if reason is not None:
        return DeviceReport("imu", params.port, False, reason=reason)
    return DeviceReport("imu", params.port, True, _imu_lines(driver, got, samples))


# -- FPGA ----------------------------------------------------------------------------------


def _flags(flags: int, kind: type[fpga_link.StatusFlags | fpga_link.FaultFlags]) -> str:
    names = [f.name for f in kind if f.name and flags & f]
    return " ".join(names) if names else "none set"


def _fpga_lines(driver: FpgaDriver) -> tuple[str, ...]:
    info, reading = driver.info, driver.latest
    assert info is not None and reading is not None  # ready() waited for both
    battery = "unknown" if math.isnan(reading.battery_v) else f"{reading.battery_v:.2f} V"
    timing = driver.link_timing
    rtt = "n/a" if math.isnan(timing.rtt_s) else f"{timing.rtt_s * 1e3:.2f} ms"
    return (
        f"firmware {info.firmware_major}.{info.firmware_minor}, protocol version "
        f"{info.protocol_version}, {info.joint_count} joints",
        f"faults {_flags(reading.faults, fpga_link.FaultFlags)}, status "
        f"{_flags(reading.status, fpga_link.StatusFlags)}, battery {battery}",
        f"link round trip {rtt} ({timing.samples} exchanges)",
    )


async def probe_fpga(
    params: FpgaParams, timeout_s: float, backend: Any | None = None
) -> DeviceReport:
    """Connect as the service does (Ping/Info, gains, hold posture) and read a joint state."""
    where = f"USB {params.vendor_id:04x}:{params.product_id:04x}"
    driver = FpgaDriver(params, backend=backend)

    def ready() -> bool:
        return driver.connected and driver.info is not None and driver.latest is not None

    reason = await _drive(driver.run, driver.health, ready, timeout_s)
    if reason is not None:
        return DeviceReport("fpga", where, False, reason=reason)
    return DeviceReport("fpga", where, True, _fpga_lines(driver))


# -- all of them ---------------------------------------------------------------------------


async def probe_devices(
    devices: DevicesConfig, timeout_s: float, usb_backend: Any | None = None
) -> list[DeviceReport]:
    """Probe the LiDAR, the IMU and the FPGA concurrently; reports in that order."""
    reports = await asyncio.gather(
        probe_lidar(devices.lidar, timeout_s),
        probe_imu(devices.imu, timeout_s),
        probe_fpga(devices.fpga, timeout_s, usb_backend),
    )
    return list(reports)


def format_report(report: DeviceReport) -> str:
    """A device's lines under its name, or the one line of a failed device."""
    if not report.ok:
        return f"{report.device} {report.where}: {report.reason}\n"
    lines = [f"{report.device:5}  {report.where}", *(f"       {line}" for line in report.lines)]
    return "\n".join(lines) + "\n"
