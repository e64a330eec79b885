"""An emulated WIT-motion IMU (JY901 / HWT901 class, 6-axis) on a pty (DESIGN §8).

Every ``1 / rate_hz`` simulated seconds the device writes, as ``protocol.imu`` frames, in this
order: 0x51 acceleration, 0x52 angular rate, 0x53 roll/pitch/yaw, and 0x59 quaternion if
``send_quaternion``. Each sample is made at the first physics step at or after its due time
from ``world.head_motion()`` (the ground truth of the head link), so frames are written at
physics-step instants (jitter below one step, 4.2 ms at 240 Hz).

Mounting and frames: the sensor's axes are the head's (x forward along the head, y left,
z up). Acceleration is the specific force in that frame (a - g: about (0, 0, +9.81) m/s² at
rest), angular rate the head's body rate, angles the head's ZYX roll, pitch, yaw as in
``simbackend.world`` (right-handed: positive pitch is nose-down).

Error model (seeded; every channel independent):

* white noise of ``accel_noise_std_mps2``, ``gyro_noise_std_radps``, ``angle_noise_std_rad``;
* a turn-on bias per axis drawn at power-up with ``accel_bias_std_mps2`` and
  ``gyro_bias_std_radps``, the gyro's then random-walking by
  ``gyro_bias_walk_radps_per_sqrt_s`` (rad/s per √s);
* roll and pitch are gravity-referenced (the device's fusion): noise only, no drift; yaw is
  integrated as a 6-axis device does, so it drifts with the gyro's z bias, and with
  ``yaw_reference = "power_on"`` (the device's behaviour) it starts at 0 at power-up;
  ``"world"`` reports the world yaw (plus drift) instead.

Bytes the host writes (WIT configuration commands) are read and ignored. Unplug
(``faults.unplug()``) removes the port and powers the device off; replug boots it (new turn-on
biases, yaw reference reset).
"""

from __future__ import annotations

import math
import os
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from protocol import imu as wit
from simbackend.devices.faults import FaultInjector
from simbackend.devices.serialpty import SerialPty

__all__ = ["ImuEmuParams", "ImuEmulator", "ImuWorld"]

FloatArray = npt.NDArray[np.float64]


class ImuWorld(Protocol):
    """What the IMU needs from the world (``SimWorld`` provides it): ``head_motion()``, the
    head link's ground truth as nine floats in this order: roll, pitch, yaw (rad, ZYX), the
    body rates x, y, z (rad/s, head frame) and the specific force x, y, z (m/s², head frame;
    ``simbackend.world.HeadMotion``)."""

    def head_motion(self) -> tuple[float, ...]: ...


class ImuEmuParams(BaseModel):
    """Parameters of the emulated IMU; units in the names."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    rate_hz: float = Field(default=200.0, ge=1.0, le=1000.0)
    send_quaternion: bool = False
    accel_noise_std_mps2: float = Field(default=0.05, ge=0.0, le=10.0)
    gyro_noise_std_radps: float = Field(default=0.002, ge=0.0, le=1.0)
    angle_noise_std_rad: float = Field(default=0.0017, ge=0.0, le=0.5)
    accel_bias_std_mps2: float = Field(default=0.02, ge=0.0, le=5.0)
    gyro_bias_std_radps: float = Field(default=0.002, ge=0.0, le=0.5)
    gyro_bias_walk_radps_per_sqrt_s: float = Field(default=0.0002, ge=0.0, le=0.1)
    yaw_reference: Literal["power_on", "world"] = "power_on"
    temperature_c: float = Field(default=25.0, ge=-40.0, le=85.0)
    firmware_version: int = Field(default=0x2E0C, ge=0, le=0xFFFF)


def quaternion_from_rpy(roll_rad: float, pitch_rad: float, yaw_rad: float) -> wit.Quaternion:
    """The unit quaternion (w, x, y, z) of ZYX Euler angles (rad)."""
    cr, sr = math.cos(roll_rad / 2.0), math.sin(roll_rad / 2.0)
    cp, sp = math.cos(pitch_rad / 2.0), math.sin(pitch_rad / 2.0)
    cy, sy = math.cos(yaw_rad / 2.0), math.sin(yaw_rad / 2.0)
    return wit.Quaternion(
        cr * cp * cy + sr * sp * sy,
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
    )


def _wrap(angle_rad: float) -> float:
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


class ImuEmulator:
    """The emulated IMU; the rig calls :meth:`on_step` after every physics step."""

    def __init__(
        self,
        world: ImuWorld,
        params: ImuEmuParams | None = None,
        *,
        rng: np.random.Generator,
        link_dir: str | os.PathLike[str] | None = None,
        name: str = "imu",
    ) -> None:
        self.params = params if params is not None else ImuEmuParams()
        self._world = world
        self._rng = rng
        self._pty = SerialPty(name, link_dir)
        self.faults = FaultInjector(rng, self._pty.unplug, self._replug)
        self.samples_sent = 0
        self.ignored_command_bytes = 0
        self._now_s = 0.0
        self._power_up(0.0)

    @property
    def port(self) -> str:
        """The serial port path the host opens."""
        return self._pty.port

    @property
    def gyro_bias_radps(self) -> FloatArray:
        """The gyro's current bias (x, y, z), rad/s (ground truth for tests)."""
        return np.array(self._gyro_bias, dtype=np.float64)

    def _power_up(self, now_s: float) -> None:
        p = self.params
        # Plain floats: a sample's arithmetic on three values each costs less than numpy's
        # per-call overhead (the same IEEE operations in the same order, so the same numbers).
        self._accel_bias: list[float] = self._rng.normal(0.0, p.accel_bias_std_mps2, 3).tolist()
        self._gyro_bias: list[float] = self._rng.normal(0.0, p.gyro_bias_std_radps, 3).tolist()
        self._yaw_drift_rad = 0.0
        self._yaw_origin_rad: float | None = None if p.yaw_reference == "power_on" else 0.0
        self._period_s = 1.0 / p.rate_hz
        # Standard deviations of the per-sample draws, in the order drawn: gyro bias walk,
        # gyro noise, accelerometer noise, angle noise (x, y, z each).
        self._sigmas = np.repeat(
            [
                p.gyro_bias_walk_radps_per_sqrt_s * math.sqrt(self._period_s),
                p.gyro_noise_std_radps,
                p.accel_noise_std_mps2,
                p.angle_noise_std_rad,
            ],
            3,
        )
        self._t0_s = now_s
        self._next_index = 0

    def _replug(self) -> None:
        self._pty.replug()
        self._power_up(self._now_s)

    def on_step(self, now_s: float) -> None:
        """Write the samples due up to ``now_s`` (simulated s)."""
        self._now_s = now_s
        if not self.faults.plugged:
            return
        due = self._t0_s + self._next_index * self._period_s <= now_s + 1e-12
        if not due and not self.faults.active:
            return  # nothing to send this step: spare the pty
        self.ignored_command_bytes += len(self._pty.read())
        out = bytearray()
        while self._t0_s + self._next_index * self._period_s <= now_s + 1e-12:
            self._next_index += 1
            out += self._sample()
        self._pty.write(self.faults.process(bytes(out), now_s))

    def _sample(self) -> bytes:
        p = self.params
        dt = self._period_s
        roll, pitch, yaw, *rate_true, fx, fy, fz = self._world.head_motion()
        # One call for the twelve draws: the same numbers as four normal(0, sigma, 3) calls
        # (each is sigma times the next standard normal), in the same order.
        n: list[float] = (self._rng.standard_normal(12) * self._sigmas).tolist()
        b = self._gyro_bias
        b[0] += n[0]
        b[1] += n[1]
        b[2] += n[2]
        wx, wy, wz = rate_true
        gyro = (wx + b[0] + n[3], wy + b[1] + n[4], wz + b[2] + n[5])
        ab = self._accel_bias
        accel = (fx + ab[0] + n[6], fy + ab[1] + n[7], fz + ab[2] + n[8])
        if self._yaw_origin_rad is None:
            self._yaw_origin_rad = yaw
        self._yaw_drift_rad += b[2] * dt
        roll_out = _wrap(roll + n[9])
        pitch_out = pitch + n[10]
        yaw_out = _wrap(yaw - self._yaw_origin_rad + self._yaw_drift_rad + n[11])
        data = wit.encode_sample(
            accel, gyro, (roll_out, pitch_out, yaw_out), p.temperature_c, p.firmware_version
        )
        if p.send_quaternion:
            data += wit.encode(quaternion_from_rpy(roll_out, pitch_out, yaw_out))
        self.samples_sent += 1
        return data

    def close(self) -> None:
        """Remove the port for good. Idempotent."""
        self._pty.close()
