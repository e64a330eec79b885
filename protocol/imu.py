"""WIT-motion IMU serial frames (JY901 / HWT901 class, 115200 baud).

Public API::

    Acceleration(ax_mps2, ay_mps2, az_mps2, temperature_c)     frame type 0x51
    AngularRate(wx_radps, wy_radps, wz_radps, temperature_c)   frame type 0x52
    Angles(roll_rad, pitch_rad, yaw_rad, temperature_c)        frame type 0x53
    Quaternion(w, x, y, z)                                     frame type 0x59
    ImuFrame                  the union of the four
    encode(frame) -> bytes    one 11-byte frame; values are clamped to the int16 range
    encode_sample(accel, rate, angles, temperature_c) -> bytes
                              a 6-axis device's three frames of one sample (0x51, 0x52,
                              0x53), the same bytes as encode() of each
    FrameDecoder().feed(data) -> list[ImuFrame]
        counters: frames, dropped_bytes, bad_checksums, unknown_types

Byte layout of every frame (11 bytes, integers little-endian)::

    offset  type    content
    0       u8      0x55 (sync)
    1       u8      frame type TT
    2       int16   word 0
    4       int16   word 1
    6       int16   word 2
    8       int16   word 3
    10      u8      checksum = sum of bytes 0..9 & 0xFF

    TT    words 0..2                         word 3
    0x51  acceleration x, y, z  * 16 g / 32768       temperature * 100 (°C)
    0x52  angular rate x, y, z  * 2000 °/s / 32768   temperature * 100 (°C)
    0x53  roll, pitch, yaw      * 180° / 32768       temperature * 100 (°C) on most firmware
                                                     (some firmware puts its version there)
    0x59  quaternion w, x, y, z * 1 / 32768 (all four words)

The axes and Euler angles are those of the sensor's own body frame as the device reports them;
mapping them to the robot's frame is the driver's business. At the API, acceleration is in m/s²
(1 g = 9.80665 m/s²), angular rate in rad/s, angles in radians, temperature in °C.

The decoder accepts data split at any byte boundary, skips garbage up to the next 0x55, drops a
frame whose checksum is wrong (only its sync byte is discarded, so a real frame starting inside
it is still found), skips frames of other types with a valid checksum (counted in
``unknown_types``) and never raises.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

__all__ = [
    "FRAME_LENGTH",
    "STANDARD_GRAVITY_MPS2",
    "SYNC",
    "Acceleration",
    "Angles",
    "AngularRate",
    "FrameDecoder",
    "ImuFrame",
    "Quaternion",
    "encode",
    "encode_sample",
]

SYNC = 0x55
FRAME_LENGTH = 11
STANDARD_GRAVITY_MPS2 = 9.80665

TYPE_ACCELERATION = 0x51
TYPE_ANGULAR_RATE = 0x52
TYPE_ANGLES = 0x53
TYPE_QUATERNION = 0x59

# SI value of one least significant bit of each word kind.
_ACCEL_LSB_MPS2 = 16.0 * STANDARD_GRAVITY_MPS2 / 32768.0
_RATE_LSB_RADPS = math.radians(2000.0) / 32768.0
_ANGLE_LSB_RAD = math.pi / 32768.0
_QUAT_LSB = 1.0 / 32768.0
_TEMPERATURE_LSB_C = 0.01

_WORDS = struct.Struct("<4h")
_BODY = struct.Struct("<BB4h")  # sync, type, words: the frame without its checksum
_CHECKSUM_BYTES = [bytes((i,)) for i in range(256)]
_INT16_MIN = -32768
_INT16_MAX = 32767


@dataclass(frozen=True, slots=True)
class Acceleration:
    """Linear acceleration in the sensor frame, m/s² (gravity included); temperature in °C."""

    ax_mps2: float
    ay_mps2: float
    az_mps2: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class AngularRate:
    """Angular rate about the sensor's x, y, z axes, rad/s; temperature in °C."""

    wx_radps: float
    wy_radps: float
    wz_radps: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class Angles:
    """Roll, pitch, yaw as the device reports them, radians in [-π, π).

    ``temperature_c`` is the fourth word / 100; firmware that reports its version there gives
    that number / 100 instead.
    """

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    temperature_c: float


@dataclass(frozen=True, slots=True)
class Quaternion:
    """Orientation quaternion (scalar first), dimensionless, each component in [-1, 1)."""

    w: float
    x: float
    y: float
    z: float


ImuFrame = Acceleration | AngularRate | Angles | Quaternion


def _quantise(value: float, lsb: float) -> int:
    """The int16 word nearest ``value / lsb``, clamped; NaN becomes 0."""
    if math.isnan(value):
        return 0
    scaled = value / lsb
    if scaled >= _INT16_MAX:
        return _INT16_MAX
    if scaled <= _INT16_MIN:
        return _INT16_MIN
    return round(scaled)


def _frame(frame_type: int, words: tuple[int, int, int, int]) -> bytes:
    body = _BODY.pack(SYNC, frame_type, *words)
    return body + _CHECKSUM_BYTES[sum(body) & 0xFF]


def _vector_frame(frame_type: int, x: float, y: float, z: float, lsb: float, word3: int) -> bytes:
    """A frame of three quantised components and a fourth word (the temperature's)."""
    return _frame(frame_type, (_quantise(x, lsb), _quantise(y, lsb), _quantise(z, lsb), word3))


def encode(frame: ImuFrame) -> bytes:
    """Encode one frame as the device sends it (11 bytes).

    Values outside a word's range are clamped to it and NaN is sent as 0, so this never raises
    for a float input.
    """
    if isinstance(frame, Quaternion):
        return _frame(
            TYPE_QUATERNION,
            (
                _quantise(frame.w, _QUAT_LSB),
                _quantise(frame.x, _QUAT_LSB),
                _quantise(frame.y, _QUAT_LSB),
                _quantise(frame.z, _QUAT_LSB),
            ),
        )
    t = _quantise(frame.temperature_c, _TEMPERATURE_LSB_C)
    if isinstance(frame, Acceleration):
        return _vector_frame(
            TYPE_ACCELERATION, frame.ax_mps2, frame.ay_mps2, frame.az_mps2, _ACCEL_LSB_MPS2, t
        )
    if isinstance(frame, AngularRate):
        return _vector_frame(
            TYPE_ANGULAR_RATE, frame.wx_radps, frame.wy_radps, frame.wz_radps, _RATE_LSB_RADPS, t
        )
    return _vector_frame(
        TYPE_ANGLES, frame.roll_rad, frame.pitch_rad, frame.yaw_rad, _ANGLE_LSB_RAD, t
    )


def encode_sample(
    accel_mps2: tuple[float, float, float],
    rate_radps: tuple[float, float, float],
    angles_rad: tuple[float, float, float],
    temperature_c: float,
) -> bytes:
    """The three frames a 6-axis device sends per sample, in its order: acceleration (x, y,
    z), angular rate (x, y, z), roll, pitch and yaw, each with ``temperature_c`` (33 bytes).

    The same bytes as ``encode`` of an ``Acceleration``, an ``AngularRate`` and an
    ``Angles``, without building them: an emulated device sends 200 of these a second.
    """
    t = _quantise(temperature_c, _TEMPERATURE_LSB_C)
    return (
        _vector_frame(TYPE_ACCELERATION, *accel_mps2, _ACCEL_LSB_MPS2, t)
        + _vector_frame(TYPE_ANGULAR_RATE, *rate_radps, _RATE_LSB_RADPS, t)
        + _vector_frame(TYPE_ANGLES, *angles_rad, _ANGLE_LSB_RAD, t)
    )


def _parse(frame_type: int, w0: int, w1: int, w2: int, w3: int) -> ImuFrame | None:
    if frame_type == TYPE_ACCELERATION:
        return Acceleration(
            w0 * _ACCEL_LSB_MPS2,
            w1 * _ACCEL_LSB_MPS2,
            w2 * _ACCEL_LSB_MPS2,
            w3 * _TEMPERATURE_LSB_C,
        )
    if frame_type == TYPE_ANGULAR_RATE:
        return AngularRate(
            w0 * _RATE_LSB_RADPS,
            w1 * _RATE_LSB_RADPS,
            w2 * _RATE_LSB_RADPS,
            w3 * _TEMPERATURE_LSB_C,
        )
    if frame_type == TYPE_ANGLES:
        return Angles(
            w0 * _ANGLE_LSB_RAD, w1 * _ANGLE_LSB_RAD, w2 * _ANGLE_LSB_RAD, w3 * _TEMPERATURE_LSB_C
        )
    if frame_type == TYPE_QUATERNION:
        return Quaternion(w0 * _QUAT_LSB, w1 * _QUAT_LSB, w2 * _QUAT_LSB, w3 * _QUAT_LSB)
    return None


class FrameDecoder:
    """Incremental decoder of a WIT-motion byte stream.

    Counters (monotonic, public): ``frames`` decoded, ``dropped_bytes`` discarded while
    searching for a frame (garbage and the sync bytes of frames with a bad checksum),
    ``bad_checksums``, ``unknown_types`` (frames with a valid checksum of a type this module
    does not decode; their 11 bytes are skipped, not counted as dropped).
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.frames = 0
        self.dropped_bytes = 0
        self.bad_checksums = 0
        self.unknown_types = 0

    def feed(self, data: bytes) -> list[ImuFrame]:
        """Add received bytes; return the frames completed by them, in stream order."""
        buffer = self._buffer
        buffer += data
        out: list[ImuFrame] = []
        pos = 0
        end = len(buffer)
        while True:
            start = buffer.find(SYNC, pos)
            if start < 0:
                self.dropped_bytes += end - pos
                pos = end
                break
            self.dropped_bytes += start - pos
            pos = start
            if end - pos < FRAME_LENGTH:
                break
            if sum(buffer[pos : pos + 10]) & 0xFF != buffer[pos + 10]:
                self.bad_checksums += 1
                self.dropped_bytes += 1
                pos += 1
                continue
            w0, w1, w2, w3 = _WORDS.unpack_from(buffer, pos + 2)
            frame = _parse(buffer[pos + 1], w0, w1, w2, w3)
            if frame is None:
                self.unknown_types += 1
            else:
                out.append(frame)
                self.frames += 1
            pos += FRAME_LENGTH
        del buffer[:pos]
        return out
