"""A third-party WIT-motion client (the ``witmotion`` package from PyPI) configures a
factory-fresh emulated IMU over its pty, as a user would a real one.

``witmotion.IMU`` reads the port in its own thread and sleeps 0.1 s of wall time after each
command, so the emulator is stepped here in a thread too, one physics step per 1/240 s of
wall time. The test waits for states (the unit's registers), never for a duration, and
counts frames against simulated time.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np
import pytest

from protocol import imu as wit
from simbackend.devices.imu import ImuEmulator
from tests.simbackend.test_devices_support import DT_S, FakeImuWorld, Stepper

witmotion = pytest.importorskip(
    "witmotion", reason="the witmotion package (dev extra) is not installed"
)

SIX_AXIS = wit.Content.ACC | wit.Content.GYRO | wit.Content.ANGLE


class SteppedInThread:
    """The emulator stepped from a thread at the wall clock's pace (simulated time =
    wall time since start, but only as fast as the thread keeps up)."""

    def __init__(self, emu: ImuEmulator) -> None:
        self.stepper = Stepper(emu)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        t0 = time.monotonic()
        while not self._stop.is_set():
            ahead = t0 + self.stepper.next_event_time() - time.monotonic()
            if ahead > 0:
                time.sleep(min(ahead, 0.002))
                continue
            with self.lock:
                self.stepper.advance_to(self.stepper.next_event_time())

    @property
    def now_s(self) -> float:
        return self.stepper.step_count * DT_S

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)


def _until(condition: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
    end = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


@pytest.fixture
def fresh() -> Iterator[tuple[ImuEmulator, SteppedInThread]]:
    emu = ImuEmulator(FakeImuWorld(), rng=np.random.default_rng(21))
    runner = SteppedInThread(emu)
    try:
        yield emu, runner
    finally:
        runner.stop()
        emu.close()


def _close(imu: Any) -> None:
    imu.close()
    imu.ser.close()


def test_witmotion_configures_a_factory_fresh_unit(
    fresh: tuple[ImuEmulator, SteppedInThread],
) -> None:
    emu, runner = fresh
    angles: list[Any] = []
    imu = witmotion.IMU(emu.port, baudrate=9600)  # the factory's baud
    try:
        imu.subscribe(angles.append, cls=witmotion.protocol.AngleMessage)
        _until(lambda: len(angles) >= 3, "angle messages at 9600 baud")
        assert angles[-1].version == emu.params.firmware_version  # the 0x53 version word
        imu.set_update_rate(200)
        imu.set_messages_enabled(
            [
                witmotion.protocol.AccelerationMessage,
                witmotion.protocol.AngularVelocityMessage,
                witmotion.protocol.AngleMessage,
            ]
        )
        imu.set_baudrate(115200)
        _until(lambda: emu.baud == 115200, "the unit at 115200 baud")
    finally:
        _close(imu)
    assert wit.rate_hz_of(emu.rate_code) == 200.0 and emu.content == SIX_AXIS
    imu = witmotion.IMU(emu.port, baudrate=115200)
    try:
        imu.save_configuration()  # unlock + save, at the new baud
        _until(lambda: emu.saves == 1, "the save")
        assert emu.saved == (115200, 200.0, SIX_AXIS)
        angles.clear()
        imu.subscribe(angles.append, cls=witmotion.protocol.AngleMessage)
        with runner.lock:
            sent, start_s, skipped = emu.samples_sent, runner.now_s, emu.cycles_skipped
        _until(lambda: len(angles) >= 200, "200 angle messages at 115200 baud")
        with runner.lock:
            rate_hz = (emu.samples_sent - sent) / (runner.now_s - start_s)
        assert 190.0 <= rate_hz <= 210.0
        # (at 9600 baud, between the rate and the baud commands, 200 Hz did not fit)
        assert emu.refused_writes == 0 and emu.cycles_skipped == skipped
    finally:
        _close(imu)
    # the saved settings survive a power cycle
    with runner.lock:
        emu.faults.unplug()
        emu.faults.replug()
    angles.clear()
    imu = witmotion.IMU(emu.port, baudrate=115200)
    try:
        imu.subscribe(angles.append, cls=witmotion.protocol.AngleMessage)
        _until(lambda: len(angles) >= 50, "angle messages after the power cycle")
    finally:
        _close(imu)
