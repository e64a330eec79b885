"""The FPGA USB link, protocol version 2 (ours; the full reference is docs/protocol-fpga.md).

Public API::

    PROTOCOL_VERSION = 2, FROZEN_VERSION = 1, USB_VENDOR_ID, USB_PRODUCT_ID, ENDPOINT_OUT,
    ENDPOINT_IN
    StatusFlags, FaultFlags                        IntFlag bit sets of JointState
    host -> FPGA:  JointTargets(sequence, angles_rad, interpolation_s), EStop(sequence),
                   ClearFault(sequence), SetGains(sequence, kp, kd, torque_limit_nm),
                   Ping(sequence)
    FPGA -> host:  JointState(sequence, angles_rad, status, faults, battery_v,
                              device_time_us=0),
                   Info(firmware_major, firmware_minor, joint_count, protocol_version,
                        sequence=0), Fault(sequence, code, detail), Pong(sequence)
    Frame                                          the union of all nine
    encode(frame) -> bytes                         raises ValueError for unrepresentable values
    FrameDecoder().feed(data) -> list[Frame], .discard() drops a partial frame
        counters: frames, dropped_bytes, crc_errors, unknown_versions, unknown_types,
        bad_payloads
    device_time_delta_us(newer, older) -> int      difference of two wrapping device clocks

Frame layout (integers little-endian)::

    offset  type     field
    0       u8[2]    sync AA 55
    2       u8       frame version (2; 1 for Ping and Info, see below)
    3       u8       frame type
    4       u16      sequence
    6       u16      payload length N (at most MAX_PAYLOAD)
    8       u8[N]    payload
    8+N     u16      CRC-16/CCITT-FALSE of bytes 2 .. 7+N (version through payload)

    type  frame         payload
    0x01  JointTargets  interpolation u16 ms, joint count u8 J, J x int16 angle (0.01°)
    0x02  EStop         none
    0x03  ClearFault    none
    0x04  SetGains      kp u32 (0.001 N·m/rad), kd u32 (0.001 N·m·s/rad),
                        torque limit u32 (0.001 N·m)
    0x05  Ping          none                                   (always frame version 1)
    0x81  JointState    status u16, faults u16, battery u16 mV (0xFFFF unknown),
                        device time u32 µs, joint count u8 J, J x int16 angle (0.01°)
    0x82  Info          protocol version u8, firmware major u8, firmware minor u8,
                        joint count u8                         (always frame version 1)
    0x83  Fault         code u16 (the FaultFlags bit that latched), detail u16
    0x84  Pong          none

The frozen part, the same in every protocol version: the header and CRC layout, and the
Ping/Info exchange, which is always sent in frame version ``FROZEN_VERSION`` (1) with the
payloads above, so any host learns any device's protocol version (the version a device
speaks is the first byte of its Info, not the frame's version byte). Every other frame
carries ``PROTOCOL_VERSION``. Angles are joint angles in radians at the API (joint 1, the
neck, first), 0.01° on the wire. The decoder skips a frame of another version with a valid
CRC (counted in ``unknown_versions``); a header whose length cannot belong to its type is
treated as a false sync (only its first byte is dropped), so a corrupted length never stalls
the stream.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntFlag

from protocol.crc import crc16_ccitt_false

__all__ = [
    "DEVICE_TIME_MODULUS_US",
    "ENDPOINT_IN",
    "ENDPOINT_OUT",
    "FROZEN_VERSION",
    "HEADER_LENGTH",
    "MAX_PAYLOAD",
    "PROTOCOL_VERSION",
    "SYNC",
    "USB_PRODUCT_ID",
    "USB_VENDOR_ID",
    "WATCHDOG_TIMEOUT_S",
    "ClearFault",
    "EStop",
    "Fault",
    "FaultFlags",
    "Frame",
    "FrameDecoder",
    "Info",
    "JointState",
    "JointTargets",
    "Ping",
    "Pong",
    "SetGains",
    "StatusFlags",
    "device_time_delta_us",
    "encode",
]

PROTOCOL_VERSION = 2
#: The frame version of Ping and Info in every protocol version (the frozen exchange).
FROZEN_VERSION = 1
#: JointState's device time is a u32 of microseconds: it wraps after about 71.6 minutes.
DEVICE_TIME_MODULUS_US = 1 << 32
SYNC = b"\xaa\x55"
HEADER_LENGTH = 8
CRC_LENGTH = 2
#: JointState for 255 joints (11 + 2 x 255); bounds how long a false header can delay the stream.
MAX_PAYLOAD = 521
#: pid.codes open-source vendor id and its test product id (replace before distribution).
USB_VENDOR_ID = 0x1209
USB_PRODUCT_ID = 0x0001
ENDPOINT_OUT = 0x01
ENDPOINT_IN = 0x81
#: The FPGA holds the joints and latches WATCHDOG when no valid frame arrives for this long.
WATCHDOG_TIMEOUT_S = 0.2

TYPE_JOINT_TARGETS = 0x01
TYPE_ESTOP = 0x02
TYPE_CLEAR_FAULT = 0x03
TYPE_SET_GAINS = 0x04
TYPE_PING = 0x05
TYPE_JOINT_STATE = 0x81
TYPE_INFO = 0x82
TYPE_FAULT = 0x83
TYPE_PONG = 0x84

_HEADER = struct.Struct("<2sBBHH")
_CRC = struct.Struct("<H")
_TARGETS_HEAD = struct.Struct("<HB")
_STATE_HEAD = struct.Struct("<HHHIB")
_GAINS = struct.Struct("<III")
_INFO = struct.Struct("<BBBB")
_FAULT = struct.Struct("<HH")

_CENTIDEGREE_RAD = math.radians(0.01)
_MILLI = 1e-3
_BATTERY_UNKNOWN = 0xFFFF
_U32_MAX = 0xFFFFFFFF


class StatusFlags(IntFlag):
    """JointState status bits (u16)."""

    ESTOP = 0x0001  #: e-stop latched (until ClearFault)
    FAULT_LATCHED = 0x0002  #: at least one FaultFlags bit is latched
    INTERPOLATING = 0x0004  #: moving toward the current targets
    HOLDING = 0x0008  #: holding posture (e-stop, fault, or no targets since power-up/clear)
    COMMAND_REJECTED = 0x0010  #: the frame this state answers was not carried out


class FaultFlags(IntFlag):
    """Latched fault bits (u16); each also names the code of a Fault frame."""

    WATCHDOG = 0x0001  #: no valid host frame for WATCHDOG_TIMEOUT_S
    OVERCURRENT = 0x0002  #: a joint's current exceeded its limit
    JOINT_LIMIT = 0x0004  #: a measured joint angle left its mechanical range
    UNDERVOLTAGE = 0x0008  #: battery below the firmware's threshold
    OVERTEMPERATURE = 0x0010  #: a joint driver is too hot
    ENCODER = 0x0020  #: a joint angle sensor failed
    INTERNAL = 0x0040  #: firmware internal error


def _angles_tuple(angles: tuple[float, ...]) -> tuple[float, ...]:
    return tuple(map(float, angles))


@dataclass(frozen=True, slots=True)
class JointTargets:
    """Target joint angles, radians, joint 1 (neck) first; reached by linear interpolation
    over ``interpolation_s`` seconds (0 = at once). Any sequence of floats is stored as a
    tuple."""

    sequence: int
    angles_rad: tuple[float, ...]
    interpolation_s: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "angles_rad", _angles_tuple(self.angles_rad))


@dataclass(frozen=True, slots=True)
class EStop:
    """Latch the e-stop: the FPGA holds the joints until ClearFault."""

    sequence: int


@dataclass(frozen=True, slots=True)
class ClearFault:
    """Clear the e-stop and every latched fault whose cause is gone."""

    sequence: int


@dataclass(frozen=True, slots=True)
class SetGains:
    """Joint PD gains for all joints: ``kp`` N·m/rad, ``kd`` N·m·s/rad, torque limit N·m."""

    sequence: int
    kp: float
    kd: float
    torque_limit_nm: float


@dataclass(frozen=True, slots=True)
class Ping:
    """Ask for Info (also keeps the watchdog fed). Frozen: the same frame in every protocol
    version, which every device answers."""

    sequence: int


@dataclass(frozen=True, slots=True)
class JointState:
    """Measured joint angles, radians, joint 1 first; ``sequence`` echoes the host frame this
    answers; ``battery_v`` in volts, ``nan`` when the FPGA does not know it;
    ``device_time_us`` the FPGA's free-running clock (µs, wraps at 2**32) when it processed
    that host frame."""

    sequence: int
    angles_rad: tuple[float, ...]
    status: StatusFlags
    faults: FaultFlags
    battery_v: float
    device_time_us: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "angles_rad", _angles_tuple(self.angles_rad))
        # (flags already in range, as decoded or built from the enums, are kept as they are)
        status, faults = self.status, self.faults
        if type(status) is not StatusFlags or not 0 <= status <= 0xFFFF:
            object.__setattr__(self, "status", StatusFlags(int(status) & 0xFFFF))
        if type(faults) is not FaultFlags or not 0 <= faults <= 0xFFFF:
            object.__setattr__(self, "faults", FaultFlags(int(faults) & 0xFFFF))


@dataclass(frozen=True, slots=True)
class Info:
    """The FPGA's firmware version, joint count and the protocol version it speaks;
    ``sequence`` echoes the Ping. Frozen: the same frame in every protocol version."""

    firmware_major: int
    firmware_minor: int
    joint_count: int
    protocol_version: int
    sequence: int = 0


@dataclass(frozen=True, slots=True)
class Fault:
    """Sent unsolicited when a fault latches: ``code`` the FaultFlags bit, ``detail`` the
    joint number 1..J (0 when no single joint), or the battery in mV for UNDERVOLTAGE;
    ``sequence`` is that of the last valid host frame."""

    sequence: int
    code: FaultFlags
    detail: int

    def __post_init__(self) -> None:
        object.__setattr__(self, "code", FaultFlags(int(self.code) & 0xFFFF))


@dataclass(frozen=True, slots=True)
class Pong:
    """Reserved (the FPGA answers Ping with Info); hosts accept and ignore it."""

    sequence: int


Frame = JointTargets | EStop | ClearFault | SetGains | Ping | JointState | Info | Fault | Pong


# ----------------------------------------------------------------------------- encoding


def _centidegrees(angles_rad: tuple[float, ...]) -> list[int]:
    if len(angles_rad) > 0xFF:
        raise ValueError(f"{len(angles_rad)} joints; at most 255 fit the joint count byte")
    try:  # the common case in one pass; round() refuses nan and inf
        fast = [round(angle / _CENTIDEGREE_RAD) for angle in angles_rad]
    except (ValueError, OverflowError):
        fast = None
    if fast is not None and (not fast or (min(fast) >= -32768 and max(fast) <= 32767)):
        return fast
    out = []  # find the first bad joint for the message
    for index, angle in enumerate(angles_rad, start=1):
        value = round(angle / _CENTIDEGREE_RAD) if math.isfinite(angle) else None
        if value is None or not -32768 <= value <= 32767:
            raise ValueError(f"joint {index} angle {angle} rad is not within ±327.67°")
        out.append(value)
    return out


def _milli_u32(value: float, name: str) -> int:
    if not (math.isfinite(value) and value >= 0.0):
        raise ValueError(f"{name} = {value} must be finite and non-negative")
    scaled = round(value / _MILLI)
    if scaled > _U32_MAX:
        raise ValueError(f"{name} = {value} is too large for the wire")
    return scaled


def _battery_mv(battery_v: float) -> int:
    if math.isnan(battery_v):
        return _BATTERY_UNKNOWN
    return max(0, min(_BATTERY_UNKNOWN - 1, round(battery_v * 1000.0)))


def _payload(frame: Frame) -> tuple[int, bytes]:
    if isinstance(frame, JointTargets):
        if not (math.isfinite(frame.interpolation_s) and frame.interpolation_s >= 0.0):
            raise ValueError(f"interpolation_s = {frame.interpolation_s} must be >= 0")
        interpolation_ms = round(frame.interpolation_s * 1000.0)
        if interpolation_ms > 0xFFFF:
            raise ValueError(f"interpolation_s = {frame.interpolation_s} exceeds 65.535 s")
        angles = _centidegrees(frame.angles_rad)
        head = _TARGETS_HEAD.pack(interpolation_ms, len(angles))
        return TYPE_JOINT_TARGETS, head + struct.pack(f"<{len(angles)}h", *angles)
    if isinstance(frame, JointState):
        angles = _centidegrees(frame.angles_rad)
        if not 0 <= frame.device_time_us < DEVICE_TIME_MODULUS_US:
            raise ValueError(f"device_time_us {frame.device_time_us} is outside 0..2**32-1")
        head = _STATE_HEAD.pack(
            int(frame.status),
            int(frame.faults),
            _battery_mv(frame.battery_v),
            frame.device_time_us,
            len(angles),
        )
        return TYPE_JOINT_STATE, head + struct.pack(f"<{len(angles)}h", *angles)
    if isinstance(frame, SetGains):
        return TYPE_SET_GAINS, _GAINS.pack(
            _milli_u32(frame.kp, "kp"),
            _milli_u32(frame.kd, "kd"),
            _milli_u32(frame.torque_limit_nm, "torque_limit_nm"),
        )
    if isinstance(frame, Info):
        values = (frame.protocol_version, frame.firmware_major, frame.firmware_minor)
        if not all(0 <= v <= 0xFF for v in (*values, frame.joint_count)):
            raise ValueError(f"{frame} has a field outside 0..255")
        return TYPE_INFO, _INFO.pack(*values, frame.joint_count)
    if isinstance(frame, Fault):
        if not 0 <= frame.detail <= 0xFFFF:
            raise ValueError(f"fault detail {frame.detail} is outside 0..65535")
        return TYPE_FAULT, _FAULT.pack(int(frame.code), frame.detail)
    if isinstance(frame, EStop):
        return TYPE_ESTOP, b""
    if isinstance(frame, ClearFault):
        return TYPE_CLEAR_FAULT, b""
    if isinstance(frame, Ping):
        return TYPE_PING, b""
    return TYPE_PONG, b""


def encode(frame: Frame) -> bytes:
    """The bytes of one frame (Ping and Info in frame version 1, the others in 2). The
    sequence is taken modulo 65536; raises ValueError for an angle beyond ±327.67°, a negative
    or over-long interpolation time, negative or non-finite gains, more than 255 joints, or a
    device time outside the u32."""
    frame_type, payload = _payload(frame)
    version = FROZEN_VERSION if frame_type in _FROZEN_TYPES else PROTOCOL_VERSION
    body = _HEADER.pack(SYNC, version, frame_type, frame.sequence & 0xFFFF, len(payload))
    body += payload
    return body + _CRC.pack(crc16_ccitt_false(memoryview(body)[2:]))


# ----------------------------------------------------------------------------- decoding


def device_time_delta_us(newer: int, older: int) -> int:
    """``newer - older`` of two JointState device times (µs), across the u32's wrap: the
    result lies in [-2**31, 2**31)."""
    half = DEVICE_TIME_MODULUS_US // 2
    return (newer - older + half) % DEVICE_TIME_MODULUS_US - half


def _length_fits(frame_type: int, length: int) -> bool:
    """Whether a payload length can belong to ``frame_type`` (unknown types: yes)."""
    if frame_type in (TYPE_ESTOP, TYPE_CLEAR_FAULT, TYPE_PING, TYPE_PONG):
        return length == 0
    if frame_type == TYPE_SET_GAINS:
        return length == _GAINS.size
    if frame_type in (TYPE_INFO, TYPE_FAULT):
        return length == 4
    if frame_type == TYPE_JOINT_TARGETS:
        return length >= _TARGETS_HEAD.size and (length - _TARGETS_HEAD.size) % 2 == 0
    if frame_type == TYPE_JOINT_STATE:
        return length >= _STATE_HEAD.size and (length - _STATE_HEAD.size) % 2 == 0
    return True


def _angles(payload: bytes, offset: int, count: int) -> tuple[float, ...] | None:
    if len(payload) != offset + 2 * count:
        return None
    return tuple([v * _CENTIDEGREE_RAD for v in struct.unpack_from(f"<{count}h", payload, offset)])


_SIMPLE: dict[int, type[EStop | ClearFault | Ping | Pong]] = {
    TYPE_ESTOP: EStop,
    TYPE_CLEAR_FAULT: ClearFault,
    TYPE_PING: Ping,
    TYPE_PONG: Pong,
}
_FROZEN_TYPES = frozenset({TYPE_PING, TYPE_INFO})
_KNOWN_TYPES = frozenset(
    {TYPE_JOINT_TARGETS, TYPE_JOINT_STATE, TYPE_SET_GAINS, TYPE_FAULT, TYPE_ESTOP}
    | {TYPE_CLEAR_FAULT, TYPE_PONG}
)


def _frame_version(version: int, frame_type: int) -> str:
    """``"ours"`` if this decoder parses the frame (a known type of this protocol version,
    or the frozen Ping/Info in version 1), ``"unknown_type"`` for an undefined type of this
    version, else ``"other"`` (another version: its length cannot be checked)."""
    if version == FROZEN_VERSION and frame_type in _FROZEN_TYPES:
        return "ours"
    if version != PROTOCOL_VERSION:
        return "other"
    return "ours" if frame_type in _KNOWN_TYPES else "unknown_type"


def _parse(frame_type: int, sequence: int, payload: bytes) -> Frame | None:
    """The frame of a known type, or ``None`` for a payload inconsistent with its type."""
    if frame_type == TYPE_JOINT_TARGETS:
        interpolation_ms, count = _TARGETS_HEAD.unpack_from(payload)
        angles = _angles(payload, _TARGETS_HEAD.size, count)
        if angles is None:
            return None
        return JointTargets(sequence, angles, interpolation_ms / 1000.0)
    if frame_type == TYPE_JOINT_STATE:
        status, faults, battery_mv, device_us, count = _STATE_HEAD.unpack_from(payload)
        angles = _angles(payload, _STATE_HEAD.size, count)
        if angles is None:
            return None
        battery_v = math.nan if battery_mv == _BATTERY_UNKNOWN else battery_mv / 1000.0
        return JointState(
            sequence, angles, StatusFlags(status), FaultFlags(faults), battery_v, device_us
        )
    if frame_type == TYPE_SET_GAINS:
        kp, kd, torque = _GAINS.unpack(payload)
        return SetGains(sequence, kp * _MILLI, kd * _MILLI, torque * _MILLI)
    if frame_type == TYPE_INFO:
        version, major, minor, joints = _INFO.unpack(payload)
        return Info(major, minor, joints, version, sequence)
    if frame_type == TYPE_FAULT:
        code, detail = _FAULT.unpack(payload)
        return Fault(sequence, FaultFlags(code), detail)
    return _SIMPLE[frame_type](sequence)


class FrameDecoder:
    """Incremental decoder for both directions of the link.

    Counters: ``frames`` decoded; ``dropped_bytes`` (garbage, false syncs and the first byte
    of each frame with a bad CRC); ``crc_errors``; ``unknown_versions``, ``unknown_types``
    and ``bad_payloads`` (frames with a valid CRC that are skipped whole: another protocol
    version, a type this version does not define, a payload inconsistent with its joint
    count). Ping and Info are parsed in frame version 1 (the frozen exchange), every other
    type in version 2; a version-2 frame of type Ping or Info is an unknown type.
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.frames = 0
        self.dropped_bytes = 0
        self.crc_errors = 0
        self.unknown_versions = 0
        self.unknown_types = 0
        self.bad_payloads = 0

    def discard(self) -> None:
        """Forget buffered input (a partial frame), counting it in ``dropped_bytes``: for a
        host that drained the link and starts afresh."""
        self.dropped_bytes += len(self._buffer)
        self._buffer.clear()

    def feed(self, data: bytes) -> list[Frame]:
        """Add received bytes; return the frames completed by them, in stream order."""
        buffer = self._buffer
        buffer += data
        out: list[Frame] = []
        pos = 0
        end = len(buffer)
        while True:
            start = buffer.find(SYNC, pos)
            if start < 0:
                keep = 1 if end > pos and buffer[-1] == SYNC[0] else 0
                self.dropped_bytes += end - keep - pos
                pos = end - keep
                break
            self.dropped_bytes += start - pos
            pos = start
            if end - pos < HEADER_LENGTH:
                break
            _, version, frame_type, sequence, length = _HEADER.unpack_from(buffer, pos)
            kind = _frame_version(version, frame_type)
            plausible = length <= MAX_PAYLOAD and (
                kind != "ours" or _length_fits(frame_type, length)
            )
            if not plausible:
                self.dropped_bytes += 1
                pos += 1
                continue
            total = HEADER_LENGTH + length + CRC_LENGTH
            if end - pos < total:
                break
            crc_end = pos + HEADER_LENGTH + length
            (received,) = _CRC.unpack_from(buffer, crc_end)
            if crc16_ccitt_false(buffer[pos + 2 : crc_end]) != received:
                self.crc_errors += 1
                self.dropped_bytes += 1
                pos += 1
                continue
            pos += total
            if kind == "other":
                self.unknown_versions += 1
                continue
            if kind == "unknown_type":
                self.unknown_types += 1
                continue
            parsed = _parse(frame_type, sequence, bytes(buffer[crc_end - length : crc_end]))
            if parsed is None:
                self.bad_payloads += 1
            else:
                out.append(parsed)
                self.frames += 1
        del buffer[:pos]
        return out
