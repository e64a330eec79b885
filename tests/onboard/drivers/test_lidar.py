"""RplidarDriver against the emulated RPLIDAR (A3, or the older A1 profile) on a paced pty,
on the simulated-time event loop."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import serial

from onboard.drivers.health import DeviceState
from onboard.drivers.lidar import (
    LidarParams,
    RplidarDriver,
    _unwrap,
    probe_lidar,
    revolution_end_s,
    revolution_to_scan,
)
from onboard.errors import DeviceError
from onboard.uplink.port import _lidar_scan_status
from protocol import rplidar
from simbackend import simloop
from simbackend.devices.lidar import LidarEmulator, LidarEmuParams
from tests.simbackend.test_devices_support import FakeLidarCaster, FloatArray, Stepper

Body = Callable[[RplidarDriver, LidarEmulator], Coroutine[Any, Any, None]]
C = rplidar.Command


def ramp(ccw: FloatArray, time_s: float) -> FloatArray:
    """1 m at 0° rising to 2 m just before 360° counter-clockwise."""
    del time_s
    return 1.0 + ccw / (2.0 * math.pi)


def _run(
    tmp_path: Path,
    body: Body,
    emu_params: LidarEmuParams | None = None,
    **params: Any,
) -> tuple[RplidarDriver, LidarEmulator]:
    emu = LidarEmulator(
        FakeLidarCaster(ramp),
        emu_params or LidarEmuParams(range_noise_std_m=0.0),
        rng=np.random.default_rng(4),
        link_dir=tmp_path,
    )
    params.setdefault("reset_settle_s", 0.3)  # the emulator reboots for 0.2 s
    params.setdefault("baudrate", emu.profile.baud)
    driver = RplidarDriver(LidarParams(port=emu.port, backoff_initial_s=0.05, **params))

    async def main() -> None:
        task = asyncio.create_task(driver.run())
        try:
            await body(driver, emu)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            await asyncio.sleep(0.05)  # let the device read the driver's last requests

    try:
        simloop.run(main(), source=Stepper(emu))
    finally:
        emu.close()
    return driver, emu


def _errors(scan: Any) -> FloatArray:
    """|range - scene| of the beams with a return, away from the ramp's step at 0°."""
    valid = np.isfinite(scan.ranges_m) & (np.abs(scan.angles_rad) > 0.01)
    expected = ramp(np.mod(scan.angles_rad[valid], 2.0 * math.pi), 0.0)
    return np.asarray(np.abs(scan.ranges_m[valid] - expected))


async def _error_seen(driver: RplidarDriver, within_s: float) -> str | None:
    """The last error once the driver reports DEVICE_ERROR (it retries after a backoff)."""
    loop = asyncio.get_running_loop()
    end = loop.time() + within_s
    while loop.time() < end:
        h = driver.health()
        if h.state is DeviceState.DEVICE_ERROR:
            return h.last_error
        await asyncio.sleep(0.01)
    return None


def _commands(emu: LidarEmulator) -> list[int]:
    return [r.command for r in emu.requests]


def test_typical_mode_through_the_paced_link_gives_1600_beams_at_10_hz(tmp_path: Path) -> None:
    """The A3 at 256000 baud: SDK start-up, Sensitivity (ultra capsules, 63 µs), ~1587 beams
    a revolution (15.87 kHz / 10 Hz) that match the scene."""

    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        await driver.scans.get(timeout_s=4.0)
        scans = [await driver.scans.get(timeout_s=1.0) for _ in range(10)]
        assert emu.params.paced and emu.profile.baud == 256000
        counts = [s.beam_count for s in scans]
        assert all(1560 <= c <= 1615 for c in counts), counts
        assert np.mean(counts) == pytest.approx(1e6 / 63 / 10, rel=0.01)
        for scan in scans:
            assert np.isfinite(scan.ranges_m).mean() > 0.99
            assert np.median(_errors(scan)) < 0.002
            assert scan.range_max_m == 25.0
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.rate_hz == pytest.approx(10.0, rel=0.05)
        assert h.counters["scan_mode_id"] == 3
        assert h.counters["sample_rate_hz"] == 15873
        assert 1560 <= h.counters["beams_per_revolution"] <= 1615
        assert h.counters["bad_capsules"] == 0
        assert emu.overflow_bytes == 0
        assert driver.scan_mode is not None and driver.scan_mode.name == "Sensitivity"
        status = _lidar_scan_status(driver)  # what the uplink's status message carries
        assert status is not None and status.mode == "Sensitivity"
        assert status.sample_rate_hz == 15873.0 and status.beams_per_revolution == counts[-1]

    _, emu = _run(tmp_path, body)
    commands = _commands(emu)
    # STOP, RESET (reboot), then as the SDK: health, info, the adapter's motor support, the
    # mode table (count, typical, four entries for each of five modes, reference PWM)
    assert commands[:5] == [C.STOP, C.RESET, C.GET_HEALTH, C.GET_INFO, C.GET_ACC_BOARD_FLAG]
    assert commands[5 : 5 + 23] == [C.GET_LIDAR_CONF] * 23
    assert emu.requests[28] == rplidar.Request(C.SET_MOTOR_PWM, (660).to_bytes(2, "little"))
    assert emu.requests[29] == rplidar.Request(C.EXPRESS_SCAN, bytes((3, 0, 0, 0, 0)))
    # cancelled: STOP and the motor off
    assert commands[-2:] == [C.STOP, C.SET_MOTOR_PWM]
    assert emu.motor_pwm == 0 and not emu.scanning


def test_standard_mode_gets_what_the_line_carries_and_health_says_so(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        await driver.scans.get(timeout_s=4.0)
        scans = [await driver.scans.get(timeout_s=1.0) for _ in range(5)]
        assert all(390 <= s.beam_count <= 410 for s in scans)
        h = driver.health()
        assert h.counters["scan_mode_id"] == 0
        assert h.counters["sample_rate_hz"] == 4000
        assert 390 <= h.counters["beams_per_revolution"] <= 410
        assert h.rate_hz == pytest.approx(10.0, rel=0.05)
        for scan in scans:
            assert np.max(_errors(scan)) < 1e-3

    _, emu = _run(tmp_path, body, scan_mode="standard")
    assert C.SCAN in _commands(emu) and C.EXPRESS_SCAN not in _commands(emu)


def test_a_mode_the_device_does_not_offer_is_a_device_error(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        error = await _error_seen(driver, 3.0)
        assert error is not None
        assert "'Turbo'" in error
        assert "Standard, Express, Boost, Sensitivity, Stability" in error
        assert driver.scans.latest is None

    _run(tmp_path, body, scan_mode="Turbo")


def test_the_older_unit_scans_legacy_express_with_a_dtr_motor(tmp_path: Path) -> None:
    """Firmware 1.20: no GET_LIDAR_CONF, no GET_ACC_BOARD_FLAG (an A1 is not asked), the
    legacy modes from GET_SAMPLERATE; the typical one is Express (0x82 capsules)."""

    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        await driver.scans.get(timeout_s=4.0)
        scans = [await driver.scans.get(timeout_s=1.0) for _ in range(5)]
        assert all(390 <= s.beam_count <= 410 for s in scans)
        for scan in scans:
            assert np.max(_errors(scan)) < 1e-3
        probe = driver.probe
        assert probe is not None and probe.motor_control == "dtr"
        assert [m.name for m in probe.modes] == ["Standard", "Express"]
        assert driver.health().counters["sample_rate_hz"] == 4000

    _, emu = _run(
        tmp_path, body, LidarEmuParams(profile="A1", range_noise_std_m=0.0), baudrate=115200
    )
    commands = _commands(emu)
    assert C.GET_LIDAR_CONF not in commands and C.GET_ACC_BOARD_FLAG not in commands
    assert C.SET_MOTOR_PWM not in commands
    assert rplidar.Request(C.EXPRESS_SCAN, bytes(5)) in emu.requests


def test_stall_is_detected_and_recovered(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        await driver.scans.get(timeout_s=4.0)
        emu.faults.stall()
        await asyncio.sleep(0.7)
        h = driver.health()
        assert h.state in (DeviceState.STALLED, DeviceState.STARTING)
        assert h.counters["stalls"] >= 1
        emu.faults.resume()
        driver.scans.drain()
        await driver.scans.get(timeout_s=5.0)
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.restarts >= 1

    _, emu = _run(tmp_path, body)
    assert _commands(emu).count(C.RESET) >= 2


def test_corrupted_capsules_are_dropped_and_the_rest_is_right(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        await driver.scans.get(timeout_s=4.0)
        emu.faults.corrupt_bytes(probability=0.0005)
        scans = [await driver.scans.get(timeout_s=1.0) for _ in range(5)]
        emu.faults.clear()
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.counters["bad_capsules"] > 0
        for scan in scans:
            assert np.median(_errors(scan)) < 0.002

    _run(tmp_path, body)


def test_unplug_and_replug(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        await driver.scans.get(timeout_s=4.0)
        emu.faults.unplug()
        await asyncio.sleep(0.5)
        h = driver.health()
        assert h.state is DeviceState.UNPLUGGED
        emu.faults.replug()
        driver.scans.drain()
        await driver.scans.get(timeout_s=6.0)
        assert driver.health().state is DeviceState.RUNNING

    _run(tmp_path, body)


def test_health_error_is_a_device_error(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, emu: LidarEmulator) -> None:
        emu.set_health(rplidar.HealthStatus.ERROR, 0x8001)
        error = await _error_seen(driver, 3.0)
        assert "health error" in (error or "")
        assert driver.scans.latest is None
        emu.set_health(rplidar.HealthStatus.GOOD)
        await driver.scans.get(timeout_s=6.0)

    _run(tmp_path, body)


def test_probe_reports_the_device_and_its_modes(tmp_path: Path) -> None:
    emu = LidarEmulator(
        FakeLidarCaster(ramp), rng=np.random.default_rng(0), link_dir=tmp_path, name="lidar"
    )

    async def main() -> list[str]:
        probe = await probe_lidar(LidarParams(port=emu.port, reset_settle_s=0.3))
        assert probe.typical_mode == 3 and probe.motor_control == "pwm"
        assert probe.pwm_ref == 660
        assert [(m.mode_id, m.name, m.us_per_sample, m.answer_type) for m in probe.modes] == [
            (0, "Standard", 250.0, 0x81),
            (1, "Express", 126.0, 0x82),
            (2, "Boost", 63.0, 0x84),
            (3, "Sensitivity", 63.0, 0x84),
            (4, "Stability", 100.0, 0x84),
        ]
        with pytest.raises(DeviceError, match=r"^LiDAR at .*missing"):
            await probe_lidar(LidarParams(port=str(tmp_path / "missing"), open_timeout_s=0.2))
        return probe.describe()

    try:
        lines = simloop.run(main(), source=Stepper(emu))
    finally:
        emu.close()
    assert lines[0].startswith("RPLIDAR A3M1 (model 0x31), firmware 1.29, hardware 6")
    assert lines[1] == "health GOOD (error code 0x0000), motor by pwm"
    assert "mode 3 Sensitivity (typical): 63 us/sample (15.9 kHz), 25 m, answer 0x84" in lines


def test_revolution_to_scan_spreads_times_by_angle() -> None:
    cw = np.array([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
    rev = rplidar.Revolution(cw, np.array([1.0, np.nan, 0.0, 2.0]), np.zeros(4, np.uint8))
    scan = revolution_to_scan(rev, 10.0, 0.1, LidarParams(mount_yaw_rad=0.0))
    assert scan.point_times_s is not None
    assert scan.point_times_s == pytest.approx([9.9, 9.925, 9.95, 9.975])
    assert scan.angles_rad == pytest.approx([0.0, -math.pi / 2, -math.pi, math.pi / 2])
    assert np.isnan(scan.ranges_m[1]) and np.isnan(scan.ranges_m[2])
    assert scan.stamp_s == pytest.approx(9.975)
    # beyond the mode's max distance: no return
    short = revolution_to_scan(rev, 10.0, 0.1, LidarParams(), range_max_m=1.5)
    assert np.isnan(short.ranges_m[3]) and short.range_max_m == 1.5


def test_a_last_beam_wrapped_past_a_full_turn_ends_the_revolution() -> None:
    """1615 beams: the last one's angle reads 0.00 deg again; it is the newest, not the oldest."""
    step = 2.0 * math.pi / 1615
    cw = np.mod(np.arange(1616) * step + 0.001, 2.0 * math.pi)[1:]
    cw[-1] = 0.0
    rev = rplidar.Revolution(cw, np.ones(cw.size), np.full(cw.size, 40, np.uint8))
    scan = revolution_to_scan(rev, 10.0, 0.1, LidarParams(mount_yaw_rad=0.0))
    assert scan.point_times_s is not None
    assert np.all(np.diff(scan.point_times_s) >= 0.0)
    assert scan.stamp_s == pytest.approx(10.0, abs=1e-3)


def test_drivers_satisfy_the_service_interfaces() -> None:
    from onboard.drivers import (
        FpgaDriver,
        ImuDevice,
        JointBus,
        LidarDevice,
        WitImuDriver,
    )

    assert isinstance(RplidarDriver(), LidarDevice)
    assert isinstance(WitImuDriver(), ImuDevice)
    assert isinstance(FpgaDriver(), JointBus)
    assert not isinstance(WitImuDriver(), JointBus)


def test_unwrap_shortcut_is_numpys_unwrap() -> None:
    """Revolutions with nothing to unwrap skip np.unwrap; every case gives its result."""
    rng = np.random.default_rng(8)
    cases = [np.zeros(0), np.array([1.0]), np.linspace(0.0, 6.2, 1600)]
    for _ in range(200):
        cw = np.sort(rng.uniform(0.0, 2 * math.pi, int(rng.integers(2, 1700))))
        cases.append(np.mod(cw + rng.uniform(0.0, 2 * math.pi), 2 * math.pi))  # wraps once
        cases.append(cw)
    cases.append(np.array([0.1, math.nan, 0.3]))
    cases.append(rng.uniform(0.0, 7.0, 50))  # out of order: many steps beyond pi
    for cw in cases:
        np.testing.assert_array_equal(_unwrap(cw), np.unwrap(cw))


@pytest.mark.parametrize("mode_id", [None, 1, 3])
def test_beam_times_match_when_the_device_measured_them(mode_id: int | None) -> None:
    """A scene whose range is 2 m + the time it is seen: every revolution's beam times, from
    the decoder's trailing samples, the mode's sample period and the line, are those of the
    physics steps that cast them (within a step), in standard, express and ultra modes."""
    world = FakeLidarCaster(lambda ccw, t: np.full(ccw.shape, 2.0 + t))
    emu = LidarEmulator(world, LidarEmuParams(range_noise_std_m=0.0), rng=np.random.default_rng(4))
    host = serial.Serial(emu.port, 256000, timeout=0)
    decoder = rplidar.ResponseDecoder()
    host.write(
        rplidar.encode_request(C.SCAN) if mode_id is None else rplidar.encode_express_scan(mode_id)
    )
    offsets = []
    try:
        for k in range(1, 400):
            now = k / 240
            world.time_s = now
            emu.on_step(now)
            for event in decoder.feed(host.read(65536)):
                if isinstance(event, rplidar.Revolution):
                    end_s = revolution_end_s(event, now, emu.mode, 256000)
                    scan = revolution_to_scan(event, end_s, 0.1, LidarParams())
                    assert scan.point_times_s is not None
                    offsets.append(float(np.median(scan.point_times_s - (scan.ranges_m - 2.0))))
    finally:
        host.close()
        emu.close()
    assert len(offsets) >= 12
    # (the emulator casts a step's beams at the step's end: up to a step after they were due)
    assert all(-1.5 / 240 < off < 0.5 / 240 for off in offsets[1:]), offsets
