"""The emulated FPGA through real pyusb calls (usb.core.find with the simulated backend)."""

from __future__ import annotations

import asyncio
import errno
import math
from collections.abc import Iterator

import numpy as np
import pytest
import usb.core
import usb.util

from protocol import fpga as proto
from simbackend import simloop
from simbackend.devices.fpga import FpgaEmulator, FpgaEmuParams, lipo_ocv_per_cell_v
from tests.simbackend.test_devices_support import DT_S, FakeJointWorld

J = 16


class Link:
    """The host side: pyusb on the emulator's backend, plus a stepping clock."""

    def __init__(self, fpga: FpgaEmulator, world: FakeJointWorld) -> None:
        self.fpga = fpga
        self.world = world
        self.steps = 0
        self.decoder = proto.FrameDecoder()
        self.seq = 0
        self.dev = self.find()

    def find(self) -> usb.core.Device:
        vid, pid = self.fpga.usb_ids
        dev = usb.core.find(idVendor=vid, idProduct=pid, backend=self.fpga.usb_backend)
        assert dev is not None
        dev.set_configuration()
        usb.util.claim_interface(dev, 0)
        return dev

    @property
    def now(self) -> float:
        return self.steps * DT_S

    def step(self, count: int = 1) -> None:
        for _ in range(count):
            self.steps += 1
            self.fpga.before_step(self.now)
            self.world.follow()
            self.fpga.after_step(self.now)

    def send(self, frame: proto.Frame) -> None:
        self.dev.write(proto.ENDPOINT_OUT, proto.encode(frame), timeout=100)

    def read_all(self) -> list[proto.Frame]:
        out: list[proto.Frame] = []
        while True:
            try:
                data = self.dev.read(proto.ENDPOINT_IN, 64, timeout=100)
            except usb.core.USBTimeoutError:
                return out
            out.extend(self.decoder.feed(bytes(data)))

    def exchange(self, make: type[proto.EStop | proto.ClearFault | proto.Ping]) -> proto.Frame:
        self.seq += 1
        self.send(make(self.seq))
        (answer,) = self.read_all()
        return answer

    def targets(self, angles: list[float], interpolation_s: float) -> proto.JointState:
        self.seq += 1
        self.send(proto.JointTargets(self.seq, tuple(angles), interpolation_s))
        (answer,) = self.read_all()
        assert isinstance(answer, proto.JointState) and answer.sequence == self.seq
        return answer


@pytest.fixture
def link() -> Iterator[Link]:
    world = FakeJointWorld()
    yield Link(FpgaEmulator(world, rng=np.random.default_rng(0)), world)


def test_descriptors_and_strings_through_pyusb(link: Link) -> None:
    dev = link.dev
    assert (dev.idVendor, dev.idProduct) == (0x1209, 0x0001)
    assert dev.serial_number == "SIM-0001"
    intf = dev.get_active_configuration()[(0, 0)]
    eps = [(e.bEndpointAddress, usb.util.endpoint_type(e.bmAttributes)) for e in intf]
    assert eps == [(0x01, usb.util.ENDPOINT_TYPE_BULK), (0x81, usb.util.ENDPOINT_TYPE_BULK)]
    assert not dev.is_kernel_driver_active(0)


def test_ping_answers_info_and_empty_read_times_out_outside_a_loop(link: Link) -> None:
    info = link.exchange(proto.Ping)
    assert info == proto.Info(1, 0, J, proto.PROTOCOL_VERSION, sequence=1)
    with pytest.raises(usb.core.USBTimeoutError) as exc:
        link.dev.read(proto.ENDPOINT_IN, 64, timeout=5000)
    assert exc.value.errno == errno.ETIMEDOUT == 110


def test_joint_targets_interpolate_and_the_state_reports_them(link: Link) -> None:
    link.step()
    cleared = link.exchange(proto.ClearFault)
    assert isinstance(cleared, proto.JointState) and cleared.status & proto.StatusFlags.HOLDING
    target = [math.radians(10.0)] * J
    state = link.targets(target, 0.1)
    assert state.status & proto.StatusFlags.INTERPOLATING
    assert not state.status & proto.StatusFlags.HOLDING
    link.step(12)  # halfway: the setpoint moved linearly
    np.testing.assert_allclose(link.world.targets, math.radians(5.0), atol=1e-3)
    for _ in range(3):  # keep the watchdog fed while the joints get there
        link.exchange(proto.Ping)
        link.step(20)
    np.testing.assert_allclose(link.world.targets, target, atol=1e-3)
    state = link.targets(target, 0.0)
    np.testing.assert_allclose(state.angles_rad, link.world.angles, atol=math.radians(0.01))
    assert state.status == proto.StatusFlags(0)
    assert math.isfinite(state.battery_v) and 7.0 < state.battery_v < 8.4
    # beyond the mechanical range: clamped; a new command starts from the current setpoint
    link.targets([math.radians(120.0)] * J, 0.0)
    link.step()
    np.testing.assert_allclose(link.world.targets, math.pi / 2)


def test_rejections_and_estop(link: Link) -> None:
    link.targets([0.1] * J, 0.0)
    link.step(10)
    assert link.targets([0.1] * 15, 0.0).status & proto.StatusFlags.COMMAND_REJECTED
    held = link.world.angles.copy()
    state = link.exchange(proto.EStop)
    assert isinstance(state, proto.JointState)
    assert state.status & proto.StatusFlags.ESTOP and state.status & proto.StatusFlags.HOLDING
    rejected = link.targets([0.3] * J, 0.0)
    assert rejected.status & proto.StatusFlags.COMMAND_REJECTED
    link.step(20)
    np.testing.assert_allclose(link.world.targets, held)  # holds the angles measured at e-stop
    state = link.exchange(proto.ClearFault)
    assert isinstance(state, proto.JointState)
    assert state.status == proto.StatusFlags.HOLDING
    link.step(5)
    np.testing.assert_allclose(link.world.targets, held)  # still holding until new targets
    assert not link.targets([0.3] * J, 0.0).status & proto.StatusFlags.COMMAND_REJECTED


def test_watchdog_latches_after_200_ms_of_silence_and_clears(link: Link) -> None:
    link.step(100)  # not armed before the first valid frame
    assert link.read_all() == []
    link.targets([0.2] * J, 0.5)
    link.step(12)
    link.exchange(proto.Ping)  # any valid frame feeds it
    link.step(48)  # exactly 200 ms since the ping: not yet
    assert link.read_all() == []
    link.step(1)
    (fault,) = link.read_all()
    assert fault == proto.Fault(link.seq, proto.FaultFlags.WATCHDOG, 0)
    held = link.world.angles.copy()  # measured when it latched
    link.step(30)
    np.testing.assert_allclose(link.world.targets, held)  # held, interpolation stopped
    assert link.targets([0.2] * J, 0.0).status & proto.StatusFlags.COMMAND_REJECTED
    state = link.exchange(proto.ClearFault)
    assert isinstance(state, proto.JointState) and state.faults == proto.FaultFlags(0)
    assert not link.targets([0.2] * J, 0.0).status & proto.StatusFlags.COMMAND_REJECTED


def test_invalid_frames_are_not_answered_and_do_not_feed_the_watchdog(link: Link) -> None:
    link.exchange(proto.Ping)
    bad = bytearray(proto.encode(proto.Ping(9)))
    bad[-1] ^= 0xFF
    for _ in range(30):
        link.dev.write(proto.ENDPOINT_OUT, bytes(bad))
        link.step(2)
    faults = [f for f in link.read_all() if isinstance(f, proto.Fault)]
    assert [f.code for f in faults] == [proto.FaultFlags.WATCHDOG]


def test_battery_discharges_with_effort_and_latches_undervoltage() -> None:
    params = FpgaEmuParams(battery_capacity_ah=0.01, battery_noise_std_v=0.0)
    world = FakeJointWorld(torque_nm=2.0)
    link = Link(FpgaEmulator(world, params, rng=np.random.default_rng(0)), world)
    link.step()
    v0 = link.fpga.battery_v
    current = params.idle_current_a + params.current_per_torque_a_per_nm * 2.0 * J
    assert v0 == pytest.approx(
        2 * lipo_ocv_per_cell_v(1.0) - current * params.battery_internal_resistance_ohm, abs=2e-3
    )
    link.step(240 * 5 - 1)
    soc = 1.0 - current * 5.0 / (0.01 * 3600)
    assert link.fpga.state_of_charge == pytest.approx(soc, rel=1e-6)
    assert link.fpga.battery_v < v0
    frames: list[proto.Frame] = []
    while not link.fpga.latched_faults & proto.FaultFlags.UNDERVOLTAGE:
        link.send(proto.Ping(1))  # keep the watchdog fed
        frames += link.read_all()
        link.step(24)
        assert link.steps < 240 * 60
    faults = [f for f in frames + link.read_all() if isinstance(f, proto.Fault)]
    assert [f.code for f in faults] == [proto.FaultFlags.UNDERVOLTAGE]
    assert faults[0].detail < 2 * 3300
    state = link.exchange(proto.ClearFault)  # the cause lasts: stays latched
    assert isinstance(state, proto.JointState)
    assert state.faults & proto.FaultFlags.UNDERVOLTAGE


def _push(link: Link, joint: int, angle_rad: float, steps: int) -> None:
    """Hold ``joint`` at ``angle_rad`` from outside through ``steps`` steps."""
    link.world.pinned[joint] = angle_rad
    link.step(steps)
    del link.world.pinned[joint]


def test_a_joint_beyond_its_fault_limit_latches_joint_limit_naming_it(link: Link) -> None:
    link.step(100)  # the watchdog is not armed yet: the only fault will be the joint's
    limit = FpgaEmuParams().joint_fault_limit_rad
    # Joint 7 pushed from outside for 3 steps: the monitor polls at 100 Hz, so once in them.
    _push(link, 6, -(limit + 0.01), 3)
    (fault,) = link.read_all()
    assert fault == proto.Fault(link.seq, proto.FaultFlags.JOINT_LIMIT, 7)
    link.step(10)
    assert link.read_all() == []  # latched once
    link.world.angles[6] = 0.0
    state = link.exchange(proto.ClearFault)  # the cause is gone: cleared
    assert isinstance(state, proto.JointState) and state.faults == proto.FaultFlags(0)
    link.targets([0.0] * J, 0.0)  # arms the watchdog; let it latch, then a joint too
    link.step(49)
    assert [f.code for f in link.read_all()] == [proto.FaultFlags.WATCHDOG]
    _push(link, 1, limit + 0.01, 3)
    assert link.read_all() == [proto.Fault(link.seq, proto.FaultFlags.JOINT_LIMIT, 2)]


def test_the_monitor_polls_the_joints_and_the_battery_at_its_rate() -> None:
    params = FpgaEmuParams(monitor_rate_hz=10.0, battery_noise_std_v=0.0)
    world = FakeJointWorld(torque_nm=2.0)
    link = Link(FpgaEmulator(world, params, rng=np.random.default_rng(0)), world)
    link.step()  # the first step polls: the current is the joints' already
    current = params.idle_current_a + params.current_per_torque_a_per_nm * 2.0 * J
    assert link.fpga.battery_v == pytest.approx(
        2 * lipo_ocv_per_cell_v(link.fpga.state_of_charge)
        - current * params.battery_internal_resistance_ohm
    )
    soc = link.fpga.state_of_charge
    world.torque_nm = 0.0
    _push(link, 3, params.joint_fault_limit_rad + 0.01, 22)  # to t = 23/240 s: no poll
    assert link.read_all() == [] and link.fpga.state_of_charge == soc
    _push(link, 3, params.joint_fault_limit_rad + 0.01, 1)  # t = 0.1 s: the next poll
    assert link.read_all() == [proto.Fault(0, proto.FaultFlags.JOINT_LIMIT, 4)]
    # the battery drew the new (idle) current over the 0.1 s - 1/240 s since the last poll
    drawn = params.idle_current_a * (0.1 - DT_S) / (params.battery_capacity_ah * 3600)
    assert link.fpga.state_of_charge == pytest.approx(soc - drawn, rel=1e-12)


def test_unplug_gives_enodev_and_replug_enumerates_again(link: Link) -> None:
    link.fpga.faults.unplug()
    with pytest.raises(usb.core.USBError) as exc:
        link.send(proto.Ping(1))
    assert exc.value.errno == errno.ENODEV == 19
    with pytest.raises(usb.core.USBError) as exc:
        link.dev.read(proto.ENDPOINT_IN, 64)
    assert exc.value.errno == errno.ENODEV
    vid, pid = link.fpga.usb_ids
    assert usb.core.find(idVendor=vid, idProduct=pid, backend=link.fpga.usb_backend) is None
    link.fpga.faults.replug()
    with pytest.raises(usb.core.USBError) as exc:  # old handles stay dead
        link.send(proto.Ping(1))
    assert exc.value.errno == errno.ENODEV
    link.dev = link.find()
    assert isinstance(link.exchange(proto.Ping), proto.Info)


def test_byte_faults_on_the_in_endpoint(link: Link) -> None:
    link.fpga.faults.corrupt_bytes(count=1)
    link.send(proto.Ping(1))
    assert link.read_all() == []  # the damaged frame is lost
    assert link.decoder.dropped_bytes + link.decoder.crc_errors > 0
    link.fpga.faults.delay_bytes(0.05)
    link.send(proto.Ping(2))
    assert link.read_all() == []
    link.step(12)
    assert link.read_all() == [proto.Info(1, 0, J, proto.PROTOCOL_VERSION, sequence=2)]
    link.fpga.faults.clear()
    link.fpga.faults.stall()
    link.send(proto.Ping(3))
    with pytest.raises(usb.core.USBTimeoutError):
        link.dev.read(proto.ENDPOINT_IN, 64)


def test_halted_endpoint_and_overflow(link: Link) -> None:
    link.fpga.usb_backend.halt_endpoint(proto.ENDPOINT_IN)
    link.send(proto.Ping(1))
    with pytest.raises(usb.core.USBError) as exc:
        link.dev.read(proto.ENDPOINT_IN, 64)
    assert exc.value.errno == errno.EPIPE
    link.dev.clear_halt(proto.ENDPOINT_IN)
    with pytest.raises(usb.core.USBError) as exc:
        link.dev.read(proto.ENDPOINT_IN, 8)  # a 14-byte Info does not fit
    assert exc.value.errno == errno.EOVERFLOW
    link.send(proto.Ping(2))
    assert link.read_all() == [proto.Info(1, 0, J, proto.PROTOCOL_VERSION, sequence=2)]


class _Steps:
    """A SimClockSource that steps the link's FPGA at DT_S, as the rig does."""

    def __init__(self, link: Link) -> None:
        self.link = link

    def next_event_time(self) -> float:
        return (self.link.steps + 1) * DT_S

    def advance_to(self, time_s: float) -> None:
        while self.next_event_time() <= time_s:
            self.link.step()


def _read_or_timeout(link: Link, timeout_ms: int) -> str:
    try:
        link.dev.read(proto.ENDPOINT_IN, 64, timeout=timeout_ms)
    except usb.core.USBTimeoutError:
        return "timeout"
    return "data"


@pytest.mark.parametrize("inline_jobs", [True, False])
def test_an_empty_read_blocks_for_its_timeout_in_simulated_time(
    link: Link, inline_jobs: bool
) -> None:
    """As libusb blocks: the job's answer comes back after the timeout, while the simulation
    (physics steps, other tasks) runs on; a read with data returns at once."""
    ticks: list[float] = []

    async def ticker() -> None:
        loop = asyncio.get_running_loop()
        for k in range(1, 10):
            await asyncio.sleep(k * 0.01 - loop.time())
            ticks.append(loop.time())

    async def main() -> list[tuple[str, float, int]]:
        loop = asyncio.get_running_loop()
        tick_task = asyncio.create_task(ticker())
        out = []
        for timeout_ms in (30, 45):
            start, steps = loop.time(), link.steps
            result = await loop.run_in_executor(None, _read_or_timeout, link, timeout_ms)
            out.append((result, loop.time() - start, link.steps - steps))
        link.send(proto.Ping(1))
        start = loop.time()
        result = await loop.run_in_executor(None, _read_or_timeout, link, 30)
        out.append((result, loop.time() - start, 0))
        await tick_task
        return out

    out = simloop.run(main(), source=_Steps(link), inline_jobs=inline_jobs)
    (r1, dt1, steps1), (r2, dt2, _), (r3, dt3, _) = out
    assert (r1, r2, r3) == ("timeout", "timeout", "data")
    assert dt1 == pytest.approx(0.030, abs=1e-9) and dt2 == pytest.approx(0.045, abs=1e-9)
    assert dt3 == 0.0
    assert steps1 == 7  # 240 Hz physics went on during the 30 ms read
    assert len(ticks) == 9  # and so did the other task, on time
    assert ticks[0] == pytest.approx(0.01)
    assert link.fpga.usb_backend.reads_timed_out == 2
    with pytest.raises(ValueError, match="without a read timeout"):
        link.dev.read(proto.ENDPOINT_IN, 64, timeout=0)


def test_joint_state_carries_the_device_clock_at_the_transfer() -> None:
    world = FakeJointWorld()
    offset = (1 << 32) - 30_000  # wraps 30 ms after power-up
    fpga = FpgaEmulator(
        world,
        FpgaEmuParams(clock_offset_us=offset, clock_drift_ppm=50.0),
        rng=np.random.default_rng(0),
    )
    link = Link(fpga, world)

    def exchange(seq: int) -> proto.Frame:
        link.send(proto.ClearFault(seq))
        (answer,) = link.read_all()
        return answer

    async def main() -> list[tuple[float, int]]:
        loop = asyncio.get_running_loop()
        out = []
        for k, at_s in enumerate((0.0123, 0.1751, 0.3007), start=1):
            await asyncio.sleep(at_s - loop.time())  # between physics steps (read_all waits 0.1 s)
            state = await loop.run_in_executor(None, exchange, k)
            assert isinstance(state, proto.JointState) and state.sequence == k
            out.append((at_s, state.device_time_us))
        return out

    for at_s, device_us in simloop.run(main(), source=_Steps(link)):
        expected = (round(at_s * 1e6 * (1 + 50e-6)) + offset) % (1 << 32)
        assert device_us == expected
    assert fpga.device_time_us(0.03) == 2  # 30 001.5 µs (50 ppm fast) rounds to 30 002: wrapped


def test_a_version_1_host_learns_the_version_and_is_not_obeyed(link: Link) -> None:
    """The frozen exchange: a v1 host's Ping bytes get the frozen Info (protocol 2); its
    version-1 JointTargets is not a valid frame here, so it is neither answered nor obeyed."""
    link.dev.write(proto.ENDPOINT_OUT, bytes.fromhex("aa 55 01 05 01 00 00 00 53 1e"), timeout=100)
    raw = bytes(link.dev.read(proto.ENDPOINT_IN, 64, timeout=100))
    assert raw == bytes.fromhex("aa 55 01 82 01 00 04 00 02 01 00 10 b2 7e")
    v1_targets = bytes.fromhex(
        "aa 55 01 01 07 00 23 00 14 00 10 e8 03 da fd" + " 00" * 28 + " e7 5b"
    )
    link.dev.write(proto.ENDPOINT_OUT, v1_targets, timeout=100)
    link.step(30)
    assert link.read_all() == []
    assert np.all(link.world.targets == 0.0)
