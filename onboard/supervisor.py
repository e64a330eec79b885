"""The supervisor's health verdict: what the devices' freshness and the FPGA's report mean.

The service's supervisor (10 Hz, ``OnboardService._supervisor``) observes the devices and
hands the observation here; :func:`health_verdict` answers with the navigator faults it
implies and whether the battery is low, and the service applies them (``set_faults``, the
``battery_low`` event once). Pure: no clock, no I/O; times are the event loop's, in seconds.

The rules, each with its reason (the service's module docstring has the safety story):

- a LiDAR silent for more than ``lidar_stale_s``, or an IMU for more than ``imu_stale_s``, is
  stale (LIDAR_STALE, IMU_STALE): the robot is blind, or its head no longer levelled;
- an FPGA whose link is not healthy is FPGA_LINK; one reporting fault bits is FPGA_FAULT;
- a bus voltage below ``battery_cutoff_v`` is BATTERY_CUTOFF; below ``battery_warn_v`` (and
  above the cutoff) the battery is low, which is reported, not a fault;
- during the start-up grace a device that has not yet delivered is not judged (it may still be
  opening); one that has delivered is judged at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.config import ServiceConfig
from onboard.datatypes import JointReading
from onboard.navigator import Fault


@dataclass(frozen=True, slots=True)
class HealthObservation:
    """What the supervisor saw at ``now_s``.

    ``lidar_last_data_s``, ``imu_last_data_s``: loop time of each device's last data (NaN:
    none yet); ``fpga_ok``: the FPGA driver's health is ok; ``fpga``: its latest joint reading
    (None: none yet); ``starting``: within the start-up grace (``startup_grace_s``).
    """

    now_s: float
    starting: bool
    lidar_last_data_s: float
    imu_last_data_s: float
    fpga_ok: bool
    fpga: JointReading | None


@dataclass(frozen=True, slots=True)
class HealthVerdict:
    """The faults the observation implies, and whether the battery is low (not a fault)."""

    faults: Fault
    battery_low: bool


def health_verdict(seen: HealthObservation, limits: ServiceConfig) -> HealthVerdict:
    """The navigator faults of ``seen`` under ``limits`` (see the module docstring)."""
    faults = Fault.NONE
    if _stale(seen, seen.lidar_last_data_s, limits.lidar_stale_s):
        faults |= Fault.LIDAR_STALE
    if _stale(seen, seen.imu_last_data_s, limits.imu_stale_s):
        faults |= Fault.IMU_STALE
    faults |= _fpga_faults(seen)
    cutoff, low = _battery(seen.fpga, limits)
    return HealthVerdict(faults | cutoff, battery_low=low)


def _fpga_faults(seen: HealthObservation) -> Fault:
    """FPGA_LINK for an unhealthy link (in the grace only once it has reported), FPGA_FAULT
    for fault bits in its report."""
    reading = seen.fpga
    faults = Fault.NONE
    if (not seen.starting or reading is not None) and not seen.fpga_ok:
        faults |= Fault.FPGA_LINK
    if reading is not None and reading.faults:
        faults |= Fault.FPGA_FAULT
    return faults


def _battery(reading: JointReading | None, limits: ServiceConfig) -> tuple[Fault, bool]:
    """BATTERY_CUTOFF below the cutoff; low (True) from the cutoff up to the warning level;
    no verdict without a finite measurement."""
    if reading is None or not math.isfinite(reading.battery_v):
        return Fault.NONE, False
    if reading.battery_v < limits.battery_cutoff_v:
        return Fault.BATTERY_CUTOFF, False
    return Fault.NONE, reading.battery_v < limits.battery_warn_v


def _stale(seen: HealthObservation, last_data_s: float, stale_s: float) -> bool:
    """No data for more than ``stale_s`` (never any counts as none for ever), unless the
    device is still within the start-up grace without having delivered."""
    if seen.starting and not math.isfinite(last_data_s):
        return False
    last = last_data_s if math.isfinite(last_data_s) else -math.inf
    return not (seen.now_s - last <= stale_s)
