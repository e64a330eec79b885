"""The rig: pybullet world + emulated devices, read through pyserial and pyusb as on the robot."""

from __future__ import annotations

import asyncio
import concurrent.futures
import math
from collections.abc import Iterator

import numpy as np
import pytest
import serial_asyncio_fast
import usb.core
import usb.util

from protocol import fpga as proto
from protocol import imu as wit
from protocol import rplidar
from simbackend import simloop
from simbackend.devices.imu import ImuEmuParams
from simbackend.devices.lidar import LidarEmuParams
from simbackend.rig import SimRig
from simbackend.scenes import Arena, Goal, Scene, StartPose

SIZE_X_M, SIZE_Y_M = 6.0, 4.0
SCENE = Scene(
    name="walls-only",
    arena=Arena(size_m=(SIZE_X_M, SIZE_Y_M)),
    start=StartPose(x=4.0, y=1.5, yaw_deg=30.0),
    goals=[Goal(x=5.0, y=3.0)],
)


@pytest.fixture
def rig() -> Iterator[SimRig]:
    # host readers here open the IMU at 115200 without the driver: a unit already configured
    with SimRig(SCENE, seed=11, imu=ImuEmuParams.configured()) as r:
        yield r


def wall_ranges(origin: np.ndarray, rot: np.ndarray, angles_cw_rad: np.ndarray) -> np.ndarray:
    """Exact ranges (m) from the LiDAR to the arena's walls for device angles (clockwise)."""
    ccw = -angles_cw_rad
    local = np.stack([np.cos(ccw), np.sin(ccw), np.zeros_like(ccw)], axis=1)
    d = local @ rot.T
    best = np.full(ccw.shape, np.inf)
    for axis, size in ((0, SIZE_X_M), (1, SIZE_Y_M)):
        with np.errstate(divide="ignore", invalid="ignore"):
            for wall in (0.0, size):
                t = (wall - origin[axis]) / d[:, axis]
                best = np.where((t > 0) & (t < best), t, best)
    return best


def test_scan_read_through_pyserial_matches_the_walls(rig: SimRig) -> None:
    async def main() -> list[rplidar.Revolution]:
        reader, writer = await serial_asyncio_fast.open_serial_connection(
            url=rig.lidar_port, baudrate=256000
        )
        decoder = rplidar.ResponseDecoder()
        writer.write(rplidar.encode_express_scan(3))  # the A3's typical mode, Sensitivity
        revs: list[rplidar.Revolution] = []
        while len(revs) < 2:
            data = await asyncio.wait_for(reader.read(65536), timeout=1.0)
            revs += [e for e in decoder.feed(data) if isinstance(e, rplidar.Revolution)]
        writer.close()
        return revs

    revs = rig.run(main())
    rev = revs[-1]
    origin, rot = rig.world.lidar_pose()  # the snake lies still: one pose for the scan
    expected = wall_ranges(origin, rot, rev.angles_rad)
    # 15.87 kHz at 10 Hz; the rotor speed jitters by 0.5 %
    assert abs(rev.angles_rad.size - 1587) <= 24
    valid = ~np.isnan(rev.distances_m)
    assert valid.mean() > 0.99  # every beam hits a wall within 16 m
    err = rev.distances_m[valid] - expected[valid]
    sigma = rig.lidar.params.range_noise_std_m
    assert abs(err.mean()) < 0.003
    assert 0.7 * sigma < err.std() < 1.3 * sigma
    assert np.max(np.abs(err)) < 6 * sigma
    # the beam at device angle 0 looks along the head: 30° in the world
    ahead = wall_ranges(origin, rot, np.array([0.0]))[0]
    c, s = math.cos(math.radians(30)), math.sin(math.radians(30))
    flat = min((SIZE_X_M - origin[0]) / c, (SIZE_Y_M - origin[1]) / s)
    assert ahead == pytest.approx(flat, rel=0.01)
    first = int(np.argmin(np.abs(np.angle(np.exp(1j * rev.angles_rad)))))  # nearest 0°
    assert rev.distances_m[first] == pytest.approx(expected[first], abs=6 * sigma)


def test_imu_pitch_and_roll_match_the_ground_truth(rig: SimRig) -> None:
    fpga_pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)

    def usb_command(dev: usb.core.Device, frame: proto.Frame) -> None:
        dev.write(proto.ENDPOINT_OUT, proto.encode(frame))
        # The answer is one packet; reading on until a timeout would wait it out (1 s).
        dev.read(proto.ENDPOINT_IN, 64, timeout=100)

    async def main() -> np.ndarray:
        loop = asyncio.get_running_loop()
        vid, pid = rig.usb_ids
        dev = usb.core.find(idVendor=vid, idProduct=pid, backend=rig.usb_backend)
        dev.set_configuration()
        # raise the neck (joint 1) and bend a pitch joint: the head pitches and rolls a little
        targets = [0.0] * 16
        targets[0], targets[2], targets[1] = math.radians(-25.0), math.radians(20.0), 0.3
        reader, writer = await serial_asyncio_fast.open_serial_connection(
            url=rig.imu_port, baudrate=115200
        )
        decoder = wit.FrameDecoder()
        pairs: list[tuple[float, float, float, float]] = []
        next_cmd = 0.0
        seq = 0
        while loop.time() < 2.0:
            if loop.time() >= next_cmd:
                seq += 1
                frame: proto.Frame = proto.JointTargets(seq, tuple(targets), 0.5)
                if seq == 1:
                    frame = proto.ClearFault(seq)
                await loop.run_in_executor(fpga_pool, usb_command, dev, frame)
                next_cmd += 0.05
            data = await asyncio.wait_for(reader.read(4096), timeout=1.0)
            roll, pitch, _ = rig.world.head_state().rpy_rad  # the step that wrote the frame
            for f in decoder.feed(data):
                if isinstance(f, wit.Angles) and loop.time() > 1.0:
                    pairs.append((f.roll_rad, f.pitch_rad, float(roll), float(pitch)))
        writer.close()
        return np.array(pairs)

    try:
        pairs = rig.run(main())
    finally:
        fpga_pool.shutdown()
    assert len(pairs) > 150
    truth_pitch = pairs[:, 3]
    assert np.mean(np.abs(truth_pitch)) > math.radians(5.0)  # the head really is pitched
    err = pairs[:, :2] - pairs[:, 2:]
    sigma = rig.imu.params.angle_noise_std_rad
    assert np.all(np.abs(err.mean(axis=0)) < 3e-4)
    assert np.all(err.std(axis=0) < 1.3 * sigma)
    assert np.max(np.abs(err)) < 6 * sigma


def test_joint_command_through_pyusb_moves_the_joints(rig: SimRig) -> None:
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)  # as the FPGA driver does
    decoder = proto.FrameDecoder()

    def exchange(dev: usb.core.Device, frame: proto.Frame) -> list[proto.Frame]:
        """Write, then read the answer (one packet); reading on until a read timed out
        would wait out its timeout in simulated time, as libusb does."""
        dev.write(proto.ENDPOINT_OUT, proto.encode(frame), timeout=100)
        return decoder.feed(bytes(dev.read(proto.ENDPOINT_IN, 64, timeout=100)))

    targets = [0.0] * 16
    targets[1], targets[3], targets[5] = math.radians(20), math.radians(-15), math.radians(10)

    async def main() -> tuple[list[proto.Frame], proto.JointState, float]:
        loop = asyncio.get_running_loop()
        vid, pid = rig.usb_ids
        dev = usb.core.find(idVendor=vid, idProduct=pid, backend=rig.usb_backend)
        assert dev is not None
        dev.set_configuration()
        usb.util.claim_interface(dev, 0)
        hello = await loop.run_in_executor(pool, exchange, dev, proto.Ping(1))
        await loop.run_in_executor(pool, exchange, dev, proto.ClearFault(2))
        seq = 2
        last: proto.JointState | None = None
        for k in range(1, 31):  # 50 ms control ticks for 1.5 s
            await asyncio.sleep(k * 0.05 - loop.time())
            seq += 1
            before = loop.time()
            answers = await loop.run_in_executor(
                pool, exchange, dev, proto.JointTargets(seq, tuple(targets), 0.3)
            )
            assert loop.time() == before  # the USB thread took no simulated time
            (state,) = answers
            assert isinstance(state, proto.JointState) and state.sequence == seq
            last = state
        assert last is not None
        return hello, last, loop.time()

    try:
        hello, state, _ = rig.run(main())
    finally:
        pool.shutdown()
    assert hello == [proto.Info(1, 0, 16, proto.PROTOCOL_VERSION, sequence=1)]
    measured = rig.world.joint_angles()
    np.testing.assert_allclose(measured, targets, atol=math.radians(2.0))
    # the state frame reports the world's angles (to the wire's 0.01°, one step earlier)
    np.testing.assert_allclose(state.angles_rad, measured, atol=math.radians(0.2))
    assert state.faults == proto.FaultFlags(0)
    assert 7.0 < state.battery_v < 8.4


def test_ground_truth_and_time_base(rig: SimRig) -> None:
    async def main() -> float:
        await asyncio.sleep(1.0)
        return asyncio.get_running_loop().time()

    assert rig.run(main()) == 1.0
    assert rig.world.step_count == 240
    truth = rig.ground_truth()
    assert truth.time_s.size == 51  # 50 Hz, each at the first step at or after k * 0.02 s
    np.testing.assert_allclose(truth.time_s, np.arange(51) * 0.02, atol=1 / 240)
    assert np.all(truth.time_s >= np.arange(51) * 0.02 - 1e-9)
    pose = rig.world.head_pose_2d()
    assert (truth.x_m[-1], truth.y_m[-1], truth.yaw_rad[-1]) == (pose.x_m, pose.y_m, pose.yaw_rad)
    assert truth.yaw_rad[0] == pytest.approx(math.radians(30.0), abs=0.02)


def test_two_rigs_with_the_same_seed_are_identical() -> None:
    def run_once(seed: int) -> tuple[bytes, np.ndarray]:
        with SimRig(
            SCENE,
            seed=seed,
            lidar=LidarEmuParams(rotation_hz=15.0),
            imu=ImuEmuParams.configured(rate_hz=100.0),
        ) as rig:

            async def main() -> bytes:
                loop = asyncio.get_running_loop()

                async def record(port: str, request: bytes) -> bytes:
                    reader, writer = await serial_asyncio_fast.open_serial_connection(
                        url=port, baudrate=256000
                    )
                    writer.write(request)
                    data = b""
                    while loop.time() < 0.3:
                        data += await asyncio.wait_for(reader.read(65536), timeout=1.0)
                    writer.close()
                    return data

                scan = rplidar.encode_express_scan(3)
                lidar, imu = await asyncio.gather(
                    record(rig.lidar_port, scan), record(rig.imu_port, b"")
                )
                return lidar + imu

            data = rig.run(main())
            return data, rig.world.joint_angles()

    first, second = run_once(3), run_once(3)
    assert len(first[0]) > 5_000  # 0.3 s of a 256000-baud line and the IMU's
    assert first[0] == second[0]
    np.testing.assert_array_equal(first[1], second[1])
    assert run_once(4)[0] != first[0]


def test_a_closed_rig_stops_producing_events(rig: SimRig) -> None:
    loop = rig.new_loop()
    try:
        loop.run_until_complete(asyncio.sleep(0.1))
        assert rig.world.step_count == 24
        rig.close()
        assert rig.next_event_time() == math.inf
        loop.run_until_complete(asyncio.sleep(0.1))  # timers still run, no physics
        assert loop.time() == pytest.approx(0.2)
    finally:
        loop.close()
    assert isinstance(loop, simloop.SimEventLoop)
