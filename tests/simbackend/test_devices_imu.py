"""The emulated WIT-motion IMU on its pty, read with serial_asyncio_fast and protocol.imu."""

from __future__ import annotations

import asyncio
import math
from collections.abc import Iterator
from typing import TypeVar

import numpy as np
import pytest
import serial
import serial_asyncio_fast

from protocol import imu as wit
from simbackend import simloop
from simbackend.devices.imu import ImuEmulator, ImuEmuParams, quaternion_from_rpy
from tests.simbackend.test_devices_support import DT_S, FakeImuWorld, Stepper

SIX_AXIS = wit.Content.ACC | wit.Content.GYRO | wit.Content.ANGLE


async def read_frames(port: str, duration_s: float) -> list[tuple[float, wit.ImuFrame]]:
    """Frames received within ``duration_s`` simulated seconds, with their arrival times."""
    loop = asyncio.get_running_loop()
    reader, writer = await serial_asyncio_fast.open_serial_connection(url=port, baudrate=115200)
    decoder = wit.FrameDecoder()
    out: list[tuple[float, wit.ImuFrame]] = []
    end = loop.time() + duration_s
    try:
        while (left := end - loop.time()) > 0:
            try:
                data = await asyncio.wait_for(reader.read(4096), timeout=left)
            except TimeoutError:
                break
            out.extend((loop.time(), f) for f in decoder.feed(data))
    finally:
        writer.close()
    return out


F = TypeVar("F", wit.Acceleration, wit.AngularRate, wit.Angles, wit.Quaternion)


def frames_of(kind: type[F], frames: list[tuple[float, wit.ImuFrame]]) -> list[F]:
    return [f for _, f in frames if isinstance(f, kind)]


@pytest.fixture
def world() -> FakeImuWorld:
    w = FakeImuWorld()
    w.head.rpy_rad = np.array([0.05, -0.1, 1.0])
    w.head.angular_velocity_body_radps = np.array([0.01, 0.02, -0.3])
    w.head.specific_force_body_mps2 = np.array([0.5, -0.2, 9.7])
    return w


@pytest.fixture
def imu(world: FakeImuWorld) -> Iterator[ImuEmulator]:
    emu = ImuEmulator(
        world, ImuEmuParams.configured(yaw_reference="world"), rng=np.random.default_rng(2)
    )
    try:
        yield emu
    finally:
        emu.close()


def test_frames_at_the_rate_in_order_and_matching_the_truth(
    imu: ImuEmulator, world: FakeImuWorld
) -> None:
    frames = simloop.run(read_frames(imu.port, 1.0), source=Stepper(imu))
    kinds = [type(f) for _, f in frames]
    assert kinds[:6] == [wit.Acceleration, wit.AngularRate, wit.Angles] * 2
    assert 199 <= kinds.count(wit.Angles) <= 201  # 200 Hz for one simulated second
    # each sample is made at the physics step at or after its due time k / 200 and reaches
    # the host as fast as 115200 baud carries it (33 bytes: 2.9 ms), at a step
    times = np.array([t for t, f in frames if isinstance(f, wit.Angles)])
    assert np.all(np.diff(times) >= 0) and np.max(np.diff(times)) <= 3 / 240 + 1e-9
    p = imu.params
    angles = np.array([(f.roll_rad, f.pitch_rad, f.yaw_rad) for f in frames_of(wit.Angles, frames)])
    rates = np.array(
        [(f.wx_radps, f.wy_radps, f.wz_radps) for f in frames_of(wit.AngularRate, frames)]
    )
    accel = np.array(
        [(f.ax_mps2, f.ay_mps2, f.az_mps2) for f in frames_of(wit.Acceleration, frames)]
    )
    # roll and pitch: the truth plus white noise of the configured std (no drift)
    err = angles[:, :2] - world.head.rpy_rad[:2]
    assert np.all(np.abs(err.mean(axis=0)) < 4 * p.angle_noise_std_rad / math.sqrt(len(err)) + 2e-4)
    np.testing.assert_allclose(err.std(axis=0), p.angle_noise_std_rad, rtol=0.2)
    # rates and accelerations: truth + turn-on bias + noise; quantised by the wire
    bias = imu.gyro_bias_radps
    assert np.all(np.abs(rates.mean(axis=0) - world.head.angular_velocity_body_radps - bias) < 1e-3)
    np.testing.assert_allclose(rates.std(axis=0), p.gyro_noise_std_radps, rtol=0.3)
    assert np.all(np.abs(accel.mean(axis=0) - world.head.specific_force_body_mps2) < 0.1)
    assert all(f.version == p.firmware_version for f in frames_of(wit.Angles, frames))


def test_yaw_starts_at_zero_and_drifts_with_the_gyro_bias(world: FakeImuWorld) -> None:
    params = ImuEmuParams.configured(
        angle_noise_std_rad=0.0, gyro_bias_std_radps=0.01, gyro_bias_walk_radps_per_sqrt_s=0.0
    )
    emu = ImuEmulator(world, params, rng=np.random.default_rng(3))
    try:
        frames = simloop.run(read_frames(emu.port, 10.0), source=Stepper(emu))
        bias_z = float(emu.gyro_bias_radps[2])
    finally:
        emu.close()
    yaw = np.array([f.yaw_rad for f in frames_of(wit.Angles, frames)])
    assert abs(yaw[0]) < 1e-3  # power-on reference, although the head's yaw is 1 rad
    assert yaw[-1] == pytest.approx(bias_z * 10.0, abs=2e-3)
    roll = np.array([f.roll_rad for f in frames_of(wit.Angles, frames)])
    np.testing.assert_allclose(roll, world.head.rpy_rad[0], atol=1e-4)  # no drift


def test_quaternion_frames_are_consistent_with_the_angles(world: FakeImuWorld) -> None:
    emu = ImuEmulator(
        world,
        ImuEmuParams.configured(
            content=int(SIX_AXIS | wit.Content.QUATER), rate_hz=100.0, yaw_reference="world"
        ),
        rng=np.random.default_rng(4),
    )
    try:
        frames = simloop.run(read_frames(emu.port, 0.5), source=Stepper(emu))
    finally:
        emu.close()
    kinds = [type(f) for _, f in frames]
    assert kinds[:4] == [wit.Acceleration, wit.AngularRate, wit.Angles, wit.Quaternion]
    assert 49 <= kinds.count(wit.Quaternion) <= 51
    for angles, quat in zip(
        frames_of(wit.Angles, frames), frames_of(wit.Quaternion, frames), strict=True
    ):
        assert isinstance(angles, wit.Angles) and isinstance(quat, wit.Quaternion)
        q = quaternion_from_rpy(angles.roll_rad, angles.pitch_rad, angles.yaw_rad)
        assert (quat.w, quat.x, quat.y, quat.z) == pytest.approx((q.w, q.x, q.y, q.z), abs=1e-4)


def test_seeded_noise_is_reproducible(world: FakeImuWorld) -> None:
    def bytes_of(seed: int) -> list[tuple[float, wit.ImuFrame]]:
        emu = ImuEmulator(world, ImuEmuParams.configured(), rng=np.random.default_rng(seed))
        try:
            return simloop.run(read_frames(emu.port, 0.2), source=Stepper(emu))
        finally:
            emu.close()

    assert bytes_of(7) == bytes_of(7)
    assert bytes_of(7) != bytes_of(8)


def test_faults_corrupt_stall_and_unplug(imu: ImuEmulator) -> None:
    async def main() -> dict[str, object]:
        loop = asyncio.get_running_loop()
        out: dict[str, object] = {}
        reader, writer = await serial_asyncio_fast.open_serial_connection(
            url=imu.port, baudrate=115200
        )
        decoder = wit.FrameDecoder()

        async def take(duration_s: float) -> int:
            end = loop.time() + duration_s
            count = 0
            while (left := end - loop.time()) > 0:
                try:
                    count += len(decoder.feed(await asyncio.wait_for(reader.read(4096), left)))
                except TimeoutError:
                    break
            return count

        out["clean"] = await take(0.1)
        imu.faults.corrupt_bytes(probability=0.02)
        out["corrupted"] = await take(0.5)
        out["bad_checksums"] = decoder.bad_checksums
        imu.faults.clear()
        imu.faults.stall()
        out["stalled"] = await take(0.2)
        imu.faults.resume()
        out["resumed"] = await take(0.1)
        imu.faults.unplug()
        try:
            await asyncio.wait_for(reader.read(4096), timeout=1.0)
            await asyncio.wait_for(reader.read(4096), timeout=1.0)
        except serial.SerialException as exc:
            out["error"] = exc
        writer.close()
        imu.faults.replug()
        out["after_replug"] = len(await read_frames(imu.port, 0.1))
        return out

    out = simloop.run(main(), source=Stepper(imu))
    assert out["clean"] == pytest.approx(60, abs=3)
    assert isinstance(out["corrupted"], int) and 0 < out["corrupted"] < 300
    assert isinstance(out["bad_checksums"], int) and out["bad_checksums"] > 0
    assert isinstance(out["stalled"], int) and out["stalled"] <= 3  # what the FIFO held
    assert out["resumed"] == pytest.approx(60, abs=3)
    assert isinstance(out["error"], serial.SerialException)
    assert out["after_replug"] == pytest.approx(60, abs=3)


# -- factory settings, configuration, the link's byte budget ---------------------------------


class Host:
    """A host on the emulator's port with pyserial (non-blocking), stepping the simulation
    itself: ``run(dt)`` advances ``dt`` simulated seconds and returns the bytes received."""

    def __init__(self, emu: ImuEmulator, baud: int) -> None:
        self.emu = emu
        self.stepper = Stepper(emu)
        self.ser = serial.Serial(emu.port, baud, timeout=0)
        self.decoder = wit.FrameDecoder()

    @property
    def now_s(self) -> float:
        return self.stepper.step_count * DT_S

    def run(self, dt_s: float) -> bytes:
        out = bytearray()
        for _ in range(round(dt_s / DT_S)):
            self.stepper.advance_to(self.stepper.next_event_time())
            out += self.ser.read(65536)
        return bytes(out)

    def frames(self, dt_s: float) -> list[wit.ImuFrame]:
        return self.decoder.feed(self.run(dt_s))

    def send(self, data: bytes, settle_s: float = 0.02) -> list[wit.ImuFrame]:
        self.ser.write(data)
        return self.frames(settle_s)

    def read_registers(self, register: int) -> tuple[int, int, int, int]:
        answers = [
            f
            for f in self.send(wit.encode_read(register), 0.4)  # behind a full buffer: 0.27 s
            if isinstance(f, wit.RegisterValues)
        ]
        assert len(answers) == 1, answers
        return answers[0].words

    def reopen(self, baud: int) -> None:
        self.ser.baudrate = baud
        self.run(0.05)
        self.decoder = wit.FrameDecoder()

    def reconnect(self, baud: int) -> None:
        """Open the port again (after a power cycle: the old handle is dead)."""
        self.ser.close()
        self.ser = serial.Serial(self.emu.port, baud, timeout=0)
        self.decoder = wit.FrameDecoder()

    def close(self) -> None:
        self.ser.close()


@pytest.fixture
def fresh(world: FakeImuWorld) -> Iterator[ImuEmulator]:
    emu = ImuEmulator(world, rng=np.random.default_rng(5))  # the factory's settings
    try:
        yield emu
    finally:
        emu.close()


def test_a_fresh_unit_sends_the_factory_stream(fresh: ImuEmulator) -> None:
    host = Host(fresh, 9600)
    try:
        frames = host.frames(2.0)
        assert host.decoder.bad_checksums == 0
        # 10 Hz, 0x51-0x54 each cycle (0x54 is not decoded here: counted as unknown)
        angles = [f for f in frames if isinstance(f, wit.Angles)]
        assert 19 <= len(angles) <= 21
        assert host.decoder.unknown_types == pytest.approx(len(angles), abs=1)
        assert all(a.version == fresh.params.firmware_version for a in angles)
        assert host.read_registers(wit.REG_RSW) == (0x1E, 0x06, 0x02, 0)
        assert host.read_registers(wit.REG_VERSION)[0] == fresh.params.firmware_version
        # at any other baud the host gets framing garbage, never a frame
        host.reopen(115200)
        assert host.frames(1.0) == []
        assert host.decoder.dropped_bytes > 0
    finally:
        host.close()


def test_writes_need_the_unlock_and_it_lapses_after_10_s(fresh: ImuEmulator) -> None:
    host = Host(fresh, 9600)
    try:
        host.send(wit.encode_set_rate(50.0))
        assert fresh.rate_code == 0x06 and fresh.refused_writes == 1
        host.send(wit.encode_unlock())
        host.send(wit.encode_set_rate(50.0))
        assert fresh.rate_code == 0x08 and fresh.register_writes == 1
        host.run(10.0)
        host.send(wit.encode_set_content(int(SIX_AXIS)))
        assert fresh.content == wit.FACTORY_CONTENT and fresh.refused_writes == 2
        # register reads need no unlock
        assert host.read_registers(wit.REG_RSW)[:2] == (0x1E, 0x08)
    finally:
        host.close()


def test_the_baud_switches_at_once_and_only_a_save_survives_a_power_cycle(
    fresh: ImuEmulator,
) -> None:
    host = Host(fresh, 9600)
    try:
        host.send(wit.encode_unlock())
        host.send(wit.encode_set_baud(115200))
        assert fresh.baud == 115200
        assert host.frames(0.5) == []  # the host is still at 9600: garbage
        host.reopen(115200)
        host.send(wit.encode_set_rate(200.0))
        host.send(wit.encode_set_content(int(SIX_AXIS)))
        angles = [f for f in host.frames(1.0) if isinstance(f, wit.Angles)]
        assert 195 <= len(angles) <= 205
        # power cycle without a save: back to the factory's settings
        fresh.faults.unplug()
        fresh.faults.replug()
        host.reconnect(9600)
        assert host.read_registers(wit.REG_RSW) == (0x1E, 0x06, 0x02, 0)
        # now with a save (at the new baud, as the driver does it)
        host.send(wit.encode_unlock())
        host.send(wit.encode_set_baud(115200))
        host.reopen(115200)
        host.send(wit.encode_unlock())
        host.send(wit.encode_set_rate(200.0))
        host.send(wit.encode_save())
        assert fresh.saves == 1 and fresh.saved == (115200, 200.0, wit.FACTORY_CONTENT)
        fresh.faults.unplug()
        fresh.faults.replug()
        host.reconnect(115200)
        assert host.read_registers(wit.REG_RSW) == (0x1E, 0x0B, 0x06, 0)
        assert fresh.power_ups == 3
    finally:
        host.close()


def test_factory_reset_and_restart(fresh: ImuEmulator) -> None:
    host = Host(fresh, 9600)
    try:
        host.send(wit.encode_unlock())
        host.send(wit.encode_set_rate(50.0))
        host.send(wit.encode_save())
        host.send(wit.encode_write(wit.REG_SAVE, wit.SAVE_REBOOT))
        assert fresh.power_ups == 2 and fresh.rate_code == 0x08  # restarted from flash
        host.send(wit.encode_set_rate(20.0))  # the restart locked it again
        assert fresh.rate_code == 0x08
        host.send(wit.encode_unlock())
        host.send(wit.encode_write(wit.REG_SAVE, wit.SAVE_DEFAULTS))
        assert fresh.saved == (9600, 10.0, wit.FACTORY_CONTENT) and fresh.rate_code == 0x06
    finally:
        host.close()


def test_live_registers_hold_the_last_cycle(fresh: ImuEmulator, world: FakeImuWorld) -> None:
    host = Host(fresh, 9600)
    try:
        host.frames(0.5)
        roll, pitch, _ = host.read_registers(0x3D)[:3]
        as_rad = [w - 0x10000 if w >= 0x8000 else w for w in (roll, pitch)]
        assert as_rad[0] * math.pi / 32768 == pytest.approx(world.head.rpy_rad[0], abs=0.02)
        assert as_rad[1] * math.pi / 32768 == pytest.approx(world.head.rpy_rad[1], abs=0.02)
    finally:
        host.close()


@pytest.mark.parametrize(
    ("baud", "content", "expected_cycles_s"),
    [
        (9600, SIX_AXIS | wit.Content.MAG, 960 // 44),  # 21.8 cycles of 44 bytes a second
        (9600, SIX_AXIS, 960 // 33),  # 29
        (19200, SIX_AXIS, 1920 // 33),  # 58
        (115200, SIX_AXIS | wit.Content.MAG, 200),  # fits: 8,800 of 11,520 B/s
    ],
)
def test_a_rate_the_baud_cannot_carry_arrives_as_whole_frames(
    world: FakeImuWorld, baud: int, content: wit.Content, expected_cycles_s: int
) -> None:
    params = ImuEmuParams(baud=baud, rate_hz=200.0, content=int(content))
    emu = ImuEmulator(world, params, rng=np.random.default_rng(6))
    host = Host(emu, baud)
    try:
        host.frames(1.0)  # the buffer fills
        angles = [f for f in host.frames(4.0) if isinstance(f, wit.Angles)]
        assert len(angles) / 4.0 == pytest.approx(expected_cycles_s, abs=1.0)
        assert host.decoder.bad_checksums == 0 and host.decoder.dropped_bytes == 0
        assert (emu.cycles_skipped > 0) == (expected_cycles_s < 200)
        assert emu.overflow_bytes == 0
    finally:
        host.close()
        emu.close()
