"""The supervisor's health verdict (onboard.supervisor): plain functions, no running loop."""

from __future__ import annotations

import math

import pytest

from onboard.config import ServiceConfig
from onboard.datatypes import JointReading
from onboard.navigator import Fault
from onboard.supervisor import HealthObservation, health_verdict

LIMITS = ServiceConfig(lidar_stale_s=0.5, imu_stale_s=0.1, battery_warn_v=7.0, battery_cutoff_v=6.6)


def _reading(battery_v: float = 8.0, faults: int = 0) -> JointReading:
    return JointReading(stamp_s=9.9, angles_rad=(0.0,) * 16, faults=faults, battery_v=battery_v)


def _seen(
    *,
    now_s: float = 10.0,
    starting: bool = False,
    lidar_s: float = 9.9,
    imu_s: float = 9.95,
    fpga_ok: bool = True,
    fpga: JointReading | None = None,
) -> HealthObservation:
    return HealthObservation(
        now_s=now_s,
        starting=starting,
        lidar_last_data_s=lidar_s,
        imu_last_data_s=imu_s,
        fpga_ok=fpga_ok,
        fpga=fpga if fpga is not None else _reading(),
    )


def test_fresh_devices_and_a_full_battery_are_healthy() -> None:
    verdict = health_verdict(_seen(), LIMITS)
    assert verdict.faults == Fault.NONE
    assert not verdict.battery_low


@pytest.mark.parametrize(
    ("lidar_s", "imu_s", "expected"),
    [
        (9.5, 9.9, Fault.NONE),  # exactly at the limits: still fresh
        (9.49, 9.9, Fault.LIDAR_STALE),
        (9.9, 9.89, Fault.IMU_STALE),
        (9.0, 9.0, Fault.LIDAR_STALE | Fault.IMU_STALE),
        (math.nan, math.nan, Fault.LIDAR_STALE | Fault.IMU_STALE),  # never delivered
    ],
)
def test_a_device_silent_longer_than_its_limit_is_stale(
    lidar_s: float, imu_s: float, expected: Fault
) -> None:
    assert health_verdict(_seen(lidar_s=lidar_s, imu_s=imu_s), LIMITS).faults == expected


def test_the_start_up_grace_spares_only_devices_that_never_delivered() -> None:
    silent = _seen(starting=True, lidar_s=math.nan, imu_s=math.nan)
    assert health_verdict(silent, LIMITS).faults == Fault.NONE
    # one that has delivered is judged at once, grace or not
    delivered = _seen(starting=True, lidar_s=8.0, imu_s=math.nan)
    assert health_verdict(delivered, LIMITS).faults == Fault.LIDAR_STALE


def test_the_fpga_link_is_judged_in_the_grace_only_once_it_reported() -> None:
    unreported = HealthObservation(10.0, True, 9.9, 9.95, fpga_ok=False, fpga=None)
    assert health_verdict(unreported, LIMITS).faults == Fault.NONE
    after_grace = HealthObservation(10.0, False, 9.9, 9.95, fpga_ok=False, fpga=None)
    assert health_verdict(after_grace, LIMITS).faults == Fault.FPGA_LINK
    reported = _seen(starting=True, fpga_ok=False)
    assert health_verdict(reported, LIMITS).faults == Fault.FPGA_LINK


def test_fault_bits_from_the_fpga_are_a_fault() -> None:
    verdict = health_verdict(_seen(fpga=_reading(faults=0x4)), LIMITS)
    assert verdict.faults == Fault.FPGA_FAULT


@pytest.mark.parametrize(
    ("battery_v", "fault", "low"),
    [
        (7.0, Fault.NONE, False),  # at the warning level: not below it
        (6.99, Fault.NONE, True),
        (6.6, Fault.NONE, True),  # at the cutoff: low, not cut off
        (6.59, Fault.BATTERY_CUTOFF, False),
        (math.nan, Fault.NONE, False),  # no measurement: no verdict
        (math.inf, Fault.NONE, False),
        (-math.inf, Fault.NONE, False),
    ],
)
def test_the_battery_is_low_below_the_warning_and_cut_off_below_the_cutoff(
    battery_v: float, fault: Fault, low: bool
) -> None:
    verdict = health_verdict(_seen(fpga=_reading(battery_v=battery_v)), LIMITS)
    assert verdict.faults == fault
    assert verdict.battery_low is low
