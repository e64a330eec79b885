"""WitImuDriver against a pty that speaks WIT frames, on the simulated-time event loop."""

from __future__ import annotations

import asyncio
import itertools
import math
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

import pytest

from onboard.drivers.health import DeviceState
from onboard.drivers.imu import ImuParams, ImuProbe, ImuProbeError, WitImuDriver
from protocol import imu as wit
from simbackend import simloop
from tests.onboard.drivers.ptydev import PtyDevice

PERIOD_S = 1.0 / 200.0


def _cycle(k: int) -> bytes:
    roll = 0.1 * math.sin(0.01 * k)
    return (
        wit.encode(wit.Acceleration(0.1, -0.2, 9.8, 25.0))
        + wit.encode(wit.AngularRate(0.01, 0.02, -0.3, 25.0))
        + wit.encode(wit.Angles(roll, -0.05, 1.0, 0x2E0C))
    )


CONFIGURED = wit.RegisterValues(
    (
        int(wit.Content.ACC | wit.Content.GYRO | wit.Content.ANGLE),
        wit.RATE_CODES[200.0],
        wit.BAUD_CODES[115200],
        0,
    )
)


class Emitter:
    """Writes one WIT cycle every 5 ms of loop time while ``on``; ``extra`` is sent after each.

    A sensor already at the driver's settings (115200 baud, 200 Hz, 0x51-0x53) on an unpaced
    pty: it answers a register read of RSW with ``CONFIGURED``; ``commands`` are all it got.
    """

    def __init__(self, dev: PtyDevice) -> None:
        self.dev = dev
        self.on = True
        self.extra = b""
        self.garbage_only = False
        self.sent = 0
        self.commands: list[wit.Command] = []
        self._decoder = wit.CommandDecoder()

    def _answer(self) -> bytes:
        out = b""
        for command in self._decoder.feed(self.dev.read()):
            self.commands.append(command)
            if command == wit.Command(wit.REG_READADDR, wit.REG_RSW):
                out += wit.encode(CONFIGURED)
        return out

    async def run(self) -> None:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        k = 0
        while True:
            k += 1
            await asyncio.sleep(t0 + k * PERIOD_S - loop.time())
            if not self.on:
                continue
            answer = self._answer()
            if answer:
                self.dev.write(answer)
            if self.garbage_only:
                self.dev.write(bytes(range(0x60, 0x80)))
                continue
            self.dev.write(_cycle(k) + self.extra)
            self.sent += 1


def _run(
    tmp_path: Path,
    body: Callable[[WitImuDriver, Emitter, PtyDevice], Coroutine[Any, Any, None]],
    **params: Any,
) -> None:
    dev = PtyDevice(tmp_path / "imu")
    driver = WitImuDriver(ImuParams(port=dev.port, backoff_initial_s=0.05, **params))
    emitter = Emitter(dev)

    async def main() -> None:
        tasks = [asyncio.create_task(driver.run()), asyncio.create_task(emitter.run())]
        try:
            await body(driver, emitter, dev)
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    try:
        simloop.run(main())
    finally:
        dev.close()


def test_samples_carry_angles_rate_and_acceleration(tmp_path: Path) -> None:
    async def body(driver: WitImuDriver, emitter: Emitter, dev: PtyDevice) -> None:
        await asyncio.sleep(1.0)
        samples = driver.samples.drain()
        assert len(samples) >= 60  # queue capacity 64 keeps the newest
        s = samples[-1]
        assert s.pitch_rad == pytest.approx(-0.05, abs=1e-3)
        assert s.yaw_rad == pytest.approx(1.0, abs=1e-3)
        assert s.rate_radps[2] == pytest.approx(-0.3, abs=1e-3)
        assert s.accel_mps2[2] == pytest.approx(9.8, abs=0.01)
        stamps = [x.stamp_s for x in samples]
        assert all(b > a for a, b in itertools.pairwise(stamps))
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.rate_hz == pytest.approx(200.0, rel=0.05)
        assert h.counters["samples"] >= 195
        assert h.counters["bad_checksums"] == 0
        assert driver.samples.overwritten > 0

    _run(tmp_path, body)


def test_staleness_is_detected_and_clears(tmp_path: Path) -> None:
    async def body(driver: WitImuDriver, emitter: Emitter, dev: PtyDevice) -> None:
        await asyncio.sleep(0.2)
        assert driver.health().state is DeviceState.RUNNING
        emitter.on = False
        await asyncio.sleep(0.05)
        assert driver.health().state is DeviceState.RUNNING  # not yet 0.1 s
        await asyncio.sleep(0.1)
        h = driver.health()
        assert h.state is DeviceState.STALLED
        assert "no data" in (h.last_error or "")
        emitter.on = True
        await asyncio.sleep(0.05)
        assert driver.health().state is DeviceState.RUNNING
        assert driver.health().restarts == 0  # recovered without reopening

    _run(tmp_path, body, reopen_after_s=1.0)


def test_long_silence_reopens_the_port(tmp_path: Path) -> None:
    async def body(driver: WitImuDriver, emitter: Emitter, dev: PtyDevice) -> None:
        await asyncio.sleep(0.2)
        emitter.on = False
        await asyncio.sleep(0.6)
        assert driver.health().restarts >= 1
        emitter.on = True
        await asyncio.sleep(0.3)
        assert driver.health().state is DeviceState.RUNNING

    _run(tmp_path, body, reopen_after_s=0.3)


def test_garbage_is_counted_and_samples_survive(tmp_path: Path) -> None:
    async def body(driver: WitImuDriver, emitter: Emitter, dev: PtyDevice) -> None:
        emitter.extra = b"\x55\x53\x00\x01garbage\x55"
        await asyncio.sleep(0.5)
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.counters["dropped_bytes"] > 0
        assert h.counters["bad_checksums"] > 0
        assert "garbage" in (h.last_error or "")
        # Every cycle still yields its sample despite the garbage after it.
        assert h.counters["samples"] >= emitter.sent - 1

    _run(tmp_path, body)


def test_garbage_only_is_a_device_error(tmp_path: Path) -> None:
    async def body(driver: WitImuDriver, emitter: Emitter, dev: PtyDevice) -> None:
        await asyncio.sleep(0.1)
        emitter.garbage_only = True
        await asyncio.sleep(0.3)
        h = driver.health()
        assert h.state is DeviceState.DEVICE_ERROR
        assert "no valid sample" in (h.last_error or "")
        emitter.garbage_only = False
        await asyncio.sleep(0.05)
        assert driver.health().state is DeviceState.RUNNING

    _run(tmp_path, body)


def test_unplug_and_replug(tmp_path: Path) -> None:
    async def body(driver: WitImuDriver, emitter: Emitter, dev: PtyDevice) -> None:
        await asyncio.sleep(0.2)
        assert driver.health().state is DeviceState.RUNNING
        dev.unplug()
        await asyncio.sleep(0.5)
        h = driver.health()
        assert h.state is DeviceState.UNPLUGGED
        assert h.restarts >= 1
        before = h.counters["samples"]
        dev.replug()
        await asyncio.sleep(1.0)  # backoff grew to at most 0.05 * 2**4 s meanwhile
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.counters["samples"] > before + 50

    _run(tmp_path, body)


def test_cancellation_stops_and_closes(tmp_path: Path) -> None:
    dev = PtyDevice(tmp_path / "imu")
    driver = WitImuDriver(ImuParams(port=dev.port))

    async def main() -> None:
        emitter = Emitter(dev)
        etask = asyncio.create_task(emitter.run())
        task = asyncio.create_task(driver.run())
        await asyncio.sleep(0.2)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        etask.cancel()
        await asyncio.gather(etask, return_exceptions=True)

    try:
        simloop.run(main())
    finally:
        dev.close()
    assert driver.health().state is DeviceState.STOPPED
    assert driver.health().counters["samples"] > 0


def test_a_sensor_already_configured_gets_no_writes(tmp_path: Path) -> None:
    async def body(driver: WitImuDriver, emitter: Emitter, dev: PtyDevice) -> None:
        await asyncio.sleep(0.5)
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        # one register read (RSW, RRATE, BAUD), answered: nothing written
        assert emitter.commands == [wit.Command(wit.REG_READADDR, wit.REG_RSW)]
        assert h.counters["config_writes"] == 0
        assert h.counters["baudrate"] == 115200
        assert h.counters["firmware_version"] == 0x2E0C
        s = driver.settings
        assert s is not None and s.rate_hz == 200.0
        assert s.content_names == ("acc", "gyro", "angle")

    _run(tmp_path, body)


def _run_silent(tmp_path: Path, garbage: bool, **params: Any) -> WitImuDriver:
    """The driver against a port that is silent or sends only garbage, for 3 s."""
    dev = PtyDevice(tmp_path / "imu")
    driver = WitImuDriver(ImuParams(port=dev.port, **params))

    async def noise() -> None:
        while True:
            await asyncio.sleep(0.01)
            dev.write(bytes(range(0x60, 0x80)))

    async def main() -> None:
        tasks = [asyncio.create_task(driver.run())]
        if garbage:
            tasks.append(asyncio.create_task(noise()))
        await asyncio.sleep(3.0)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        dev.read()

    try:
        simloop.run(main())
    finally:
        dev.close()
    return driver


def test_silence_at_every_baud_is_stalled_with_a_reason(tmp_path: Path) -> None:
    bauds = (9600, 4800)
    driver = _run_silent(tmp_path, garbage=False, probe_bauds=bauds)
    # the state is STOPPED after cancellation; the reason stays
    assert "no data at any baud rate (115200, 9600, 4800)" in (driver.health().last_error or "")
    assert driver.health().restarts >= 1  # retried with backoff (1.5 s a search)
    assert driver.health().counters["config_writes"] == 0


def test_garbage_at_every_baud_is_a_device_error(tmp_path: Path) -> None:
    states: list[DeviceState] = []
    dev = PtyDevice(tmp_path / "imu")
    driver = WitImuDriver(ImuParams(port=dev.port, probe_bauds=(9600,)))

    async def main() -> None:
        task = asyncio.create_task(driver.run())
        for _ in range(30):
            dev.write(bytes(range(0x60, 0x80)) * 4)
            await asyncio.sleep(0.1)
            states.append(driver.health().state)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    try:
        simloop.run(main())
    finally:
        dev.close()
    assert DeviceState.DEVICE_ERROR in states and DeviceState.RUNNING not in states
    assert "no valid WIT frame at any baud rate" in (driver.health().last_error or "")


def test_probe_reports_the_sensor_without_writing(tmp_path: Path) -> None:
    dev = PtyDevice(tmp_path / "imu")
    emitter = Emitter(dev)

    async def main() -> ImuProbe:
        task = asyncio.create_task(emitter.run())
        try:
            return await WitImuDriver(ImuParams(port=dev.port)).probe(samples=4)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    try:
        result = simloop.run(main())
    finally:
        dev.close()
    assert result.settings.baudrate == 115200 and result.settings.rate_hz == 200.0
    assert result.settings.version == 0x2E0C
    assert len(result.samples) == 4
    assert all(c.register == wit.REG_READADDR for c in emitter.commands)


def test_probe_of_a_missing_port_is_a_one_line_error(tmp_path: Path) -> None:
    driver = WitImuDriver(ImuParams(port=str(tmp_path / "nothing")))
    with pytest.raises(ImuProbeError) as info:
        simloop.run(driver.probe())
    assert "\n" not in str(info.value) and "nothing" in str(info.value)


def test_config_rejects_rates_and_bauds_wit_does_not_have() -> None:
    with pytest.raises(ValueError, match="not a WIT output rate"):
        ImuParams(rate_hz=150.0)
    with pytest.raises(ValueError, match="not a WIT baud rate"):
        ImuParams(baudrate=14400)
    with pytest.raises(ValueError, match="must hold 'angle'"):
        ImuParams(content=("acc", "gyro"))
    with pytest.raises(ValueError, match="needs 6600 B/s, more than 57600 baud carries"):
        ImuParams(baudrate=57600)  # 200 Hz of 33-byte cycles
