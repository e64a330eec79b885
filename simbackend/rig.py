"""The simulation rig: the world plus the three emulated devices, driven by the loop's clock.

``SimRig`` builds a :class:`simbackend.world.SimWorld` and the LiDAR, IMU and FPGA emulators
and is the :class:`simbackend.simloop.SimClockSource` of a :class:`SimEventLoop`: its events
are the physics steps (240 Hz), and each step does, in this order (DESIGN §4)::

    FPGA setpoints -> world.step() -> LiDAR slice -> IMU sample when due -> FPGA checks

so a service tick scheduled at a step's instant sees that step's data. The production
drivers open ``rig.lidar_port`` and ``rig.imu_port`` with pyserial and find the FPGA with
``usb.core.find(idVendor=..., idProduct=..., backend=rig.usb_backend)``: nothing in onboard
knows it is simulated. Use::

    with SimRig("corridor", seed=1) as rig:
        rig.run(service_main(config_for(rig)))          # a fresh SimEventLoop on the rig

or attach it to a running ``SimEventLoop`` (``simloop.current_sim_loop().attach(rig)``).

Ground truth (head pose on the floor, pitch, roll) is recorded at the first physics step at
or after each ``k / truth_rate_hz`` of simulated time and returned by :meth:`ground_truth`.
Noise comes from per-device generators spawned from ``seed`` (so changing one device's
parameters leaves the others' noise alone); the physics itself is deterministic.

The IMU starts at the factory's settings (9600 baud, 10 Hz, frames 0x51-0x54), as a new
unit does: the onboard driver brings it to its configured rate and baud at connect. Pass
``imu=ImuEmuParams.configured()`` for a unit already at 115200 baud and 200 Hz (host code
that reads the port without the driver).
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
from collections.abc import Coroutine
from dataclasses import dataclass
from types import TracebackType
from typing import Any, TypeVar

import numpy as np
import numpy.typing as npt

from simbackend import simloop
from simbackend.body import BodyParams
from simbackend.devices.faults import FaultInjector
from simbackend.devices.fpga import FpgaEmulator, FpgaEmuParams
from simbackend.devices.imu import ImuEmulator, ImuEmuParams
from simbackend.devices.lidar import LidarEmulator, LidarEmuParams
from simbackend.devices.usbbackend import SimUsbBackend
from simbackend.lidarcast import CasterName, LidarCaster, open_caster
from simbackend.scenes import Scene, load_scene
from simbackend.world import SimWorld

__all__ = ["GroundTruth", "RigFaults", "SimRig"]

T = TypeVar("T")
FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class GroundTruth:
    """Recorded ground truth, one entry per sample: ``time_s`` simulated seconds; ``x_m``,
    ``y_m``, ``yaw_rad`` the LiDAR origin on the floor and the head's heading (world frame,
    as ``SimWorld.head_pose_2d``); ``pitch_rad``, ``roll_rad`` of the head (ZYX)."""

    time_s: FloatArray
    x_m: FloatArray
    y_m: FloatArray
    yaw_rad: FloatArray
    pitch_rad: FloatArray
    roll_rad: FloatArray


@dataclass(frozen=True, slots=True)
class RigFaults:
    """The fault injectors of the three devices (see ``simbackend.devices.faults``)."""

    lidar: FaultInjector
    imu: FaultInjector
    fpga: FaultInjector


class SimRig:
    """World + emulated LiDAR, IMU and FPGA; a ``SimClockSource`` for ``SimEventLoop``.

    ``scene`` a Scene or a shipped scene name / TOML path; ``seed`` seeds the device noise
    (and the world's generator); ``body`` overrides the scene's body; ``realtime`` makes
    :meth:`run` / :meth:`new_loop` pace simulated time to the wall clock; ``link_dir`` is
    where the serial ports' symlinks go (a private temporary directory when None);
    ``lidar_caster`` names the LiDAR's ray caster (:mod:`simbackend.lidarcast`: the scene's
    exact geometry, ``"analytic"``, the default, or Bullet's, ``"bullet"``), :attr:`caster`.
    """

    def __init__(
        self,
        scene: Scene | str | os.PathLike[str],
        *,
        seed: int,
        lidar: LidarEmuParams | None = None,
        imu: ImuEmuParams | None = None,
        fpga: FpgaEmuParams | None = None,
        body: BodyParams | None = None,
        realtime: bool = False,
        truth_rate_hz: float = 50.0,
        link_dir: str | os.PathLike[str] | None = None,
        lidar_caster: CasterName = "analytic",
    ) -> None:
        if not (math.isfinite(truth_rate_hz) and truth_rate_hz > 0.0):
            raise ValueError(f"truth_rate_hz must be positive, got {truth_rate_hz!r}")
        if seed < 0:
            raise ValueError(f"seed must be >= 0, got {seed!r}")
        self.scene = scene if isinstance(scene, Scene) else load_scene(scene)
        self.seed = seed
        self.realtime = realtime
        self._closed = False
        self._own_dir = link_dir is None
        self._dir = tempfile.mkdtemp(prefix="snake-sim-") if link_dir is None else str(link_dir)
        lidar_rng, imu_rng, fpga_rng = (
            np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(3)
        )
        self.world = SimWorld(self.scene, body=body, seed=seed)
        try:
            self.caster: LidarCaster = open_caster(lidar_caster, self.world)
            if lidar is None:  # the scene's unit (the A3 unless it names another)
                lidar = LidarEmuParams(profile=self.scene.lidar_profile)
            self.lidar = LidarEmulator(self.caster, lidar, rng=lidar_rng, link_dir=self._dir)
            self.imu = ImuEmulator(self.world, imu, rng=imu_rng, link_dir=self._dir)
            self.fpga = FpgaEmulator(self.world, fpga, rng=fpga_rng)
        except BaseException:
            self.close()
            raise
        self._dt_s = self.world.dt_s
        self._truth_period_s = 1.0 / truth_rate_hz
        self._truth_index = 0
        self._truth: list[tuple[float, float, float, float, float, float]] = []
        self._record_truth()

    # -- what the host side uses -------------------------------------------------------------

    @property
    def lidar_port(self) -> str:
        """The LiDAR's serial port path (open it with pyserial)."""
        return self.lidar.port

    @property
    def imu_port(self) -> str:
        """The IMU's serial port path (open it with pyserial)."""
        return self.imu.port

    @property
    def usb_backend(self) -> SimUsbBackend:
        """The pyusb backend holding the FPGA: ``usb.core.find(..., backend=rig.usb_backend)``."""
        return self.fpga.usb_backend

    @property
    def usb_ids(self) -> tuple[int, int]:
        """The FPGA's (vendor id, product id)."""
        return self.fpga.usb_ids

    @property
    def faults(self) -> RigFaults:
        return RigFaults(self.lidar.faults, self.imu.faults, self.fpga.faults)

    @property
    def time_s(self) -> float:
        """Simulated seconds of physics done (the world's clock)."""
        return self.world.time_s

    # -- SimClockSource ----------------------------------------------------------------------

    def next_event_time(self) -> float:
        """The time (s) of the next physics step; ``inf`` once closed."""
        if self._closed:
            return math.inf
        return (self.world.step_count + 1) * self._dt_s

    def advance_to(self, time_s: float) -> None:
        """Take every physics step due at or before ``time_s`` (simulated s)."""
        while self.next_event_time() <= time_s:
            self.step()

    def step(self) -> None:
        """One physics step with the devices' work (see the module docstring)."""
        if self._closed:
            raise RuntimeError("SimRig is closed")
        now = (self.world.step_count + 1) * self._dt_s
        self.fpga.before_step(now)
        self.world.step()
        self.lidar.on_step(now)
        self.imu.on_step(now)
        self.fpga.after_step(now)
        if now >= self._truth_index * self._truth_period_s - 1e-9:
            self._record_truth()

    # -- running it --------------------------------------------------------------------------

    def new_loop(self) -> simloop.SimEventLoop:
        """A fresh SimEventLoop driving this rig (real-time paced if ``realtime``)."""
        return simloop.SimEventLoop(self, start_time_s=self.time_s, realtime=self.realtime)

    def run(self, main: Coroutine[Any, Any, T]) -> T:
        """Run ``main`` on a fresh SimEventLoop attached to this rig; return its result."""
        return simloop.run(main, source=self, start_time_s=self.time_s, realtime=self.realtime)

    # -- ground truth ------------------------------------------------------------------------

    def _record_truth(self) -> None:
        now = self.world.time_s
        while self._truth_index * self._truth_period_s <= now + 1e-9:
            self._truth_index += 1
        pose = self.world.head_pose_2d()
        roll, pitch, _ = (float(v) for v in self.world.head_state().rpy_rad)
        self._truth.append((self.world.time_s, pose.x_m, pose.y_m, pose.yaw_rad, pitch, roll))

    def ground_truth(self) -> GroundTruth:
        """Everything recorded so far (the first sample is at t = 0)."""
        arr = np.asarray(self._truth, dtype=np.float64).reshape(-1, 6)
        return GroundTruth(*(arr[:, i].copy() for i in range(6)))

    # -- lifetime ----------------------------------------------------------------------------

    def close(self) -> None:
        """Close the devices' ports and the world; idempotent. A loop still attached sees no
        further events."""
        if self._closed:
            return
        self._closed = True
        for device in (getattr(self, "lidar", None), getattr(self, "imu", None)):
            if device is not None:
                device.close()
        self.world.close()
        if self._own_dir:
            shutil.rmtree(self._dir, ignore_errors=True)

    def __enter__(self) -> SimRig:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
