"""Production device drivers (the asyncio shell around the device codecs in ``protocol``).

::

    RplidarDriver(LidarParams)   RPLIDAR A-series scan mode over pyserial-asyncio -> LaserScan
    WitImuDriver(ImuParams)      WIT-motion IMU frames over pyserial-asyncio   -> ImuSample
                                 (finds the sensor's baud and configures it at connect;
                                 .probe() -> ImuProbe, a look without writing)
    FpgaDriver(FpgaParams, backend=None)  the joint FPGA over pyusb            -> JointReading

Each driver satisfies one small interface (``LidarDevice``, ``ImuDevice``, ``JointBus`` in
``interfaces``): a ``run()`` coroutine the service starts in its TaskGroup (it retries with
backoff and ends only by cancellation, leaving the device safe), a ``health()`` snapshot
(``DeviceHealth`` with a ``DeviceState``), and data through a newest-wins ``Mailbox``
(LiDAR, IMU) or awaited commands (FPGA). All timing uses the running loop's clock, so the
drivers run unchanged on the simulated-time loop.
"""

from onboard.drivers.fpga import FpgaDriver, FpgaParams
from onboard.drivers.health import Backoff, DeviceHealth, DeviceState, RateMeter
from onboard.drivers.imu import ImuParams, ImuProbe, ImuProbeError, SensorSettings, WitImuDriver
from onboard.drivers.interfaces import ImuDevice, JointBus, LidarDevice
from onboard.drivers.lidar import LidarParams, RplidarDriver, revolution_to_scan
from onboard.drivers.mailbox import Mailbox

__all__ = [
    "Backoff",
    "DeviceHealth",
    "DeviceState",
    "FpgaDriver",
    "FpgaParams",
    "ImuDevice",
    "ImuParams",
    "ImuProbe",
    "ImuProbeError",
    "JointBus",
    "LidarDevice",
    "LidarParams",
    "Mailbox",
    "RateMeter",
    "RplidarDriver",
    "SensorSettings",
    "WitImuDriver",
    "revolution_to_scan",
]
