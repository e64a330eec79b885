"""WitImuDriver brings the emulated WIT sensor to its configured settings (simulated time)."""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Coroutine
from typing import Any

import numpy as np
import pytest

from onboard.drivers.health import DeviceState
from onboard.drivers.imu import ImuParams, WitImuDriver
from protocol import imu as wit
from simbackend import simloop
from simbackend.devices.imu import ImuEmulator, ImuEmuParams
from tests.simbackend.test_devices_support import FakeImuWorld, Stepper

SIX_AXIS = wit.Content.ACC | wit.Content.GYRO | wit.Content.ANGLE


def _run(
    emu_params: ImuEmuParams | None,
    body: Callable[[WitImuDriver, ImuEmulator], Coroutine[Any, Any, None]],
    **params: Any,
) -> None:
    emu = ImuEmulator(FakeImuWorld(), emu_params, rng=np.random.default_rng(11))
    driver = WitImuDriver(ImuParams(port=emu.port, **params))

    async def main() -> None:
        task = asyncio.create_task(driver.run())
        try:
            await body(driver, emu)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    try:
        simloop.run(main(), source=Stepper(emu))
    finally:
        emu.close()


async def _samples_in(driver: WitImuDriver, duration_s: float) -> int:
    before = driver.health().counters["samples"]
    await asyncio.sleep(duration_s)
    return driver.health().counters["samples"] - before


def test_a_factory_fresh_sensor_is_brought_to_200_hz_with_no_manual_step() -> None:
    async def body(driver: WitImuDriver, emu: ImuEmulator) -> None:
        assert (emu.baud, emu.rate_code, emu.content) == (9600, 0x06, wit.FACTORY_CONTENT)
        await asyncio.sleep(2.0)
        h = driver.health()
        assert h.state is DeviceState.RUNNING, h
        assert (emu.baud, wit.rate_hz_of(emu.rate_code), emu.content) == (115200, 200.0, SIX_AXIS)
        assert emu.saved == (115200, 200.0, SIX_AXIS)  # kept across a power cycle
        assert emu.refused_writes == 0 and emu.saves == 1
        assert await _samples_in(driver, 2.0) >= 2 * 195
        s = driver.settings
        assert s is not None and (s.baudrate, s.rate_hz) == (115200, 200.0)
        assert s.content_names == ("acc", "gyro", "angle")
        assert h.counters["firmware_version"] == emu.params.firmware_version
        assert emu.cycles_skipped == 0 or emu.samples_sent > 0

    _run(None, body)


def test_a_sensor_already_configured_gets_no_writes() -> None:
    async def body(driver: WitImuDriver, emu: ImuEmulator) -> None:
        await asyncio.sleep(1.0)
        assert driver.health().state is DeviceState.RUNNING
        assert await _samples_in(driver, 1.0) >= 195
        assert emu.register_writes == 0 and emu.refused_writes == 0 and emu.saves == 0
        assert emu.register_reads == 1
        assert driver.health().counters["config_writes"] == 0

    _run(ImuEmuParams.configured(), body)


def test_saved_settings_survive_a_power_cycle_and_need_no_new_writes() -> None:
    async def body(driver: WitImuDriver, emu: ImuEmulator) -> None:
        await asyncio.sleep(2.0)
        writes = emu.register_writes
        assert writes > 0
        emu.faults.unplug()
        await asyncio.sleep(0.5)
        assert driver.health().state is DeviceState.UNPLUGGED
        emu.faults.replug()
        await asyncio.sleep(3.0)
        assert driver.health().state is DeviceState.RUNNING
        assert emu.power_ups == 2 and emu.register_writes == writes
        assert await _samples_in(driver, 1.0) >= 195

    _run(None, body)


def test_an_overloaded_sensor_is_still_found_and_configured() -> None:
    # 200 Hz of 44-byte cycles at 9600 baud: the line carries 21 cycles a second
    async def body(driver: WitImuDriver, emu: ImuEmulator) -> None:
        await asyncio.sleep(3.0)
        assert driver.health().state is DeviceState.RUNNING
        assert emu.saved == (115200, 200.0, SIX_AXIS)
        assert await _samples_in(driver, 1.0) >= 195

    _run(ImuEmuParams(rate_hz=200.0), body)


def test_configure_false_reads_the_sensor_as_it_is() -> None:
    async def body(driver: WitImuDriver, emu: ImuEmulator) -> None:
        await asyncio.sleep(2.0)
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.counters["baudrate"] == 9600
        assert emu.register_writes == 0 and h.counters["config_writes"] == 0
        assert 9 <= await _samples_in(driver, 2.0) / 2.0 <= 11  # the factory's 10 Hz

    _run(None, body, configure=False, stale_after_s=0.5, reopen_after_s=2.0)


def test_a_sensor_that_does_not_take_the_settings_is_a_device_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A unit that stays locked (here the driver's unlock carries a wrong key, so the unit
    # ignores every write, as it does without an unlock): the read-back differs, and the
    # health says so with what the unit reports.
    async def body(driver: WitImuDriver, emu: ImuEmulator) -> None:
        for _ in range(40):
            await asyncio.sleep(0.1)
            if driver.health().state is DeviceState.DEVICE_ERROR:
                break
        h = driver.health()
        assert h.state is DeviceState.DEVICE_ERROR
        assert "reports 115200 baud, 200 Hz, content acc+gyro+angle after configuration" in (
            h.last_error or ""
        )
        assert emu.refused_writes >= 2 and emu.register_writes == 0

    wrong_key = wit.encode_write(wit.REG_KEY, 0x1234)
    monkeypatch.setattr(wit, "encode_unlock", lambda: wrong_key)
    _run(ImuEmuParams.configured(), body, rate_hz=100.0)


def test_probe_reports_a_factory_fresh_unit_as_it_is() -> None:
    emu = ImuEmulator(FakeImuWorld(), rng=np.random.default_rng(12))
    try:
        probe = WitImuDriver(ImuParams(port=emu.port)).probe(samples=3)
        result = simloop.run(probe, source=Stepper(emu))
    finally:
        emu.close()
    s = result.settings
    assert (s.baudrate, s.rate_hz, s.content_names) == (9600, 10.0, ("acc", "gyro", "angle", "mag"))
    assert s.version == emu.params.firmware_version and len(result.samples) == 3
    assert emu.register_writes == 0 and emu.refused_writes == 0
