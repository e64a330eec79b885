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
from tests.simbackend.test_devices_support import FakeImuWorld, Stepper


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
    emu = ImuEmulator(world, ImuEmuParams(yaw_reference="world"), rng=np.random.default_rng(2))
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
    # each sample arrives at the physics step at or after its due time k / 200
    times = np.array([t for t, f in frames if isinstance(f, wit.Angles)])
    assert np.all(np.diff(times) > 0) and np.max(np.diff(times)) <= 2 / 240 + 1e-9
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
    params = ImuEmuParams(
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
        ImuEmuParams(send_quaternion=True, rate_hz=100.0, yaw_reference="world"),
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
        emu = ImuEmulator(world, rng=np.random.default_rng(seed))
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
    assert out["stalled"] == 0
    assert out["resumed"] == pytest.approx(60, abs=3)
    assert isinstance(out["error"], serial.SerialException)
    assert out["after_replug"] == pytest.approx(60, abs=3)
