"""The three drivers against the emulated devices of simbackend's SimRig (pybullet world).

The production drivers run unchanged: LiDAR and IMU on the rig's ptys, the FPGA through
``usb.core.find`` on the rig's pyusb backend, all on the simulated-time loop.
"""

from __future__ import annotations

import asyncio
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from onboard.datatypes import FloatArray, ImuSample, LaserScan
from onboard.drivers import (
    DeviceState,
    FpgaDriver,
    FpgaParams,
    ImuParams,
    LidarParams,
    RplidarDriver,
    WitImuDriver,
)
from simbackend.rig import SimRig


@pytest.fixture
def rig() -> Iterator[SimRig]:
    with SimRig("open", seed=3) as r:
        yield r


def test_drivers_against_the_emulated_devices(rig: SimRig) -> None:
    lidar = RplidarDriver(LidarParams(port=rig.lidar_port, reset_settle_s=0.3))
    imu = WitImuDriver(ImuParams(port=rig.imu_port))
    vid, pid = rig.usb_ids
    fpga = FpgaDriver(FpgaParams(vendor_id=vid, product_id=pid), backend=rig.usb_backend)

    async def main() -> tuple[LaserScan, FloatArray, ImuSample | None, FloatArray, list[Any]]:
        tasks = [asyncio.create_task(d.run()) for d in (lidar, imu, fpga)]
        try:
            scan = await lidar.scans.get(timeout_s=5.0)
            for _ in range(3):
                scan = await lidar.scans.get(timeout_s=1.0)
            truth = rig.caster.cast(scan.angles_rad)
            # the IMU driver first finds and configures the sensor (about a second)
            await imu.samples.get(timeout_s=3.0)
            sample = imu.samples.latest
            rpy = np.asarray(rig.world.head_state().rpy_rad)
            assert fpga.latest is not None
            hold = fpga.latest.angles_rad
            for _ in range(10):  # 50 Hz: keep the watchdog fed
                reading = await fpga.send_targets(hold, 0.02)
                assert reading is not None
                await asyncio.sleep(0.02)
            healths: list[Any] = [d.health() for d in (lidar, imu, fpga)]
            # Unplug the LiDAR: the driver sees it and comes back after the replug.
            rig.faults.lidar.unplug()
            await asyncio.sleep(0.5)
            healths.append(lidar.health().state)
            rig.faults.lidar.replug()
            lidar.scans.drain()
            await lidar.scans.get(timeout_s=5.0)
            healths.append(lidar.health().state)
            return scan, truth, sample, rpy, healths
        finally:
            for t in tasks:
                t.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    scan, truth, sample, rpy, healths = rig.run(main())
    assert scan.beam_count > 1500
    ranges = scan.ranges_m
    both = np.isfinite(ranges) & np.isfinite(truth) & (truth < 16.0)
    assert np.count_nonzero(both) > 1000
    # The robot lies still: the scan matches a fresh cast to within the range noise.
    assert np.median(np.abs(ranges[both] - truth[both])) < 0.03
    assert sample is not None
    assert abs(sample.roll_rad - rpy[0]) < 0.05
    assert abs(sample.pitch_rad - rpy[1]) < 0.05
    for h in healths[:3]:
        assert h.state is DeviceState.RUNNING, h
    assert healths[3] is DeviceState.UNPLUGGED
    assert healths[4] is DeviceState.RUNNING
    assert fpga.health().counters["lost_frames"] == 0
