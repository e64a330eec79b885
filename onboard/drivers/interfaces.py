"""The small interfaces the service sees, one per device kind.

The service holds a ``LidarDevice``, an ``ImuDevice`` and a ``JointBus`` and never cares what is
behind them (the RPLIDAR, WIT and FPGA drivers in this package, over a real or a simulated
transport). Each driver's ``run()`` is a long-running coroutine the service starts in its
``TaskGroup``: it opens the device, streams, detects failures and retries with backoff, and
returns only by cancellation (re-raised after leaving the device safe). ``health()`` is cheap
and never raises.

Data delivery (chosen once for all drivers): a ``Mailbox`` -- a bounded asyncio queue where
the newest item wins (the oldest is dropped and counted when the consumer falls behind) --
plus ``Mailbox.latest`` for consumers that only want the current value.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol, runtime_checkable

from onboard.datatypes import ImuSample, JointReading, LaserScan
from onboard.drivers.health import DeviceHealth
from onboard.drivers.mailbox import Mailbox

RawTap = Callable[[str, bytes], None]
"""A driver's ``raw_tap``: called with ``"rx"`` or ``"tx"`` and the bytes, as they pass (the
flight recorder's raw device channels); None: nobody listens."""


@runtime_checkable
class LidarDevice(Protocol):
    """A 2D LiDAR that delivers one ``LaserScan`` per revolution (laser frame, loop time)."""

    raw_tap: RawTap | None

    @property
    def scans(self) -> Mailbox[LaserScan]: ...

    async def run(self) -> None: ...

    def health(self) -> DeviceHealth: ...


@runtime_checkable
class ImuDevice(Protocol):
    """An IMU that delivers timestamped ``ImuSample`` s of the head (loop time)."""

    raw_tap: RawTap | None

    @property
    def samples(self) -> Mailbox[ImuSample]: ...

    async def run(self) -> None: ...

    def health(self) -> DeviceHealth: ...


@runtime_checkable
class JointBus(Protocol):
    """The joint controller (the FPGA): joint targets out, measured joint state in.

    Commands return the joint state the device answered with, or ``None`` when the device is
    not available (unplugged, not answering); they never raise for a device failure, which
    shows in ``health()`` instead. Angles in radians, joint 1 (the neck) first.
    """

    raw_tap: RawTap | None

    @property
    def latest(self) -> JointReading | None: ...

    @property
    def connected(self) -> bool:
        """True while a session with the device is open (its first reading may be pending)."""
        ...

    async def run(self) -> None: ...

    def health(self) -> DeviceHealth: ...

    async def send_targets(
        self, angles_rad: Sequence[float], interpolation_s: float
    ) -> JointReading | None: ...

    async def estop(self) -> JointReading | None: ...

    async def clear_fault(self) -> JointReading | None: ...

    async def set_gains(
        self, kp: float, kd: float, torque_limit_nm: float
    ) -> JointReading | None: ...
