"""An emulated WIT-motion IMU (JY901 / HWT901 class, 6-axis) on a paced pty (DESIGN §8).

The unit powers up from its flash: by default the factory settings, 9600 baud, 10 Hz,
frames 0x51-0x54 (``ImuEmuParams.configured()`` starts it at 115200 baud, 200 Hz, 0x51-0x53
instead, for tests that do not care). Every output period it writes one cycle of the frames
its RSW register enables, in ascending type order (0x50 time, 0x51 acceleration, 0x52
angular rate, 0x53 roll/pitch/yaw with the firmware version word, 0x54 magnetic field,
0x59 quaternion; the ports, pressure, GPS and GSA frames of units that have them are
zeros here). Each cycle is made at the first physics step at or after its due time from
``world.head_motion()`` (the ground truth of the head link), so frames are written at
physics-step instants (jitter below one step, 4.2 ms at 240 Hz).

The link is paced at the unit's current baud (``SerialPty``: 8N1, baud/10 bytes a second)
behind an output buffer of ``output_buffer_bytes``. A cycle goes into the buffer whole or
not at all (``cycles_skipped``), leaving room for one 0x5F answer: the firmware keeps its
sensor fusion running and drops the output it has no room for, so a rate the baud cannot
carry (200 Hz of 44-byte cycles need 8,800 B/s; 9600 baud carries 960) reaches the host as
whole frames at what the line carries (21 cycles a second there), never as torn frames.
WIT does not publish its firmware's buffer; this model keeps the stream whole and its
latency bounded (256 bytes: 0.27 s at 9600 baud).

Configuration, as WIT's standard protocol and SDK define it (``protocol.imu``):

* ``FF AA 27 reg 00`` reads registers reg..reg+3: answered at once with a 0x5F frame (no
  unlock needed, as WIT's SDK reads). Registers that hold live data (acceleration, rates,
  angles, magnetic field, quaternion) give the last cycle's words.
* ``FF AA 69 88 B5`` unlocks writes for 10 s ("the serial port sending command must be
  completed within 10 s, otherwise it will be automatically locked"); any other write while
  locked is ignored (``refused_writes``), as the device ignores it, without an answer.
* RSW (0x02) takes effect from the next cycle; RRATE (0x03) at once (the next cycle one new
  period later); BAUD (0x04) switches the UART at once, after that command (WIT's examples
  reopen the host port right after sending it); unknown codes are ignored.
* SAVE (0x00) = 0 stores the settings in flash; 1 restores and stores the factory settings
  (the baud too, at once); 0xFF restarts the unit from flash. Settings not saved are lost
  at a power cycle (``faults.unplug()`` / ``faults.replug()``: the unit boots from flash,
  with new turn-on biases and yaw reference) and at a restart.

Mounting and frames: the sensor's axes are the head's (x forward along the head, y left,
z up). Acceleration is the specific force in that frame (a - g: about (0, 0, +9.81) m/s² at
rest), angular rate the head's body rate, angles the head's ZYX roll, pitch, yaw as in
``simbackend.world`` (right-handed: positive pitch is nose-down). The magnetic field is a
fixed world field (``magnetic_field_world_mg``) in the sensor frame, milligauss.

Error model (seeded; every channel independent):

* white noise of ``accel_noise_std_mps2``, ``gyro_noise_std_radps``, ``angle_noise_std_rad``;
* a turn-on bias per axis drawn at power-up with ``accel_bias_std_mps2`` and
  ``gyro_bias_std_radps``, the gyro's then random-walking by
  ``gyro_bias_walk_radps_per_sqrt_s`` (rad/s per √s);
* roll and pitch are gravity-referenced (the device's fusion): noise only, no drift; yaw is
  integrated as a 6-axis device does, so it drifts with the gyro's z bias, and with
  ``yaw_reference = "power_on"`` (the device's behaviour) it starts at 0 at power-up;
  ``"world"`` reports the world yaw (plus drift) instead.
"""

from __future__ import annotations

import math
import os
import struct
from typing import Literal, Protocol

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, field_validator

from protocol import imu as wit
from simbackend.devices.faults import FaultInjector
from simbackend.devices.serialpty import SerialPty

__all__ = ["ImuEmuParams", "ImuEmulator", "ImuWorld"]

FloatArray = npt.NDArray[np.float64]

UNLOCK_WINDOW_S = 10.0

# Live-data registers (WIT's REG.h) by frame type: the first register its words go to, how
# many words, and where its fourth word goes (None: nowhere).
_LIVE_REGISTERS: dict[int, tuple[int, int, int | None]] = {
    0x50: (0x30, 4, None),  # YYMM, DDHH, MMSS, MS
    0x51: (0x34, 3, 0x40),  # AX, AY, AZ; TEMP
    0x52: (0x37, 3, None),  # GX, GY, GZ
    0x53: (0x3D, 3, None),  # Roll, Pitch, Yaw (the version word is VERSION's own)
    0x54: (0x3A, 3, None),  # HX, HY, HZ
    0x59: (0x51, 4, None),  # q0..q3
}
_WORDS = struct.Struct("<4h")
_SIX_AXIS = wit.Content.ACC | wit.Content.GYRO | wit.Content.ANGLE
_MAG_LSB_MG = 1.0


class ImuWorld(Protocol):
    """What the IMU needs from the world (``SimWorld`` provides it): ``head_motion()``, the
    head link's ground truth as nine floats in this order: roll, pitch, yaw (rad, ZYX), the
    body rates x, y, z (rad/s, head frame) and the specific force x, y, z (m/s², head frame;
    ``simbackend.world.HeadMotion``)."""

    def head_motion(self) -> tuple[float, ...]: ...


class ImuEmuParams(BaseModel):
    """Parameters of the emulated IMU; units in the names.

    ``baud``, ``rate_hz`` and ``content`` (RSW bits) are the settings in the unit's flash
    when the simulation starts (the factory's by default); ``firmware_version`` is the word
    it reports in every 0x53 frame and in register VERSION (0x2E).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    baud: int = wit.FACTORY_BAUD
    rate_hz: float = wit.FACTORY_RATE_HZ
    content: int = Field(default=int(wit.FACTORY_CONTENT), ge=0, le=0x7FF)
    firmware_version: int = Field(default=0x2E0C, ge=0, le=0xFFFF)
    output_buffer_bytes: int = Field(default=256, ge=11, le=65536)
    accel_noise_std_mps2: float = Field(default=0.05, ge=0.0, le=10.0)
    gyro_noise_std_radps: float = Field(default=0.002, ge=0.0, le=1.0)
    angle_noise_std_rad: float = Field(default=0.0017, ge=0.0, le=0.5)
    accel_bias_std_mps2: float = Field(default=0.02, ge=0.0, le=5.0)
    gyro_bias_std_radps: float = Field(default=0.002, ge=0.0, le=0.5)
    gyro_bias_walk_radps_per_sqrt_s: float = Field(default=0.0002, ge=0.0, le=0.1)
    yaw_reference: Literal["power_on", "world"] = "power_on"
    temperature_c: float = Field(default=25.0, ge=-40.0, le=85.0)
    magnetic_field_world_mg: tuple[float, float, float] = (200.0, 0.0, -450.0)

    @field_validator("baud")
    @classmethod
    def _wit_baud(cls, v: int) -> int:
        wit.baud_code(v)
        return v

    @field_validator("rate_hz")
    @classmethod
    def _wit_rate(cls, v: float) -> float:
        wit.rate_code(v)
        return float(v)

    @classmethod
    def configured(cls, **changes: object) -> ImuEmuParams:
        """A unit already brought to what the onboard driver asks by default: 115200 baud,
        200 Hz, frames 0x51-0x53 (``changes`` override any field)."""
        fields: dict[str, object] = {"baud": 115200, "rate_hz": 200.0, "content": int(_SIX_AXIS)}
        fields.update(changes)
        return cls.model_validate(fields)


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


def _factory_registers(version: int) -> list[int]:
    regs = [0] * wit.REGISTER_COUNT
    regs[wit.REG_RSW] = int(wit.FACTORY_CONTENT)
    regs[wit.REG_RRATE] = wit.RATE_CODES[wit.FACTORY_RATE_HZ]
    regs[wit.REG_BAUD] = wit.BAUD_CODES[wit.FACTORY_BAUD]
    regs[wit.REG_VERSION] = version
    return regs


class ImuEmulator:
    """The emulated IMU; the rig calls :meth:`on_step` after every physics step.

    Counters (public): ``samples_sent`` (cycles written), ``cycles_skipped`` (no room in the
    output buffer), ``register_writes`` (accepted), ``refused_writes`` (while locked),
    ``saves`` (flash writes), ``register_reads``, ``power_ups``.
    """

    def __init__(
        self,
        world: ImuWorld,
        params: ImuEmuParams | None = None,
        *,
        rng: np.random.Generator,
        link_dir: str | os.PathLike[str] | None = None,
        name: str = "imu",
    ) -> None:
        self.params = p = params if params is not None else ImuEmuParams()
        self._world = world
        self._rng = rng
        self._pty = SerialPty(name, link_dir, baud=p.baud, tx_buffer_bytes=p.output_buffer_bytes)
        self.faults = FaultInjector(rng, self._pty.unplug, self._replug)
        # The unit's flash: what it powers up with.
        self._flash = _factory_registers(p.firmware_version)
        self._flash[wit.REG_RSW] = p.content
        self._flash[wit.REG_RRATE] = wit.RATE_CODES[p.rate_hz]
        self._flash[wit.REG_BAUD] = wit.BAUD_CODES[p.baud]
        self.samples_sent = 0
        self.cycles_skipped = 0
        self.register_writes = 0
        self.refused_writes = 0
        self.saves = 0
        self.register_reads = 0
        self.power_ups = 0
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

    @property
    def baud(self) -> int:
        """The UART's current baud rate."""
        return wit.baud_of(self._regs[wit.REG_BAUD]) or wit.FACTORY_BAUD

    @property
    def rate_code(self) -> int:
        """The current RRATE code (``protocol.imu.RATE_CODES``)."""
        return self._regs[wit.REG_RRATE]

    @property
    def content(self) -> wit.Content:
        """The current RSW bits."""
        return wit.Content(self._regs[wit.REG_RSW] & 0x7FF)

    @property
    def saved(self) -> tuple[int, float | None, wit.Content]:
        """The flash's (baud, rate Hz, content): what the next power-up starts with."""
        f = self._flash
        return (
            wit.baud_of(f[wit.REG_BAUD]) or wit.FACTORY_BAUD,
            wit.rate_hz_of(f[wit.REG_RRATE]),
            wit.Content(f[wit.REG_RSW] & 0x7FF),
        )

    @property
    def overflow_bytes(self) -> int:
        """Bytes the paced link dropped (0 unless a fault or the host broke the pacing)."""
        return self._pty.overflow_bytes

    def _power_up(self, now_s: float) -> None:
        p = self.params
        self.power_ups += 1
        self._regs = list(self._flash)
        self._pty.device_baud = self.baud
        self._commands = wit.CommandDecoder()
        self._unlocked_until_s = -math.inf
        self._last_cycle = b""
        self._powered_at_s = now_s
        # Plain floats: a sample's arithmetic on three values each costs less than numpy's
        # per-call overhead (the same IEEE operations in the same order, so the same numbers).
        self._accel_bias: list[float] = self._rng.normal(0.0, p.accel_bias_std_mps2, 3).tolist()
        self._gyro_bias: list[float] = self._rng.normal(0.0, p.gyro_bias_std_radps, 3).tolist()
        self._yaw_drift_rad = 0.0
        self._yaw_origin_rad: float | None = None if p.yaw_reference == "power_on" else 0.0
        self._set_schedule(now_s, first_index=0)

    def _set_schedule(self, now_s: float, first_index: int) -> None:
        """Output periods from RRATE, anchored at ``now_s``; the first cycle is
        ``first_index`` periods later ('once': one cycle at the next step)."""
        p = self.params
        code = self._regs[wit.REG_RRATE]
        rate = wit.rate_hz_of(code)
        self._once = code == wit.RATE_ONCE
        self._period_s = 1.0 / rate if rate is not None else math.inf
        dt = self._period_s if rate is not None else 0.1
        # Standard deviations of the per-sample draws, in the order drawn: gyro bias walk,
        # gyro noise, accelerometer noise, angle noise (x, y, z each).
        self._sigmas = np.repeat(
            [
                p.gyro_bias_walk_radps_per_sqrt_s * math.sqrt(dt),
                p.gyro_noise_std_radps,
                p.accel_noise_std_mps2,
                p.angle_noise_std_rad,
            ],
            3,
        )
        self._t0_s = now_s
        self._next_index = first_index

    def _replug(self) -> None:
        self._pty.replug()
        self._power_up(self._now_s)

    def on_step(self, now_s: float) -> None:
        """Take the host's commands and write the cycles due up to ``now_s`` (simulated s)."""
        self._now_s = now_s
        if not self.faults.plugged:
            return
        pty = self._pty
        out = bytearray()
        received = pty.read(now_s)
        if received:
            for command in self._commands.feed(received):
                self._command(command, now_s, out)
        # a cycle leaves room for one command answer, so reads are answered at any load
        room = self.params.output_buffer_bytes - wit.FRAME_LENGTH - pty.tx_pending
        if self._once:
            self._once = False
            self._next_index = 1
            self._cycle(out, room)
        while self._t0_s + self._next_index * self._period_s <= now_s + 1e-12:
            self._next_index += 1
            self._cycle(out, room)
        if out or self.faults.active:
            pty.write(self.faults.process(bytes(out), now_s), now_s)
        elif pty.tx_pending:
            pty.pump(now_s)

    def _cycle(self, out: bytearray, room: int) -> None:
        """One output cycle, appended to ``out`` if the ``room`` left in the output buffer at
        this step holds ``out`` and all of it (else skipped)."""
        data = self._sample()
        if len(out) + len(data) > room:
            self.cycles_skipped += 1
            return
        out += data
        self.samples_sent += 1

    # -- commands ------------------------------------------------------------------------------

    def _command(self, command: wit.Command, now_s: float, out: bytearray) -> None:
        reg, value = command.register, command.value
        if reg == wit.REG_READADDR:
            self.register_reads += 1
            answer = wit.encode(wit.RegisterValues(self._read4(value)))
            if self._pty.tx_pending + len(out) + len(answer) <= self.params.output_buffer_bytes:
                out += answer
            return
        if reg == wit.REG_KEY:
            if value == wit.KEY_UNLOCK:
                self._unlocked_until_s = now_s + UNLOCK_WINDOW_S
            return
        if now_s > self._unlocked_until_s:
            self.refused_writes += 1
            return
        if reg == wit.REG_SAVE:
            self._save(value, now_s)
            return
        if reg >= wit.REGISTER_COUNT or reg == wit.REG_VERSION:
            return  # read-only or no such register: nothing happens
        if reg == wit.REG_RRATE and not 1 <= value <= wit.RATE_NONE:
            return
        if reg == wit.REG_BAUD and wit.baud_of(value) is None:
            return
        self._regs[reg] = value
        self.register_writes += 1
        if reg == wit.REG_RRATE:
            self._set_schedule(now_s, first_index=1)
        elif reg == wit.REG_BAUD:
            self._pty.device_baud = self.baud

    def _save(self, value: int, now_s: float) -> None:
        if value == wit.SAVE_PARAMS:
            self._flash = list(self._regs)
            self.saves += 1
        elif value == wit.SAVE_DEFAULTS:
            self._regs = _factory_registers(self.params.firmware_version)
            self._flash = list(self._regs)
            self.saves += 1
            self._pty.device_baud = self.baud
            self._set_schedule(now_s, first_index=1)
        elif value == wit.SAVE_REBOOT:
            self._power_up(now_s)

    def _read4(self, first: int) -> tuple[int, int, int, int]:
        regs = list(self._regs)
        cycle = self._last_cycle
        for i in range(0, len(cycle) - wit.FRAME_LENGTH + 1, wit.FRAME_LENGTH):
            live = _LIVE_REGISTERS.get(cycle[i + 1])
            if live is None:
                continue
            start, count, fourth = live
            words = _WORDS.unpack_from(cycle, i + 2)
            for k in range(count):
                regs[start + k] = words[k] & 0xFFFF
            if fourth is not None:
                regs[fourth] = words[3] & 0xFFFF
        values = [regs[r] if r < wit.REGISTER_COUNT else 0 for r in range(first, first + 4)]
        return (values[0], values[1], values[2], values[3])

    # -- one output cycle ----------------------------------------------------------------------

    def _sample(self) -> bytes:
        p = self.params
        dt = self._period_s if math.isfinite(self._period_s) else 0.0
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
        rpy = (
            _wrap(roll + n[9]),
            pitch + n[10],
            _wrap(yaw - self._yaw_origin_rad + self._yaw_drift_rad + n[11]),
        )
        content = self._regs[wit.REG_RSW]
        version = self._regs[wit.REG_VERSION]
        if content & 0x7FF == _SIX_AXIS:
            data = wit.encode_sample(accel, gyro, rpy, p.temperature_c, version)
        else:
            data = self._frames(content, accel, gyro, rpy, version)
        self._last_cycle = data
        return data

    def _frames(
        self,
        content: int,
        accel: tuple[float, float, float],
        gyro: tuple[float, float, float],
        rpy: tuple[float, float, float],
        version: int,
    ) -> bytes:
        """The frames of one cycle for any RSW, in ascending type order."""
        t = self.params.temperature_c
        out = bytearray()
        for bit in range(11):
            if not content & (1 << bit):
                continue
            kind = 0x50 + bit
            if kind == 0x50:
                out += wit.encode_words(kind, self._chip_time())
            elif kind == 0x51:
                out += wit.encode(wit.Acceleration(*accel, t))
            elif kind == 0x52:
                out += wit.encode(wit.AngularRate(*gyro, t))
            elif kind == 0x53:
                out += wit.encode(wit.Angles(*rpy, version))
            elif kind == 0x54:
                hx, hy, hz = self._magnetic_field(rpy)
                out += wit.encode_words(kind, (hx, hy, hz, round(t * 100.0)))
            elif kind == 0x59:
                out += wit.encode(quaternion_from_rpy(*rpy))
            else:
                out += wit.encode_words(kind, (0, 0, 0, 0))
        return bytes(out)

    def _chip_time(self) -> tuple[int, int, int, int]:
        """The unit's clock (it starts at 2000-01-01 00:00 at power-up, as an unset RTC)."""
        ms_total = max(0, round((self._now_s - self._powered_at_s) * 1000.0))
        s_total, ms = divmod(ms_total, 1000)
        m_total, second = divmod(s_total, 60)
        h_total, minute = divmod(m_total, 60)
        hour = h_total % 24
        day = 1 + h_total // 24 % 28
        year, month = 0, 1
        return (year | month << 8, day | hour << 8, minute | second << 8, ms)

    def _magnetic_field(self, rpy: tuple[float, float, float]) -> tuple[int, int, int]:
        """The world field (mG) in the sensor frame: R(yaw, pitch, roll)ᵀ · m, rounded."""
        mx, my, mz = self.params.magnetic_field_world_mg
        cr, sr = math.cos(rpy[0]), math.sin(rpy[0])
        cp, sp = math.cos(rpy[1]), math.sin(rpy[1])
        cy, sy = math.cos(rpy[2]), math.sin(rpy[2])
        # world -> yaw-aligned -> pitched -> rolled (ZYX)
        x1, y1 = cy * mx + sy * my, -sy * mx + cy * my
        x2, z2 = cp * x1 - sp * mz, sp * x1 + cp * mz
        y3, z3 = cr * y1 + sr * z2, -sr * y1 + cr * z2
        return (round(x2 / _MAG_LSB_MG), round(y3 / _MAG_LSB_MG), round(z3 / _MAG_LSB_MG))

    def close(self) -> None:
        """Remove the port for good. Idempotent."""
        self._pty.close()
