"""WIT-motion IMU serial protocol (JY901 / HWT901 class, WIT standard protocol).

Public API::

    Acceleration(ax_mps2, ay_mps2, az_mps2, temperature_c)     frame type 0x51
    AngularRate(wx_radps, wy_radps, wz_radps, temperature_c)   frame type 0x52
    Angles(roll_rad, pitch_rad, yaw_rad, version)              frame type 0x53
    Quaternion(w, x, y, z)                                     frame type 0x59
    RegisterValues(words)                                      frame type 0x5F (read answer)
    ImuFrame                  the union of the five
    encode(frame) -> bytes    one 11-byte frame; values are clamped to the int16 range
    encode_words(frame_type, words) -> bytes
                              any 11-byte frame from its four raw words
    encode_sample(accel, rate, angles, temperature_c, version) -> bytes
                              a 6-axis device's three frames of one sample (0x51, 0x52,
                              0x53), the same bytes as encode() of each
    FrameDecoder().feed(data) -> list[ImuFrame]
        counters: frames, dropped_bytes, bad_checksums, unknown_types

Configuration commands (host -> device, 5 bytes ``FF AA reg lo hi``, value little-endian)::

    encode_write(register, value)   any register write
    encode_unlock()                 FF AA 69 88 B5  (KEY = 0xB588; writes are refused
                                                     without it, and it lapses after 10 s)
    encode_save()                   FF AA 00 00 00  (SAVE = 0: RAM settings to flash)
    encode_set_content(content)     FF AA 02 lo hi  (RSW: which frames each cycle)
    encode_set_rate(rate_hz)        FF AA 03 code 00 (RRATE)
    encode_set_baud(baud)           FF AA 04 code 00 (BAUD; the device switches at once)
    encode_read(register)           FF AA 27 reg 00 (answered by a 0x5F frame holding the
                                                     four registers from ``register`` on)
    Content                         the RSW bits (an IntFlag); FACTORY_CONTENT = 0x1E
    RATE_CODES, BAUD_CODES          WIT's RRATE and BAUD codes; rate_hz_of(code),
                                    baud_of(code) the other way (None if not a rate)
    CommandDecoder().feed(data) -> list[Command]   the device side of the commands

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
    0x53  roll, pitch, yaw      * 180° / 32768       firmware version (register VERSION,
                                                     0x2E; WIT's SDK stores it there)
    0x59  quaternion w, x, y, z * 1 / 32768 (all four words)
    0x5F  registers R, R+1, R+2, R+3 as read (uint16 each) after ``FF AA 27 R 00``; the
          frame does not carry R: the host knows what it asked for

Register numbers, codes and bits are those of WIT-motion's SDK (``REG.h`` and
``wit_c_sdk.c`` in WITMOTION/WitStandardProtocol_JY901): SAVE 0x00, RSW 0x02, RRATE 0x03,
BAUD 0x04, READADDR 0x27, VERSION 0x2E, KEY 0x69.

The axes and Euler angles are those of the sensor's own body frame as the device reports them;
mapping them to the robot's frame is the driver's business. At the API, acceleration is in m/s²
(1 g = 9.80665 m/s²), angular rate in rad/s, angles in radians, temperature in °C.

The decoder accepts data split at any byte boundary, skips garbage up to the next 0x55, drops a
frame whose checksum is wrong (only its sync byte is discarded, so a real frame starting inside
it is still found), skips frames of other types with a valid checksum (counted in
``unknown_types``) and never raises.
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass

__all__ = [
    "BAUD_CODES",
    "COMMAND_LENGTH",
    "FACTORY_BAUD",
    "FACTORY_CONTENT",
    "FACTORY_RATE_HZ",
    "FRAME_LENGTH",
    "KEY_UNLOCK",
    "RATE_CODES",
    "RATE_NONE",
    "RATE_ONCE",
    "REGISTER_COUNT",
    "REG_BAUD",
    "REG_KEY",
    "REG_READADDR",
    "REG_RRATE",
    "REG_RSW",
    "REG_SAVE",
    "REG_VERSION",
    "SAVE_DEFAULTS",
    "SAVE_PARAMS",
    "SAVE_REBOOT",
    "STANDARD_GRAVITY_MPS2",
    "SYNC",
    "Acceleration",
    "Angles",
    "AngularRate",
    "Command",
    "CommandDecoder",
    "Content",
    "FrameDecoder",
    "ImuFrame",
    "Quaternion",
    "RegisterValues",
    "baud_code",
    "baud_of",
    "encode",
    "encode_read",
    "encode_sample",
    "encode_save",
    "encode_set_baud",
    "encode_set_content",
    "encode_set_rate",
    "encode_unlock",
    "encode_words",
    "encode_write",
    "rate_code",
    "rate_hz_of",
]

SYNC = 0x55
FRAME_LENGTH = 11
STANDARD_GRAVITY_MPS2 = 9.80665

TYPE_ACCELERATION = 0x51
TYPE_ANGULAR_RATE = 0x52
TYPE_ANGLES = 0x53
TYPE_QUATERNION = 0x59
TYPE_REGISTERS = 0x5F

# Registers (WIT's REG.h) and their special values.
REGISTER_COUNT = 0x90  # REGSIZE: registers 0x00..0x8F
REG_SAVE = 0x00
REG_RSW = 0x02
REG_RRATE = 0x03
REG_BAUD = 0x04
REG_READADDR = 0x27
REG_VERSION = 0x2E
REG_KEY = 0x69
KEY_UNLOCK = 0xB588
SAVE_PARAMS = 0x0000  # RAM settings to flash
SAVE_DEFAULTS = 0x0001  # factory settings back
SAVE_REBOOT = 0x00FF  # restart from flash

COMMAND_HEADER = b"\xff\xaa"
COMMAND_LENGTH = 5

# RRATE codes -> output rate (Hz); 0x0C sends one cycle, 0x0D none.
RATE_CODES: dict[float, int] = {
    0.2: 0x01,
    0.5: 0x02,
    1.0: 0x03,
    2.0: 0x04,
    5.0: 0x05,
    10.0: 0x06,
    20.0: 0x07,
    50.0: 0x08,
    100.0: 0x09,
    125.0: 0x0A,
    200.0: 0x0B,
}
RATE_ONCE = 0x0C
RATE_NONE = 0x0D
# BAUD codes (WIT's c_uiBaud table: index = code).
BAUD_CODES: dict[int, int] = {
    2400: 0,
    4800: 1,
    9600: 2,
    19200: 3,
    38400: 4,
    57600: 5,
    115200: 6,
    230400: 7,
    460800: 8,
    921600: 9,
}
_RATE_OF_CODE = {code: rate for rate, code in RATE_CODES.items()}
_BAUD_OF_CODE = {code: baud for baud, code in BAUD_CODES.items()}


class Content(enum.IntFlag):
    """The RSW register: one bit per frame type sent each output cycle (bit n: 0x50 + n)."""

    TIME = 0x001
    ACC = 0x002
    GYRO = 0x004
    ANGLE = 0x008
    MAG = 0x010
    PORT = 0x020
    PRESS = 0x040
    GPS = 0x080
    VELOCITY = 0x100
    QUATER = 0x200
    GSA = 0x400


# A unit leaves the factory at 9600 baud, 10 Hz, frames 0x51-0x54.
FACTORY_BAUD = 9600
FACTORY_RATE_HZ = 10.0
FACTORY_CONTENT = Content.ACC | Content.GYRO | Content.ANGLE | Content.MAG


def rate_hz_of(code: int) -> float | None:
    """The output rate (Hz) of an RRATE code; None for 'once', 'none' and unknown codes."""
    return _RATE_OF_CODE.get(code)


def baud_of(code: int) -> int | None:
    """The baud rate of a BAUD code; None for an unknown code."""
    return _BAUD_OF_CODE.get(code)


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

    ``version`` is the fourth word as an unsigned 16-bit number: the firmware's version
    (register VERSION), which current WIT firmware sends in every 0x53 frame.
    """

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    version: int


@dataclass(frozen=True, slots=True)
class Quaternion:
    """Orientation quaternion (scalar first), dimensionless, each component in [-1, 1)."""

    w: float
    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class RegisterValues:
    """The 0x5F answer to a register read: four consecutive registers, each a uint16 (the
    first is the register the read asked for)."""

    words: tuple[int, int, int, int]


ImuFrame = Acceleration | AngularRate | Angles | Quaternion | RegisterValues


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


def _int16(word: int) -> int:
    """A 16-bit word (signed or not) as the int16 with the same bits."""
    word &= 0xFFFF
    return word - 0x10000 if word >= 0x8000 else word


def encode_words(frame_type: int, words: tuple[int, int, int, int]) -> bytes:
    """Any 11-byte frame from its type (0..255) and four 16-bit words (each taken modulo
    2**16, so signed and unsigned values both work)."""
    w0, w1, w2, w3 = words
    return _frame(frame_type & 0xFF, (_int16(w0), _int16(w1), _int16(w2), _int16(w3)))


def _vector_frame(frame_type: int, x: float, y: float, z: float, lsb: float, word3: int) -> bytes:
    """A frame of three quantised components and a fourth word (the temperature's)."""
    return _frame(frame_type, (_quantise(x, lsb), _quantise(y, lsb), _quantise(z, lsb), word3))


def encode(frame: ImuFrame) -> bytes:
    """Encode one frame as the device sends it (11 bytes).

    Values outside a word's range are clamped to it and NaN is sent as 0, so this never raises
    for a float input.
    """
    if isinstance(frame, RegisterValues):
        return encode_words(TYPE_REGISTERS, frame.words)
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
    if isinstance(frame, Angles):
        return _vector_frame(
            TYPE_ANGLES,
            frame.roll_rad,
            frame.pitch_rad,
            frame.yaw_rad,
            _ANGLE_LSB_RAD,
            _int16(frame.version),
        )
    t = _quantise(frame.temperature_c, _TEMPERATURE_LSB_C)
    if isinstance(frame, Acceleration):
        return _vector_frame(
            TYPE_ACCELERATION, frame.ax_mps2, frame.ay_mps2, frame.az_mps2, _ACCEL_LSB_MPS2, t
        )
    return _vector_frame(
        TYPE_ANGULAR_RATE, frame.wx_radps, frame.wy_radps, frame.wz_radps, _RATE_LSB_RADPS, t
    )


def encode_sample(
    accel_mps2: tuple[float, float, float],
    rate_radps: tuple[float, float, float],
    angles_rad: tuple[float, float, float],
    temperature_c: float,
    version: int,
) -> bytes:
    """The three frames a 6-axis device sends per sample, in its order: acceleration (x, y,
    z) and angular rate (x, y, z), each with ``temperature_c``, then roll, pitch and yaw with
    the firmware ``version`` (33 bytes).

    The same bytes as ``encode`` of an ``Acceleration``, an ``AngularRate`` and an
    ``Angles``, without building them: an emulated device sends 200 of these a second.
    """
    t = _quantise(temperature_c, _TEMPERATURE_LSB_C)
    return (
        _vector_frame(TYPE_ACCELERATION, *accel_mps2, _ACCEL_LSB_MPS2, t)
        + _vector_frame(TYPE_ANGULAR_RATE, *rate_radps, _RATE_LSB_RADPS, t)
        + _vector_frame(TYPE_ANGLES, *angles_rad, _ANGLE_LSB_RAD, _int16(version))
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
        return Angles(w0 * _ANGLE_LSB_RAD, w1 * _ANGLE_LSB_RAD, w2 * _ANGLE_LSB_RAD, w3 & 0xFFFF)
    if frame_type == TYPE_QUATERNION:
        return Quaternion(w0 * _QUAT_LSB, w1 * _QUAT_LSB, w2 * _QUAT_LSB, w3 * _QUAT_LSB)
    if frame_type == TYPE_REGISTERS:
        return RegisterValues((w0 & 0xFFFF, w1 & 0xFFFF, w2 & 0xFFFF, w3 & 0xFFFF))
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


# -- configuration commands (host -> device) -------------------------------------------------


def encode_write(register: int, value: int) -> bytes:
    """``FF AA reg lo hi``: write ``value`` (16 bits, taken modulo 2**16) to ``register``
    (0..255). The device refuses it unless unlocked (:func:`encode_unlock`) within 10 s."""
    if not 0 <= register <= 0xFF:
        raise ValueError(f"register must be 0..255, got {register!r}")
    value &= 0xFFFF
    return bytes((0xFF, 0xAA, register, value & 0xFF, value >> 8))


def encode_unlock() -> bytes:
    """``FF AA 69 88 B5``: the unlock that must precede configuration writes."""
    return encode_write(REG_KEY, KEY_UNLOCK)


def encode_save() -> bytes:
    """``FF AA 00 00 00``: keep the current settings across a power cycle (needs unlock)."""
    return encode_write(REG_SAVE, SAVE_PARAMS)


def encode_set_content(content: int) -> bytes:
    """Write RSW: the frames sent each cycle (a :class:`Content` or its integer, 0..0xFFF)."""
    if not 0 <= int(content) <= 0xFFF:
        raise ValueError(f"content must be 0..0xFFF, got {content!r}")
    return encode_write(REG_RSW, int(content))


def rate_code(rate_hz: float) -> int:
    """RRATE's code for one of WIT's output rates (0.2 .. 200 Hz); ValueError otherwise."""
    code = RATE_CODES.get(float(rate_hz))
    if code is None:
        raise ValueError(f"{rate_hz!r} Hz is not a WIT output rate (one of {sorted(RATE_CODES)})")
    return code


def baud_code(baud: int) -> int:
    """BAUD's code for one of WIT's baud rates (2400 .. 921600); ValueError otherwise."""
    code = BAUD_CODES.get(baud)
    if code is None:
        raise ValueError(f"{baud!r} is not a WIT baud rate (one of {sorted(BAUD_CODES)})")
    return code


def encode_set_rate(rate_hz: float) -> bytes:
    """Write RRATE for one of WIT's rates (0.2 .. 200 Hz, :data:`RATE_CODES`)."""
    return encode_write(REG_RRATE, rate_code(rate_hz))


def encode_set_baud(baud: int) -> bytes:
    """Write BAUD for one of WIT's rates (2400 .. 921600, :data:`BAUD_CODES`); the device
    answers at the new rate from the next byte on."""
    return encode_write(REG_BAUD, baud_code(baud))


def encode_read(register: int) -> bytes:
    """``FF AA 27 reg 00``: ask for registers ``register`` .. ``register + 3`` (a 0x5F
    answer). Needs no unlock."""
    return encode_write(REG_READADDR, register)


@dataclass(frozen=True, slots=True)
class Command:
    """One ``FF AA reg lo hi`` command as the device receives it: ``value`` is 16-bit."""

    register: int
    value: int


class CommandDecoder:
    """The device side: ``FF AA reg lo hi`` commands from a byte stream, resynchronising on
    the ``FF AA`` header; never raises. Counter: ``dropped_bytes`` (bytes outside commands).
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.commands = 0
        self.dropped_bytes = 0

    def feed(self, data: bytes) -> list[Command]:
        buffer = self._buffer
        buffer += data
        out: list[Command] = []
        pos = 0
        while True:
            start = buffer.find(COMMAND_HEADER, pos)
            if start < 0:
                # keep a trailing 0xFF: it may begin the next header
                keep = 1 if len(buffer) > pos and buffer[-1] == 0xFF else 0
                self.dropped_bytes += len(buffer) - keep - pos
                pos = len(buffer) - keep
                break
            self.dropped_bytes += start - pos
            pos = start
            if len(buffer) - pos < COMMAND_LENGTH:
                break
            out.append(Command(buffer[pos + 2], buffer[pos + 3] | buffer[pos + 4] << 8))
            self.commands += 1
            pos += COMMAND_LENGTH
        del buffer[:pos]
        return out
