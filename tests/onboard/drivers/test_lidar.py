"""RplidarDriver against a fake RPLIDAR on a pty, on the simulated-time event loop."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from onboard.drivers.health import DeviceState
from onboard.drivers.lidar import LidarParams, RplidarDriver, _unwrap, revolution_to_scan
from protocol import rplidar
from simbackend import simloop
from tests.onboard.drivers.fakelidar import FakeRplidar, range_of
from tests.onboard.drivers.ptydev import PtyDevice

Body = Callable[[RplidarDriver, FakeRplidar, PtyDevice], Coroutine[Any, Any, None]]


def _run(tmp_path: Path, body: Body, **params: Any) -> RplidarDriver:
    dev = PtyDevice(tmp_path / "lidar")
    fake = FakeRplidar(dev)
    params.setdefault("reset_settle_s", 0.05)
    driver = RplidarDriver(LidarParams(port=dev.port, backoff_initial_s=0.05, **params))

    async def main() -> None:
        tasks = [asyncio.create_task(fake.run()), asyncio.create_task(driver.run())]
        try:
            await body(driver, fake, dev)
        finally:
            tasks[1].cancel()
            await asyncio.gather(tasks[1], return_exceptions=True)
            await asyncio.sleep(0.02)  # let the fake read the driver's last requests
            tasks[0].cancel()
            await asyncio.gather(tasks[0], return_exceptions=True)

    try:
        simloop.run(main())
    finally:
        dev.close()
    return driver


def _expected_range(ccw_rad: np.ndarray) -> np.ndarray:
    return range_of(np.mod(-ccw_rad, 2.0 * math.pi))


def test_start_up_sequence_and_scans(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, fake: FakeRplidar, _: PtyDevice) -> None:
        scan = await driver.scans.get(timeout_s=2.0)
        C = rplidar.Command
        assert fake.requests[:6] == [
            C.STOP,
            C.RESET,
            C.GET_HEALTH,
            C.GET_INFO,
            C.SET_MOTOR_PWM,
            C.SCAN,
        ]
        assert fake.motor_pwm == 660
        assert driver.info is not None and driver.info.model == 0x31
        assert scan.beam_count == 400
        valid = np.isfinite(scan.ranges_m)
        assert np.count_nonzero(~valid) == 40  # every 10th beam had no return
        # Clockwise device angles became counter-clockwise laser angles.
        assert np.allclose(scan.ranges_m[valid], _expected_range(scan.angles_rad[valid]), atol=1e-3)
        assert np.all((scan.angles_rad >= -math.pi) & (scan.angles_rad < math.pi))
        assert scan.quality is not None and int(scan.quality[0]) == 40
        for _scan in range(5):
            scan = await driver.scans.get(timeout_s=1.0)
        t = scan.point_times_s
        assert t is not None
        assert np.all(np.diff(t) > 0)
        assert t[-1] - t[0] == pytest.approx(0.1 * 399 / 400, rel=0.05)
        assert scan.stamp_s == t[-1]
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.rate_hz == pytest.approx(10.0, rel=0.05)
        assert h.counters["bad_nodes"] == 0

    _run(tmp_path, body)


def test_stall_is_detected_and_recovered(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, fake: FakeRplidar, _: PtyDevice) -> None:
        await driver.scans.get(timeout_s=2.0)
        fake.stalled = True
        await asyncio.sleep(0.45)
        assert driver.health().state is DeviceState.RUNNING  # 0.5 s not yet over
        await asyncio.sleep(0.1)
        h = driver.health()
        assert h.state in (DeviceState.STALLED, DeviceState.STARTING)
        assert h.counters["stalls"] == 1
        assert "no revolution" in (h.last_error or "")
        fake.stalled = False
        driver.scans.drain()
        await driver.scans.get(timeout_s=2.0)
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.restarts == 1
        # The restart stopped the motor and started it again.
        assert fake.requests.count(rplidar.Command.RESET) == 2

    _run(tmp_path, body)


def test_garbage_between_nodes_is_resynchronised(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, fake: FakeRplidar, _: PtyDevice) -> None:
        await driver.scans.get(timeout_s=2.0)
        fake.garbage = b"\x00\xff\x13"
        scans = [await driver.scans.get(timeout_s=1.0) for _ in range(5)]
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.counters["bad_nodes"] > 0
        # Some nodes are lost to resynchronisation, but what arrives is still correct.
        for scan in scans:
            valid = np.isfinite(scan.ranges_m)
            err = scan.ranges_m[valid] - _expected_range(scan.angles_rad[valid])
            assert np.max(np.abs(err)) < 1e-3
            assert scan.beam_count > 300

    _run(tmp_path, body)


def test_unplug_and_replug(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, fake: FakeRplidar, dev: PtyDevice) -> None:
        await driver.scans.get(timeout_s=2.0)
        dev.unplug()
        await asyncio.sleep(0.5)
        h = driver.health()
        assert h.state is DeviceState.UNPLUGGED
        assert h.restarts >= 1
        dev.replug()
        driver.scans.drain()
        await driver.scans.get(timeout_s=3.0)
        assert driver.health().state is DeviceState.RUNNING

    _run(tmp_path, body)


def test_health_error_is_a_device_error(tmp_path: Path) -> None:
    async def body(driver: RplidarDriver, fake: FakeRplidar, _: PtyDevice) -> None:
        fake.health = rplidar.HealthStatus.ERROR
        await asyncio.sleep(0.5)
        h = driver.health()
        assert h.state is DeviceState.DEVICE_ERROR
        assert "health error" in (h.last_error or "")
        assert driver.scans.latest is None
        fake.health = rplidar.HealthStatus.GOOD
        await driver.scans.get(timeout_s=3.0)

    _run(tmp_path, body)


def test_cancellation_stops_the_motor(tmp_path: Path) -> None:
    seen: list[FakeRplidar] = []

    async def body(driver: RplidarDriver, fake: FakeRplidar, _: PtyDevice) -> None:
        seen.append(fake)
        await driver.scans.get(timeout_s=2.0)
        assert fake.motor_pwm > 0

    driver = _run(tmp_path, body)  # cancels the driver at the end
    fake = seen[0]
    assert fake.requests[-2:] == [rplidar.Command.STOP, rplidar.Command.SET_MOTOR_PWM]
    assert fake.motor_pwm == 0
    assert not fake.scanning
    assert driver.health().state is DeviceState.STOPPED


def test_revolution_to_scan_spreads_times_by_angle() -> None:
    cw = np.array([0.0, math.pi / 2, math.pi, 3 * math.pi / 2])
    rev = rplidar.Revolution(cw, np.array([1.0, np.nan, 0.0, 2.0]), np.zeros(4, np.uint8))
    scan = revolution_to_scan(rev, 10.0, 0.1, LidarParams(mount_yaw_rad=0.0))
    assert scan.point_times_s is not None
    assert scan.point_times_s == pytest.approx([9.9, 9.925, 9.95, 9.975])
    assert scan.angles_rad == pytest.approx([0.0, -math.pi / 2, -math.pi, math.pi / 2])
    assert np.isnan(scan.ranges_m[1]) and np.isnan(scan.ranges_m[2])
    assert scan.stamp_s == pytest.approx(9.975)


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
