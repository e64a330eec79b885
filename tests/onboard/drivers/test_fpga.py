"""FpgaDriver through the real pyusb API over a simulated backend, on the simulated-time loop."""

from __future__ import annotations

import asyncio
import random
from collections.abc import Callable, Coroutine
from typing import Any

import pytest
import usb.core
import usb.util

from onboard.drivers.fpga import FpgaDriver, FpgaParams
from onboard.drivers.health import DeviceState
from protocol import fpga as link
from simbackend import simloop
from simbackend.devices.usbbackend import SimUsbBackend
from tests.onboard.drivers.fakefpga import KinematicFpga, make_backend

TARGETS = tuple(0.1 * ((-1) ** i) for i in range(16))


async def wait_until(pred: Callable[[], bool], timeout_s: float = 5.0) -> None:
    """Poll ``pred`` every 10 ms of loop time (simulated: costs no wall time)."""
    async with asyncio.timeout(timeout_s):
        for _ in iter(int, 1):
            if pred():
                return
            await asyncio.sleep(0.01)


Body = Callable[[FpgaDriver, KinematicFpga, SimUsbBackend], Coroutine[Any, Any, None]]


def _run(
    body: Body,
    fpga: KinematicFpga | None = None,
    rng: random.Random | None = None,
    backend: SimUsbBackend | None = None,
    **params: Any,
) -> FpgaDriver:
    fpga = fpga if fpga is not None else KinematicFpga()
    backend = backend if backend is not None else make_backend(fpga)
    driver = FpgaDriver(FpgaParams(backoff_initial_s=0.05, **params), backend=backend, rng=rng)

    async def main() -> None:
        task = asyncio.create_task(driver.run())
        try:
            await body(driver, fpga, backend)
        finally:
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)

    simloop.run(main())
    return driver


def test_connect_checks_info_and_holds_posture() -> None:
    start = tuple(0.02 * i for i in range(16))

    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        kinds = [type(f) for f in fpga.received]
        assert kinds[:3] == [link.Ping, link.SetGains, link.JointTargets]
        hold = fpga.host_frames(link.JointTargets)[0]
        assert isinstance(hold, link.JointTargets)
        assert hold.angles_rad == pytest.approx(start, abs=2e-4)
        assert driver.info is not None and driver.info.joint_count == 16
        assert driver.latest is not None
        assert driver.latest.battery_v == pytest.approx(7.4)
        reading = await driver.send_targets(TARGETS, 0.02)
        assert reading is not None
        assert reading.angles_rad == pytest.approx(TARGETS, abs=2e-4)
        assert driver.health().state is DeviceState.RUNNING
        assert driver.health().counters["lost_frames"] == 0

    _run(body, KinematicFpga(angles=start))


def test_crc_corrupted_replies_are_counted_and_survived() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        fpga.corrupt_replies = 2
        assert await driver.send_targets(TARGETS, 0.02) is None
        assert await driver.send_targets(TARGETS, 0.02) is None
        assert await driver.send_targets(TARGETS, 0.02) is not None
        c = driver.health().counters
        assert c["crc_errors"] == 2
        assert c["lost_frames"] == 2
        assert driver.health().state is DeviceState.RUNNING

    _run(body)


def test_watchdog_fault_after_reconnect_is_cleared_and_posture_held() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, backend: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        await driver.send_targets(TARGETS, 0.02)
        backend.unplug()
        assert await driver.send_targets(TARGETS, 0.02) is None
        await wait_until(lambda: driver.health().state is DeviceState.UNPLUGGED)
        assert await driver.send_targets(TARGETS, 0.02) is None  # away: no wait, no raise
        # Meanwhile the joints sagged and the FPGA's watchdog latched.
        sagged = tuple(a * 0.5 for a in TARGETS)
        fpga.angles = sagged
        fpga.latch(link.FaultFlags.WATCHDOG)
        n_before = len(fpga.received)
        backend.replug()
        await wait_until(lambda: driver.connected)
        after = fpga.received[n_before:]
        kinds = [type(f) for f in after]
        assert kinds[:4] == [link.Ping, link.SetGains, link.ClearFault, link.JointTargets]
        first_targets = after[3]
        assert isinstance(first_targets, link.JointTargets)
        assert first_targets.angles_rad == pytest.approx(sagged, abs=2e-4)
        h = driver.health()
        assert h.state is DeviceState.RUNNING
        assert h.restarts >= 1
        assert await driver.send_targets(TARGETS, 0.02) is not None

    _run(body)


def test_other_latched_faults_are_left_for_the_operator() -> None:
    fpga = KinematicFpga()
    fpga.latch(link.FaultFlags.OVERCURRENT)

    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        assert not fpga.host_frames(link.ClearFault)
        assert "holding until clear_fault" in (driver.health().last_error or "")
        reading = await driver.send_targets(TARGETS, 0.02)
        assert reading is not None and reading.status & link.StatusFlags.COMMAND_REJECTED
        reading = await driver.clear_fault()
        assert reading is not None and reading.faults == 0
        reading = await driver.send_targets(TARGETS, 0.02)
        assert reading is not None and reading.angles_rad == pytest.approx(TARGETS, abs=2e-4)

    _run(body, fpga)


def test_fault_latched_while_running_is_reported() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        fpga.latch(link.FaultFlags.OVERCURRENT)
        reading = await driver.send_targets(TARGETS, 0.02)
        assert reading is not None
        assert reading.faults == link.FaultFlags.OVERCURRENT
        assert reading.status & link.StatusFlags.COMMAND_REJECTED
        h = driver.health()
        assert h.counters["faults_reported"] == 1
        assert h.counters["rejected_commands"] == 1
        assert "OVERCURRENT" in (h.last_error or "")

    _run(body)


def test_joint_count_mismatch_is_refused() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.health().state is DeviceState.DEVICE_ERROR)
        await asyncio.sleep(0.5)
        h = driver.health()
        assert h.state is DeviceState.DEVICE_ERROR
        assert "12 joints" in (h.last_error or "")
        assert not fpga.host_frames(link.JointTargets)
        assert not driver.connected
        assert await driver.send_targets(TARGETS, 0.02) is None

    _run(body, KinematicFpga(joint_count=12))


def test_estop_overtakes_queued_targets() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        n0 = len(fpga.received)
        first = asyncio.create_task(driver.send_targets(TARGETS, 0.02))
        await asyncio.sleep(0)  # the first exchange is now in flight
        queued = asyncio.create_task(driver.send_targets(tuple(-a for a in TARGETS), 0.02))
        stop = asyncio.create_task(driver.estop())
        await asyncio.sleep(0)
        r_first, r_queued, r_stop = await asyncio.gather(first, queued, stop)
        sent = [type(f) for f in fpga.received[n0:]]
        assert sent == [link.JointTargets, link.EStop]
        assert r_queued is None
        assert r_stop is not None and r_stop.status & link.StatusFlags.ESTOP
        assert r_first is not None

    _run(body)


def test_estop_while_unplugged_is_sent_on_reconnect() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, backend: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        backend.unplug()
        await driver.send_targets(TARGETS, 0.02)
        await wait_until(lambda: not driver.connected)
        assert await driver.estop() is None
        n0 = len(fpga.received)
        backend.replug()
        await wait_until(lambda: driver.connected)
        kinds = [type(f) for f in fpga.received[n0:]]
        assert kinds == [link.Ping, link.SetGains, link.EStop]
        assert driver.latest is not None and driver.latest.status & link.StatusFlags.ESTOP

    _run(body)


def test_silent_device_stalls_then_recovers() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        fpga.silent = True
        for _attempt in range(3):
            assert await driver.send_targets(TARGETS, 0.02) is None
        await wait_until(lambda: driver.health().state is DeviceState.STALLED)
        assert driver.health().counters["lost_frames"] >= 3
        fpga.silent = False
        await wait_until(lambda: driver.health().state is DeviceState.RUNNING)
        assert await driver.send_targets(TARGETS, 0.02) is not None

    _run(body, max_missed_replies=3)


@pytest.mark.parametrize("action", ["hold", "estop"])
def test_cancellation_leaves_the_joints_safe(action: str) -> None:
    fpga = KinematicFpga()

    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        await driver.send_targets(TARGETS, 0.02)

    driver = _run(body, fpga, stop_action=action)
    last = fpga.received[-1]
    if action == "hold":
        assert isinstance(last, link.JointTargets)
        assert last.interpolation_s == 0.0
        assert last.angles_rad == pytest.approx(TARGETS, abs=2e-4)
    else:
        assert isinstance(last, link.EStop)
    assert driver.health().state is DeviceState.STOPPED


def test_bad_arguments_raise_clear_errors() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        with pytest.raises(ValueError, match="angles given"):
            await driver.send_targets((0.0,) * 3, 0.02)
        with pytest.raises(ValueError, match="finite"):
            await driver.send_targets((float("nan"),) * 16, 0.02)
        with pytest.raises(ValueError, match="kp"):
            await driver.set_gains(-1.0, 0.1, 10.0)
        info = await driver.ping()
        assert info is not None and info.firmware_major == 1

    _run(body)


def _first_sequence(seed: int) -> int:
    return (random.Random(seed).randrange(0x10000) + 1) & 0xFFFF


def test_a_previous_runs_reply_left_in_the_endpoint_is_drained() -> None:
    """A stale Info with exactly the sequence the new run starts with (and the wrong joint
    count) sits in the IN endpoint: the drain throws it away, so it answers nothing."""
    fpga = KinematicFpga()
    backend = make_backend(fpga)
    previous = usb.core.find(idVendor=0x1209, idProduct=0x0001, backend=backend)
    previous.set_configuration()  # a previous run configured the device, then died
    usb.util.dispose_resources(previous)
    seq = _first_sequence(7)
    stale = link.encode(link.Info(9, 9, 12, link.PROTOCOL_VERSION, seq))
    fpga._out.append(stale)  # its answer, never read, in the device's IN FIFO

    async def body(driver: FpgaDriver, fpga: KinematicFpga, backend: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        assert driver.info is not None and driver.info.joint_count == 16
        assert fpga.received[0] == link.Ping(seq)
        assert driver.health().counters["drained_bytes"] == len(stale)

    _run(body, fpga, rng=random.Random(7), backend=backend)


def test_a_late_reply_of_another_sequence_never_answers() -> None:
    """After the drain a previous run's JointState turns up ahead of the answer: its sequence
    is not the request's, so it is counted as stale and the real answer is taken."""

    async def body(driver: FpgaDriver, fpga: KinematicFpga, backend: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        old = link.JointState(
            (_first_sequence(3) + 100) & 0xFFFF,
            (0.5,) * 16,
            link.StatusFlags(0),
            link.FaultFlags(0),
            7.4,
        )
        fpga.stale.append(link.encode(old))
        reading = await driver.send_targets(TARGETS, 0.02)
        assert reading is not None
        assert reading.angles_rad == pytest.approx(TARGETS, abs=2e-4)
        assert driver.health().counters["stale_replies"] == 1

    _run(body, rng=random.Random(3))


def test_the_sequence_starts_at_a_random_value_each_connect() -> None:
    starts: list[int] = []

    async def body(driver: FpgaDriver, fpga: KinematicFpga, backend: SimUsbBackend) -> None:
        await wait_until(lambda: driver.connected)
        backend.unplug()
        await wait_until(lambda: not driver.connected)
        backend.replug()
        await wait_until(lambda: driver.connected)
        starts.extend(f.sequence for f in fpga.host_frames(link.Ping))

    _run(body, rng=random.Random(11))
    rng = random.Random(11)
    assert starts[:2] == [(rng.randrange(0x10000) + 1) & 0xFFFF for _ in range(2)]
    assert starts[0] != starts[1]


def test_the_configuration_is_set_only_when_not_active() -> None:
    fpga = KinematicFpga()
    backend = make_backend(fpga)

    async def main() -> list[int]:
        counts = []
        for _ in range(2):  # the second run finds configuration 1 active and keeps it
            driver = FpgaDriver(FpgaParams(backoff_initial_s=0.05), backend=backend)
            task = asyncio.create_task(driver.run())
            await wait_until(lambda d=driver: d.connected)  # type: ignore[misc]
            counts.append(backend.configurations_set)
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
        return counts

    assert simloop.run(main()) == [1, 1]


def test_a_device_of_another_protocol_version_is_refused_by_its_info() -> None:
    """The frozen Ping/Info exchange tells a v2 host that the FPGA speaks version 1."""
    fpga = KinematicFpga()
    fpga.protocol_version = 1

    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        await wait_until(lambda: driver.health().state is DeviceState.DEVICE_ERROR)
        assert "speaks protocol version 1, this driver version 2" in (
            driver.health().last_error or ""
        )
        assert not fpga.host_frames(link.SetGains)

    _run(body, fpga)


def test_link_round_trip_and_jitter_from_the_device_clock() -> None:
    async def body(driver: FpgaDriver, fpga: KinematicFpga, _: SimUsbBackend) -> None:
        loop = asyncio.get_running_loop()
        await wait_until(lambda: driver.connected)
        assert driver.link_timing.jitter_s == 0.0  # answered at once, stamped at the transfer
        assert driver.link_timing.rtt_s == 0.0
        fpga.set_delays([0, 1000])  # the host -> FPGA delay alternates 0 and 1 ms
        fpga.slow_reads = 1  # and one answer needs a second read
        t0 = loop.time()
        for k in range(1, 121):  # J converges with gain 1/16: 1 - (15/16)^119 = 0.9995
            await asyncio.sleep(t0 + 0.02 * k - loop.time())
            assert await driver.send_targets(TARGETS, 0.02) is not None
        timing = driver.link_timing
        assert timing.rtt_max_s == pytest.approx(0.010, abs=1e-9)  # one read timeout
        assert timing.jitter_s == pytest.approx(0.001, rel=0.002)
        c = driver.health().counters
        assert c["link_rtt_max_us"] == 10000
        assert c["link_jitter_us"] in (999, 1000)

    _run(body)


def test_a_device_gone_during_the_drain_is_unplugged() -> None:
    class GoneOnRead(KinematicFpga):
        backend: SimUsbBackend | None = None

        def transmit(self) -> bytes | None:
            if self.backend is not None and not self.received:  # the drain, before any Ping
                self.backend.unplug()  # this read still gets a packet, the next one ENODEV
                return b"left over"
            return super().transmit()

    fpga = GoneOnRead()
    backend = make_backend(fpga)
    fpga.backend = backend

    async def body(driver: FpgaDriver, fpga: KinematicFpga, backend: SimUsbBackend) -> None:
        await wait_until(lambda: driver.health().state is DeviceState.UNPLUGGED)
        assert "USB device gone" in (driver.health().last_error or "")

    _run(body, fpga, backend=backend)
