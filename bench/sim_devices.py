"""Benchmark of the simulation with its emulated devices: real-time factor, device-inclusive.

Runs the snake under an open-loop creeping gait (A = 30°, ω_t = 2 rad/s, ω_n = π/4, DESIGN
eq. 5) in a shipped scene and prints, side by side, in the same run:

- the peer: ``SimWorld.step`` plus the same LiDAR ray casts in per-step slices, called in a
  plain Python loop (no devices, no event loop, no bytes);
- ``SimRig`` on a ``SimEventLoop`` with host-side readers as the drivers have them: the LiDAR
  scanning (1600 beams, 10 Hz) read through the drivers' ``onboard.drivers.serialport`` ports
  and decoded with ``protocol.rplidar``, the IMU's 200 Hz frames decoded with
  ``protocol.imu`` as they arrive (a port's callback, as the driver reads them), and the gait
  sent to the FPGA at 50 Hz through pyusb on a single-thread executor (each JointTargets
  answered by a JointState);

with the bytes and messages the host received, so the device rates are printed beside the
figure. Usage: ``.venv/bin/python bench/sim_devices.py [--scene open] [--seconds 10]
[--lidar-caster bullet|analytic]``.
Absolute figures drift on shared machines; compare the columns of one run.
"""

from __future__ import annotations

import argparse
import asyncio
import concurrent.futures
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import usb.core

# Run as a script, this file's folder comes first on sys.path and bench/protocol.py would
# shadow the ``protocol`` package; drop that entry before importing it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from onboard.drivers import serialport  # noqa: E402
from protocol import fpga as proto  # noqa: E402
from protocol import imu as wit  # noqa: E402
from protocol import rplidar  # noqa: E402
from simbackend.body import JOINT_COUNT, is_yaw_joint  # noqa: E402
from simbackend.devices.imu import ImuEmuParams  # noqa: E402
from simbackend.lidarcast import CASTER_NAMES, CasterName, open_caster  # noqa: E402
from simbackend.rig import SimRig  # noqa: E402
from simbackend.scenes import load_scene  # noqa: E402
from simbackend.world import SimWorld  # noqa: E402

BEAMS = 1600
ROTATION_HZ = 10.0


def _gait(t_s: float) -> tuple[float, ...]:
    ramp = min(1.0, t_s / 2.0)
    a = math.radians(30.0)
    return tuple(
        0.0 if is_yaw_joint(i) else ramp * a * math.sin(2.0 * t_s + math.pi / 4.0 * (i + 1))
        for i in range(JOINT_COUNT)
    )


def _peer(scene: str, seconds: float, lidar_caster: CasterName = "analytic") -> float:
    """Simulated seconds per wall second of world.step + LiDAR slices, no devices."""
    world = SimWorld(load_scene(scene))
    lidar = open_caster(lidar_caster, world)
    steps = round(seconds / world.dt_s)
    angles = -np.arange(BEAMS) * (2.0 * math.pi / BEAMS)
    rate = BEAMS * ROTATION_HZ
    try:
        start = time.perf_counter()
        for k in range(steps):
            world.set_joint_targets(_gait(k * world.dt_s))
            world.step()
            lo = math.floor(k * rate * world.dt_s)
            hi = math.floor((k + 1) * rate * world.dt_s)
            lidar.cast(angles[np.arange(lo, hi) % BEAMS])
        return seconds / (time.perf_counter() - start)
    finally:
        world.close()


def _rig(
    scene: str,
    seconds: float,
    lidar_caster: CasterName = "analytic",
    on_rig: Callable[[SimRig], None] | None = None,
) -> tuple[float, dict[str, int]]:
    """Simulated seconds per wall second of the rig with host readers; what they received
    (and ``cpu_us``, the process CPU time of the run, µs: the machine's load moves wall time).
    ``on_rig`` sees the rig before it runs (``bench/rig_hash.py`` taps its devices)."""
    counts = {"lidar_bytes": 0, "revolutions": 0, "imu_frames": 0, "joint_states": 0}
    pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
    # the IMU reader opens it at 115200 without the driver: a unit already configured
    with SimRig(scene, seed=1, lidar_caster=lidar_caster, imu=ImuEmuParams.configured()) as rig:
        if on_rig is not None:
            on_rig(rig)

        async def lidar_reader() -> None:
            """Reads as onboard's RplidarDriver does (its port and its timed reads)."""
            port = await serialport.open_port(rig.lidar_port, 256000, 1.0)
            decoder = rplidar.ResponseDecoder()
            port.write(rplidar.encode_express_scan(3))  # the A3's typical mode
            while True:
                data = await port.read_some(1.0)
                counts["lidar_bytes"] += len(data)
                counts["revolutions"] += sum(
                    isinstance(e, rplidar.Revolution) for e in decoder.feed(data)
                )

        imu_decoder = wit.FrameDecoder()

        def imu_data(data: bytes) -> None:
            """Decodes each chunk as it arrives, as onboard's WitImuDriver does (its port's
            bytes go to a callback: no reader task is woken per sample)."""
            counts["imu_frames"] += len(imu_decoder.feed(data))

        decoder = proto.FrameDecoder()

        def exchange(dev: usb.core.Device, frame: proto.Frame) -> int:
            """Send ``frame`` and read until its answer is decoded, as onboard's FpgaDriver
            does (512-byte reads of 10 ms; it gives up after 2 empty ones, each waiting out
            its timeout in simulated time); 1 if answered."""
            dev.write(proto.ENDPOINT_OUT, proto.encode(frame), timeout=20)
            for _ in range(2):
                try:
                    chunk = dev.read(proto.ENDPOINT_IN, 512, timeout=10)
                except usb.core.USBTimeoutError:
                    continue
                if any(f.sequence == frame.sequence for f in decoder.feed(bytes(chunk))):
                    return 1
            return 0

        async def main() -> float:
            loop = asyncio.get_running_loop()
            vid, pid = rig.usb_ids
            dev = usb.core.find(idVendor=vid, idProduct=pid, backend=rig.usb_backend)
            dev.set_configuration()
            await loop.run_in_executor(pool, exchange, dev, proto.ClearFault(1))
            tasks = [asyncio.create_task(lidar_reader())]
            imu = await serialport.open_callback_port(rig.imu_port, 115200, 1.0, imu_data)
            start, cpu0 = time.perf_counter(), time.process_time()
            for k in range(1, round(seconds * 50) + 1):
                await asyncio.sleep(k * 0.02 - loop.time())
                frame = proto.JointTargets(k + 1, _gait(loop.time()), 0.02)
                counts["joint_states"] += await loop.run_in_executor(pool, exchange, dev, frame)
            wall = time.perf_counter() - start
            counts["cpu_us"] = round((time.process_time() - cpu0) * 1e6)
            for task in tasks:
                task.cancel()
            imu.close()
            return seconds / wall

        try:
            return rig.run(main()), counts
        finally:
            pool.shutdown()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scene", default="open")
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--lidar-caster", choices=CASTER_NAMES, default="analytic")
    args = parser.parse_args()
    peer = _peer(args.scene, args.seconds, args.lidar_caster)
    ours, counts = _rig(args.scene, args.seconds, args.lidar_caster)
    s = args.seconds
    print(
        f"scene {args.scene}, {s:g} simulated s, LiDAR caster {args.lidar_caster}, "
        "real-time factor (simulated s per wall s)"
    )
    print(f"  peer: world.step + LiDAR slices, no devices     {peer:6.1f}x")
    cpu = s / (counts["cpu_us"] * 1e-6)
    print(f"  SimRig + devices + host readers on SimEventLoop  {ours:6.1f}x ({cpu:.1f}x per CPU s)")
    print(
        f"  host received: LiDAR {counts['lidar_bytes'] / s / 1000:.1f} kB/s "
        f"({counts['revolutions'] / s:.1f} rev/s; device: {BEAMS * ROTATION_HZ * 5 / 1000:.0f} "
        f"kB/s, {ROTATION_HZ:g} rev/s), IMU {counts['imu_frames'] / s:.0f} frames/s "
        f"(device: 600), FPGA {counts['joint_states'] / s:.0f} JointState/s (sent: 50)"
    )


if __name__ == "__main__":
    main()
