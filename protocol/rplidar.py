"""The RPLIDAR serial protocol (A1/A2/A3 class, Slamtec's public protocol as its rplidar_sdk
speaks it): requests, single answers, standard scan nodes, and the framing of the capsule
streams whose formats ``protocol.rplidar_capsules`` decodes.

Public API::

    Command, DataType, SendMode, HealthStatus, ConfType  the protocol's numbers (IntEnum)
    Request(command, payload)                            a host -> device request
    encode_request(command, payload=b"") -> bytes
    encode_set_motor_pwm(pwm) -> bytes                   SET_MOTOR_PWM with its u16 payload
    encode_express_scan(mode=0, flags=0, param=0)        EXPRESS_SCAN with its 5-byte payload
    encode_get_lidar_conf(conf_type, mode_id=None)       GET_LIDAR_CONF (u32 entry, u16 mode)
    encode_get_acc_board_flag() -> bytes                 GET_ACC_BOARD_FLAG (u32 reserved)
    RequestDecoder().feed(data) -> list[Request]         device side (the simulator)
    Descriptor(length, send_mode, data_type)             the 7-byte response descriptor
    DeviceInfo, DeviceHealth, SampleRate                 single responses
    LidarConf(conf_type, data), AccBoardFlag(flags)      GET_LIDAR_CONF / ACC_BOARD_FLAG answers
    ScanMode(mode_id, name, us_per_sample, max_distance_m, answer_type), scan_mode_conf(mode)
    RawResponse(data_type, payload)                      a single response of another type
    Revolution(angles_rad, distances_m, qualities)       one complete 360° scan
    SCAN_DESCRIPTOR                                      the descriptor that starts a scan
    encode_descriptor(descriptor) -> bytes
    encode_response(message) -> bytes                    descriptor + payload of a single response
    encode_scan_nodes(angles_rad, distances_m, qualities, *, first_is_start=True) -> bytes
    ResponseDecoder().feed(data) -> list[ResponseEvent]  driver side; reset() after STOP/RESET

Requests (host -> device)::

    A5 cmd                                  commands without payload (bit 7 of cmd clear)
    A5 cmd size payload[size] checksum      commands with bit 7 set; checksum = XOR of all
                                            bytes before it, A5 included
    STOP 0x25, RESET 0x40, SCAN 0x20, FORCE_SCAN 0x21, GET_INFO 0x50, GET_HEALTH 0x52,
    GET_SAMPLERATE 0x59, EXPRESS_SCAN 0x82 (payload: mode u8, working flags u16, param u16),
    GET_LIDAR_CONF 0x84 (payload: u32 entry [, u16 mode id]), SET_MOTOR_PWM 0xF0 (payload:
    u16 PWM), GET_ACC_BOARD_FLAG 0xFF (payload: u32 reserved)

Responses (device -> host), integers little-endian::

    descriptor  A5 5A  u32 (bits 0..29 length of each response, bits 30..31 send mode:
                0 single response, 1 multiple responses)  u8 data type
    INFO        type 0x04, length 20: model u8, firmware minor u8, firmware major u8,
                hardware u8, serial number 16 bytes
    HEALTH      type 0x06, length 3: status u8 (0 good, 1 warning, 2 error), error code u16
    SAMPLERATE  type 0x15, length 4: standard scan µs per sample u16, express µs u16
    LIDAR_CONF  type 0x20: u32 entry, then its data (ConfType)
    ACC_BOARD   type 0xFF, length 4: u32 flags (bit 0: the adapter drives the motor by PWM)
    CAPSULES    type 0x82 / 0x84 / 0x85 / 0x86, length 84 / 132 / 84 / 170, send mode 1:
                express, ultra, dense, ultra-dense capsules (protocol.rplidar_capsules)
    SCAN        type 0x81, length 5, send mode 1, then nodes until STOP:
                b0    quality << 2 | !S << 1 | S      (S = 1 on the first node of a revolution)
                b1-2  u16: angle_q6 << 1 | 1          (degrees = angle_q6 / 64, check bit = 1)
                b3-4  u16: distance_q2                (millimetres = distance_q2 / 4, 0 = none)

Conventions at the API: angles in radians in the device's own convention, **clockwise** from
the device's forward direction (its 0° mark), in [0, 2π); the driver maps them to the
counter-clockwise laser frame. Distances in metres; a node without a return (distance_q2 = 0)
is kept with distance ``nan`` (and whatever quality the device sent, 0 on real devices).
The standard node format cannot carry more than 16.38 m; the encoder sends farther points,
and nan, inf or non-positive distances, as "no return" with quality 0.

The response decoder knows the state of the link: after a SCAN descriptor (send mode 1, type
0x81) it decodes nodes until a new descriptor arrives, which it recognises where a node fails
its checks (a descriptor's A5 5A never passes them). Nodes are decoded with numpy on aligned
5-byte chunks; after a node fails (S == !S or check bit 0) the decoder resynchronises byte by
byte and accepts an alignment only when ``RESYNC_NODES`` consecutive nodes pass. Nodes before
the first start flag after a descriptor, and the unfinished revolution when a new descriptor
arrives, are dropped (counted in ``dropped_nodes``). Capsule streams are checked (sync
nibbles, checksum) on aligned capsules with numpy; a capsule that fails starts a search for
the next byte pair with the sync nibbles (a descriptor's A5 5A has them too) whose capsule
passes, or a descriptor; the samples become revolutions where the SDK's sync flag falls.
Streams of other types (HQ nodes, not sent by A-series units) are skipped as dropped bytes
until the next descriptor. Call ``reset()`` after sending STOP or RESET so that leftover bytes
cannot hide the next descriptor.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np
import numpy.typing as npt

from protocol import rplidar_capsules as caps

__all__ = [
    "ACC_BOARD_MOTOR_CTRL",
    "MAX_REVOLUTION_NODES",
    "RESYNC_NODES",
    "SCAN_DESCRIPTOR",
    "AccBoardFlag",
    "Command",
    "ConfType",
    "DataType",
    "Descriptor",
    "DeviceHealth",
    "DeviceInfo",
    "HealthStatus",
    "LidarConf",
    "RawResponse",
    "Request",
    "RequestDecoder",
    "ResponseDecoder",
    "ResponseEvent",
    "Revolution",
    "SampleRate",
    "ScanMode",
    "SendMode",
    "SingleResponse",
    "encode_descriptor",
    "encode_express_scan",
    "encode_get_acc_board_flag",
    "encode_get_lidar_conf",
    "encode_request",
    "encode_response",
    "encode_scan_nodes",
    "encode_set_motor_pwm",
    "scan_mode_conf",
]

SYNC_REQUEST = 0xA5
SYNC_RESPONSE = b"\xa5\x5a"
DESCRIPTOR_LENGTH = 7
NODE_LENGTH = 5
#: Consecutive valid nodes needed to accept an alignment while resynchronising.
RESYNC_NODES = 3
#: A revolution longer than this is discarded (a device that never sets the start flag).
MAX_REVOLUTION_NODES = 20_000
#: Largest payload accepted for a single response of an unknown type.
MAX_RAW_RESPONSE = 1024

_Q6_TO_RAD = math.pi / 180.0 / 64.0
_Q2_TO_M = 0.001 / 4.0
_FULL_CIRCLE_Q6 = 360 * 64
# One standard scan node as numpy reads it straight from the wire (packed, 5 bytes).
_NODE_DTYPE = np.dtype([("flags", "u1"), ("angle", "<u2"), ("distance", "<u2")])


class Command(IntEnum):
    """Request command bytes; commands with bit 7 set carry a payload."""

    STOP = 0x25
    RESET = 0x40
    SCAN = 0x20
    FORCE_SCAN = 0x21
    GET_INFO = 0x50
    GET_HEALTH = 0x52
    GET_SAMPLERATE = 0x59
    EXPRESS_SCAN = 0x82
    GET_LIDAR_CONF = 0x84
    SET_MOTOR_PWM = 0xF0
    GET_ACC_BOARD_FLAG = 0xFF


class DataType(IntEnum):
    """Data type byte of a response descriptor."""

    INFO = 0x04
    HEALTH = 0x06
    SAMPLERATE = 0x15
    LIDAR_CONF = 0x20
    SCAN = 0x81
    EXPRESS_CAPSULE = 0x82
    HQ = 0x83
    ULTRA_CAPSULE = 0x84
    DENSE_CAPSULE = 0x85
    ULTRA_DENSE_CAPSULE = 0x86
    ACC_BOARD_FLAG = 0xFF


class ConfType(IntEnum):
    """GET_LIDAR_CONF entries (``SL_LIDAR_CONF_*``); those marked per mode take a u16 mode id.

    Answers: DESIRED_ROT_FREQ u16 rpm + u16 reference PWM; SCAN_MODE_COUNT u16;
    SCAN_MODE_US_PER_SAMPLE u32 µs * 256 (per mode); SCAN_MODE_MAX_DISTANCE u32 m * 256 (per
    mode); SCAN_MODE_ANS_TYPE u8 (per mode); SCAN_MODE_TYPICAL u16; SCAN_MODE_NAME a
    NUL-terminated string (per mode).
    """

    DESIRED_ROT_FREQ = 0x01
    SCAN_MODE_COUNT = 0x70
    SCAN_MODE_US_PER_SAMPLE = 0x71
    SCAN_MODE_MAX_DISTANCE = 0x74
    SCAN_MODE_ANS_TYPE = 0x75
    SCAN_MODE_TYPICAL = 0x7C
    SCAN_MODE_NAME = 0x7F
    MODEL_NAME_ALIAS = 0x81


#: ACC_BOARD_FLAG bit: the adapter drives the motor by SET_MOTOR_PWM.
ACC_BOARD_MOTOR_CTRL = 0x1
#: The SDK's EXPRESS_SCAN working flags (ultra capsule modes).
EXPRESS_FLAG_BOOST = 0x0001
EXPRESS_FLAG_SUNLIGHT_REJECTION = 0x0002


class SendMode(IntEnum):
    """Bits 30..31 of the descriptor's u32."""

    SINGLE = 0
    MULTIPLE = 1


class HealthStatus(IntEnum):
    GOOD = 0
    WARNING = 1
    ERROR = 2


_KNOWN_COMMANDS = frozenset(int(c) for c in Command)
_PAYLOAD_FLAG = 0x80

# Expected (length, send mode) of each known data type.
_DESCRIPTOR_SHAPES: dict[int, tuple[int, int]] = {
    DataType.INFO: (20, SendMode.SINGLE),
    DataType.HEALTH: (3, SendMode.SINGLE),
    DataType.SAMPLERATE: (4, SendMode.SINGLE),
    DataType.SCAN: (5, SendMode.MULTIPLE),
    DataType.EXPRESS_CAPSULE: (84, SendMode.MULTIPLE),
    DataType.ULTRA_CAPSULE: (132, SendMode.MULTIPLE),
    DataType.DENSE_CAPSULE: (84, SendMode.MULTIPLE),
    DataType.ULTRA_DENSE_CAPSULE: (170, SendMode.MULTIPLE),
    DataType.ACC_BOARD_FLAG: (4, SendMode.SINGLE),
}


# ----------------------------------------------------------------------------- requests


@dataclass(frozen=True, slots=True)
class Request:
    """One host -> device request; ``payload`` is empty for commands without bit 7."""

    command: int
    payload: bytes = b""


def _xor(data: bytes | bytearray) -> int:
    checksum = 0
    for byte in data:
        checksum ^= byte
    return checksum


def encode_request(command: int, payload: bytes = b"") -> bytes:
    """Encode a request; raises ValueError for a command outside 0..255, a payload on a
    command without bit 7, or a payload longer than 255 bytes."""
    if not 0 <= command <= 0xFF:
        raise ValueError(f"command {command} is not a byte")
    if not command & _PAYLOAD_FLAG:
        if payload:
            raise ValueError(f"command 0x{command:02X} takes no payload")
        return bytes((SYNC_REQUEST, command))
    if len(payload) > 0xFF:
        raise ValueError(f"payload of {len(payload)} bytes is longer than 255")
    body = bytes((SYNC_REQUEST, command, len(payload))) + payload
    return body + bytes((_xor(body),))


def encode_set_motor_pwm(pwm: int) -> bytes:
    """SET_MOTOR_PWM; ``pwm`` is clamped to 0..1023 (the A2/A3 range; 0 stops the motor)."""
    return encode_request(Command.SET_MOTOR_PWM, struct.pack("<H", max(0, min(1023, pwm))))


def encode_express_scan(working_mode: int = 0, working_flags: int = 0, param: int = 0) -> bytes:
    """EXPRESS_SCAN in scan mode ``working_mode`` (the id from GET_LIDAR_CONF; 0 on a device
    without it means legacy express), payload ``u8 mode, u16 working flags, u16 param``."""
    payload = struct.pack("<BHH", working_mode & 0xFF, working_flags & 0xFFFF, param & 0xFFFF)
    return encode_request(Command.EXPRESS_SCAN, payload)


def encode_get_lidar_conf(conf_type: int, mode_id: int | None = None) -> bytes:
    """GET_LIDAR_CONF for ``conf_type`` (u32), with a u16 ``mode_id`` for per-mode entries."""
    payload = struct.pack("<I", conf_type & 0xFFFFFFFF)
    if mode_id is not None:
        payload += struct.pack("<H", mode_id & 0xFFFF)
    return encode_request(Command.GET_LIDAR_CONF, payload)


def encode_get_acc_board_flag() -> bytes:
    """GET_ACC_BOARD_FLAG with its reserved u32 (0), as the SDK sends it."""
    return encode_request(Command.GET_ACC_BOARD_FLAG, bytes(4))


class RequestDecoder:
    """Device-side decoder of the host's requests.

    Counters: ``requests`` decoded, ``dropped_bytes`` (garbage and the sync bytes of bad
    requests), ``bad_checksums``, ``unknown_commands`` (A5 followed by a byte that is no
    command; only the A5 is dropped).
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self.requests = 0
        self.dropped_bytes = 0
        self.bad_checksums = 0
        self.unknown_commands = 0

    def feed(self, data: bytes) -> list[Request]:
        """Add received bytes; return the requests completed by them."""
        buffer = self._buffer
        buffer += data
        out: list[Request] = []
        pos = 0
        end = len(buffer)
        while True:
            start = buffer.find(SYNC_REQUEST, pos)
            if start < 0:
                self.dropped_bytes += end - pos
                pos = end
                break
            self.dropped_bytes += start - pos
            pos = start
            if end - pos < 2:
                break
            command = buffer[pos + 1]
            if command not in _KNOWN_COMMANDS:
                self.unknown_commands += 1
                self.dropped_bytes += 1
                pos += 1
                continue
            if not command & _PAYLOAD_FLAG:
                out.append(Request(command))
                pos += 2
                continue
            if end - pos < 3:
                break
            size = buffer[pos + 2]
            total = 3 + size + 1
            if end - pos < total:
                break
            if _xor(buffer[pos : pos + total - 1]) != buffer[pos + total - 1]:
                self.bad_checksums += 1
                self.dropped_bytes += 1
                pos += 1
                continue
            out.append(Request(command, bytes(buffer[pos + 3 : pos + 3 + size])))
            pos += total
        self.requests += len(out)
        del buffer[:pos]
        return out


# ----------------------------------------------------------------------------- responses


@dataclass(frozen=True, slots=True)
class Descriptor:
    """A response descriptor: ``length`` bytes per response, ``send_mode``, ``data_type``."""

    length: int
    send_mode: int
    data_type: int


SCAN_DESCRIPTOR = Descriptor(NODE_LENGTH, SendMode.MULTIPLE, DataType.SCAN)


@dataclass(frozen=True, slots=True)
class DeviceInfo:
    """GET_INFO answer; ``serial_number`` is 16 raw bytes."""

    model: int
    firmware_major: int
    firmware_minor: int
    hardware: int
    serial_number: bytes


@dataclass(frozen=True, slots=True)
class DeviceHealth:
    """GET_HEALTH answer: ``status`` a HealthStatus value, ``error_code`` device specific."""

    status: int
    error_code: int


@dataclass(frozen=True, slots=True)
class SampleRate:
    """GET_SAMPLERATE answer: time per sample in microseconds, standard and express scan."""

    standard_us: int
    express_us: int


@dataclass(frozen=True, slots=True)
class LidarConf:
    """GET_LIDAR_CONF answer: the entry's ``conf_type`` and its ``data`` (see ConfType)."""

    conf_type: int
    data: bytes

    def u16(self) -> int | None:
        return struct.unpack_from("<H", self.data)[0] if len(self.data) >= 2 else None

    def u32(self) -> int | None:
        return struct.unpack_from("<I", self.data)[0] if len(self.data) >= 4 else None

    def text(self) -> str:
        return self.data.split(b"\0", 1)[0].decode("ascii", "replace")


@dataclass(frozen=True, slots=True)
class AccBoardFlag:
    """GET_ACC_BOARD_FLAG answer; bit 0 (ACC_BOARD_MOTOR_CTRL): motor control by PWM."""

    support_flags: int

    @property
    def motor_pwm(self) -> bool:
        return bool(self.support_flags & ACC_BOARD_MOTOR_CTRL)


@dataclass(frozen=True, slots=True)
class ScanMode:
    """One scan mode as GET_LIDAR_CONF describes it: ``mode_id``, ``name``, µs per sample,
    maximum distance (m) and the answer type of its stream (0x81 standard scan nodes, 0x82
    express, 0x84 ultra, 0x85 dense, 0x86 ultra-dense capsules)."""

    mode_id: int
    name: str
    us_per_sample: float
    max_distance_m: float
    answer_type: int

    @property
    def sample_rate_hz(self) -> float:
        return 1e6 / self.us_per_sample if self.us_per_sample > 0 else 0.0


def scan_mode_conf(mode: ScanMode) -> dict[int, bytes]:
    """The GET_LIDAR_CONF answers (data after the type) that describe ``mode``."""
    return {
        ConfType.SCAN_MODE_US_PER_SAMPLE: struct.pack("<I", round(mode.us_per_sample * 256)),
        ConfType.SCAN_MODE_MAX_DISTANCE: struct.pack("<I", round(mode.max_distance_m * 256)),
        ConfType.SCAN_MODE_ANS_TYPE: bytes((mode.answer_type & 0xFF,)),
        ConfType.SCAN_MODE_NAME: mode.name.encode("ascii") + b"\0",
    }


@dataclass(frozen=True, slots=True)
class RawResponse:
    """A single response of a data type this module does not decode (e.g. LIDAR_CONF)."""

    data_type: int
    payload: bytes


@dataclass(frozen=True, slots=True, eq=False)
class Revolution:
    """One complete revolution, in the order measured, starting at the start-flag node.

    ``angles_rad`` clockwise from the device's forward direction, in [0, 2π) (float64);
    ``distances_m`` in metres, ``nan`` where there was no return (float64);
    ``qualities`` the device's 6-bit quality values (uint8);
    ``trailing_samples``: samples measured after this revolution's last one that the decoder
    had already received when it emitted it (the next revolution's first nodes; for capsules
    also the capsule kept back to interpolate the next): with the mode's µs per sample and
    the line's time for the last capsule or node, how long before its emission the
    revolution ended.
    """

    angles_rad: npt.NDArray[np.float64]
    distances_m: npt.NDArray[np.float64]
    qualities: npt.NDArray[np.uint8]
    trailing_samples: int = 0


ResponseEvent = (
    Descriptor
    | DeviceInfo
    | DeviceHealth
    | SampleRate
    | LidarConf
    | AccBoardFlag
    | RawResponse
    | Revolution
)
SingleResponse = DeviceInfo | DeviceHealth | SampleRate | LidarConf | AccBoardFlag | RawResponse


def encode_descriptor(descriptor: Descriptor) -> bytes:
    """The 7 bytes of a descriptor; raises ValueError for a length over 30 bits."""
    if not 0 <= descriptor.length < 1 << 30:
        raise ValueError(f"descriptor length {descriptor.length} does not fit 30 bits")
    word = descriptor.length | (descriptor.send_mode & 0x3) << 30
    return SYNC_RESPONSE + struct.pack("<IB", word, descriptor.data_type & 0xFF)


def encode_response(message: SingleResponse) -> bytes:
    """Descriptor and payload of a single response; raises ValueError for a serial number
    that is not 16 bytes."""
    if isinstance(message, DeviceInfo):
        if len(message.serial_number) != 16:
            raise ValueError("serial_number must be 16 bytes")
        payload = (
            bytes(
                (
                    message.model & 0xFF,
                    message.firmware_minor & 0xFF,
                    message.firmware_major & 0xFF,
                    message.hardware & 0xFF,
                )
            )
            + message.serial_number
        )
        data_type = int(DataType.INFO)
    elif isinstance(message, DeviceHealth):
        payload = struct.pack("<BH", message.status & 0xFF, message.error_code & 0xFFFF)
        data_type = int(DataType.HEALTH)
    elif isinstance(message, SampleRate):
        payload = struct.pack("<HH", message.standard_us & 0xFFFF, message.express_us & 0xFFFF)
        data_type = int(DataType.SAMPLERATE)
    elif isinstance(message, LidarConf):
        payload = struct.pack("<I", message.conf_type & 0xFFFFFFFF) + message.data
        data_type = int(DataType.LIDAR_CONF)
    elif isinstance(message, AccBoardFlag):
        payload = struct.pack("<I", message.support_flags & 0xFFFFFFFF)
        data_type = int(DataType.ACC_BOARD_FLAG)
    else:
        payload = message.payload
        data_type = message.data_type
    return encode_descriptor(Descriptor(len(payload), SendMode.SINGLE, data_type)) + payload


def encode_scan_nodes(
    angles_rad: npt.ArrayLike,
    distances_m: npt.ArrayLike,
    qualities: npt.ArrayLike,
    *,
    first_is_start: bool = True,
) -> bytes:
    """Standard scan nodes for a run of measurements (vectorised).

    ``angles_rad`` clockwise from the device's forward direction (any value; taken modulo
    2π); ``distances_m`` in metres; ``qualities`` 0..63 (clipped). ``first_is_start`` sets
    the start flag on the first node. Raises ValueError if the three are not 1-D arrays of
    the same length.
    """
    angles = np.asarray(angles_rad, dtype=np.float64)
    distances = np.asarray(distances_m, dtype=np.float64)
    quality = np.asarray(qualities)
    if angles.ndim != 1 or angles.shape != distances.shape or angles.shape != quality.shape:
        raise ValueError("angles_rad, distances_m and qualities must be 1-D of the same length")
    count = angles.shape[0]
    with np.errstate(invalid="ignore"):
        # non-finite angles become 0 (np.where: nan_to_num costs more than the rest here)
        angle_q6 = np.rint(np.where(np.isfinite(angles), angles, 0.0) / _Q6_TO_RAD)
        angle_q6 = np.mod(angle_q6, _FULL_CIRCLE_Q6).astype(np.uint16)
        distance_q2 = np.rint(distances / _Q2_TO_M)
        returned = np.isfinite(distance_q2) & (distance_q2 >= 1) & (distance_q2 <= 0xFFFF)
    distance_q2 = np.where(returned, distance_q2, 0).astype(np.uint16)
    quality_f = quality.astype(np.float64)
    quality_f[np.isnan(quality_f)] = 0.0  # +-inf are clipped to 63 / 0 below
    quality_u8 = np.where(returned, np.clip(quality_f, 0, 63), 0).astype(np.uint8)
    start = np.zeros(count, dtype=np.uint8)
    if first_is_start and count:
        start[0] = 1
    nodes = np.empty(count, dtype=_NODE_DTYPE)
    nodes["flags"] = (quality_u8 << 2) | ((start ^ 1) << 1) | start
    nodes["angle"] = (angle_q6 << 1) | 1
    nodes["distance"] = distance_q2
    return nodes.tobytes()


def _node_ok(buffer: bytearray, pos: int) -> bool:
    b0 = buffer[pos]
    return bool(((b0 ^ (b0 >> 1)) & 1) and buffer[pos + 1] & 1)


_IDLE, _PAYLOAD, _SCAN, _OTHER_STREAM, _CAPSULES = range(5)
_Q14_TO_RAD = math.pi / 2.0 / 16384.0
_HqPart = tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[np.uint8]]


@dataclass(slots=True)
class _HqRevolution:
    """Samples of the capsule revolution in progress (already in SI units)."""

    started: bool = False
    count: int = 0
    parts: list[_HqPart] = field(default_factory=list)

    def add(self, nodes: caps.HqNodes, lo: int, hi: int) -> None:
        angles = nodes.angle_q14[lo:hi].astype(np.float64) * _Q14_TO_RAD
        dist = nodes.dist_q2[lo:hi]
        distances = dist.astype(np.float64) * _Q2_TO_M
        distances[dist == 0] = np.nan
        self.parts.append((angles, distances, (nodes.quality[lo:hi] >> 2).astype(np.uint8)))
        self.count += hi - lo

    def take(self, trailing: int) -> Revolution:
        parts = self.parts
        rev = Revolution(
            np.concatenate([p[0] for p in parts]),
            np.concatenate([p[1] for p in parts]),
            np.concatenate([p[2] for p in parts]),
            trailing,
        )
        self.clear()
        return rev

    def clear(self) -> None:
        self.parts = []
        self.count = 0


@dataclass(slots=True)
class _RevolutionBuilder:
    """Nodes of the revolution in progress, as wire integers."""

    started: bool = False
    count: int = 0
    angle_q6: list[npt.NDArray[np.uint16]] = field(default_factory=list)
    distance_q2: list[npt.NDArray[np.uint16]] = field(default_factory=list)
    quality: list[npt.NDArray[np.uint8]] = field(default_factory=list)

    def add(
        self, angle: npt.NDArray[np.uint16], dist: npt.NDArray[np.uint16], q: npt.NDArray[np.uint8]
    ) -> None:
        self.angle_q6.append(angle)
        self.distance_q2.append(dist)
        self.quality.append(q)
        self.count += angle.shape[0]

    def take(self, trailing: int) -> Revolution:
        angle = np.concatenate(self.angle_q6) if self.angle_q6 else np.empty(0, np.uint16)
        dist = np.concatenate(self.distance_q2) if self.distance_q2 else np.empty(0, np.uint16)
        quality = np.concatenate(self.quality) if self.quality else np.empty(0, np.uint8)
        self.clear()
        distances = dist.astype(np.float64) * _Q2_TO_M
        distances[dist == 0] = np.nan
        return Revolution(angle.astype(np.float64) * _Q6_TO_RAD, distances, quality, trailing)

    def clear(self) -> None:
        self.angle_q6.clear()
        self.distance_q2.clear()
        self.quality.clear()
        self.count = 0


class ResponseDecoder:
    """Driver-side decoder of everything the device sends.

    Counters: ``dropped_bytes`` (bytes that belong to no descriptor, payload or node),
    ``bad_descriptors`` (A5 5A followed by an impossible descriptor), ``nodes`` decoded,
    ``bad_nodes`` (resynchronisations started by a node failing its checks),
    ``dropped_nodes`` (valid nodes outside a complete revolution), ``revolutions``;
    capsule streams: ``capsules`` that passed their checks, ``bad_capsules``
    (resynchronisations started by a capsule failing its sync nibbles or checksum),
    ``dropped_capsules`` (valid capsules never decoded: kept back when the chain broke).
    """

    def __init__(self) -> None:
        self._buffer = bytearray()
        self._state = _IDLE
        self._descriptor: Descriptor | None = None
        self._synced = True
        self._revolution = _RevolutionBuilder()
        self._hq = _HqRevolution()
        self._unpacker: caps.CapsuleUnpacker | None = None
        #: µs per sample of the scan mode being started (the SDK's plausibility check of
        #: dense and ultra-dense capsules uses it; 0 skips that check).
        self.sample_duration_us = 0.0
        self.capsules = 0
        self.bad_capsules = 0
        self._dropped_capsules = 0
        self.dropped_bytes = 0
        self.bad_descriptors = 0
        self.nodes = 0
        self.bad_nodes = 0
        self.dropped_nodes = 0
        self.revolutions = 0

    def reset(self) -> None:
        """Forget buffered bytes and the scan in progress; wait for a descriptor (call after
        sending STOP or RESET). Counters are kept."""
        self.dropped_bytes += len(self._buffer)
        self._buffer.clear()
        self._drop_revolution()
        self._end_unpacker()
        self._state = _IDLE
        self._descriptor = None

    @property
    def scanning(self) -> bool:
        """True while in a standard scan or capsule stream."""
        return self._state in (_SCAN, _CAPSULES)

    @property
    def dropped_capsules(self) -> int:
        return self._dropped_capsules + (
            self._unpacker.dropped_capsules if self._unpacker is not None else 0
        )

    def feed(self, data: bytes) -> list[ResponseEvent]:
        """Add received bytes; return the events completed by them, in stream order."""
        self._buffer += data
        out: list[ResponseEvent] = []
        pos = 0
        while True:
            if self._state == _SCAN:
                new_pos = self._scan(pos, out)
            elif self._state == _CAPSULES:
                new_pos = self._capsule_stream(pos, out)
            elif self._state == _PAYLOAD:
                new_pos = self._payload(pos, out)
            else:
                new_pos = self._search_descriptor(pos, out)
            if new_pos == pos:
                break
            pos = new_pos
        del self._buffer[:pos]
        return out

    # -- descriptors and single responses

    def _try_descriptor(self, pos: int, out: list[ResponseEvent]) -> int | None:
        """At an A5 5A: the position after an accepted descriptor, ``pos`` to wait for more
        bytes, or None if it is no descriptor."""
        buffer = self._buffer
        if len(buffer) - pos < DESCRIPTOR_LENGTH:
            return pos
        word, data_type = struct.unpack_from("<IB", buffer, pos + 2)
        descriptor = Descriptor(word & 0x3FFFFFFF, word >> 30, data_type)
        shape = _DESCRIPTOR_SHAPES.get(data_type)
        if shape is not None:
            ok = (descriptor.length, descriptor.send_mode) == shape
        else:
            ok = descriptor.send_mode in (0, 1) and 0 < descriptor.length <= MAX_RAW_RESPONSE
        if not ok:
            self.bad_descriptors += 1
            return None
        self._drop_revolution()
        out.append(descriptor)
        self._descriptor = descriptor
        if descriptor.send_mode == SendMode.SINGLE:
            self._state = _PAYLOAD
        elif data_type == DataType.SCAN:
            self._state = _SCAN
            self._synced = True
        elif data_type in caps.CAPSULE_LENGTH:
            self._state = _CAPSULES
            self._synced = True
            self._end_unpacker()
            self._unpacker = caps.CapsuleUnpacker(data_type, self.sample_duration_us)
        else:
            self._state = _OTHER_STREAM
        return pos + DESCRIPTOR_LENGTH

    def _search_descriptor(self, pos: int, out: list[ResponseEvent]) -> int:
        buffer = self._buffer
        while True:
            start = buffer.find(SYNC_RESPONSE, pos)
            if start < 0:
                # Keep a trailing A5: it may be the first half of a sync.
                keep = 1 if pos < len(buffer) and buffer[-1] == SYNC_REQUEST else 0
                self.dropped_bytes += len(buffer) - keep - pos
                return len(buffer) - keep
            self.dropped_bytes += start - pos
            after = self._try_descriptor(start, out)
            if after is None:
                self.dropped_bytes += 1
                pos = start + 1
                continue
            return after

    def _payload(self, pos: int, out: list[ResponseEvent]) -> int:
        descriptor = self._descriptor
        assert descriptor is not None
        end = pos + descriptor.length
        if len(self._buffer) < end:
            return pos
        payload = bytes(self._buffer[pos:end])
        if descriptor.data_type == DataType.INFO:
            out.append(DeviceInfo(payload[0], payload[2], payload[1], payload[3], payload[4:20]))
        elif descriptor.data_type == DataType.HEALTH:
            status, error_code = struct.unpack("<BH", payload)
            out.append(DeviceHealth(status, error_code))
        elif descriptor.data_type == DataType.SAMPLERATE:
            standard_us, express_us = struct.unpack("<HH", payload)
            out.append(SampleRate(standard_us, express_us))
        elif descriptor.data_type == DataType.LIDAR_CONF and len(payload) >= 4:
            out.append(LidarConf(struct.unpack_from("<I", payload)[0], payload[4:]))
        elif descriptor.data_type == DataType.ACC_BOARD_FLAG:
            out.append(AccBoardFlag(struct.unpack("<I", payload)[0]))
        else:
            out.append(RawResponse(descriptor.data_type, payload))
        self._state = _IDLE
        return end

    # -- the scan stream

    def _scan(self, pos: int, out: list[ResponseEvent]) -> int:
        buffer = self._buffer
        end = len(buffer)
        while True:
            if self._synced:
                count = (end - pos) // NODE_LENGTH
                if count == 0:
                    return pos
                nodes = np.frombuffer(buffer, _NODE_DTYPE, count, pos)
                flags = nodes["flags"]
                ok = ((flags ^ (flags >> 1)) & nodes["angle"] & 1).astype(bool)
                good = count if ok.all() else int(np.argmin(ok))
                if good:
                    self._accept(nodes[:good], out)
                    pos += good * NODE_LENGTH
                if good < count:
                    self._synced = False
                    self.bad_nodes += 1
                continue
            # Resynchronising: a descriptor ends the scan; else find RESYNC_NODES good nodes.
            if buffer[pos] == 0xA5 and end - pos >= 2 and buffer[pos + 1] == 0x5A:
                after = self._try_descriptor(pos, out)
                if after is not None:
                    return after
            elif buffer[pos] == 0xA5 and end - pos < 2:
                return pos
            if end - pos < RESYNC_NODES * NODE_LENGTH:
                return pos
            if all(_node_ok(buffer, pos + k * NODE_LENGTH) for k in range(RESYNC_NODES)):
                self._synced = True
                continue
            self.dropped_bytes += 1
            pos += 1

    def _accept(self, nodes: npt.NDArray[np.void], out: list[ResponseEvent]) -> None:
        self.nodes += nodes.shape[0]
        flags: npt.NDArray[np.uint8] = nodes["flags"]
        angle_q6 = (nodes["angle"] >> 1).astype(np.uint16)
        distance_q2: npt.NDArray[np.uint16] = nodes["distance"].copy()
        quality = (flags >> 2).astype(np.uint8)
        starts = np.flatnonzero(flags & 1)
        revolution = self._revolution
        begin = 0
        for start in [*starts.tolist(), nodes.shape[0]]:
            if start > begin:
                if revolution.started:
                    revolution.add(
                        angle_q6[begin:start], distance_q2[begin:start], quality[begin:start]
                    )
                else:
                    self.dropped_nodes += start - begin
            if start == nodes.shape[0]:
                break
            if revolution.started and revolution.count:
                out.append(revolution.take(nodes.shape[0] - start))
                self.revolutions += 1
            revolution.started = True
            begin = start
        if revolution.count > MAX_REVOLUTION_NODES:
            self.dropped_nodes += revolution.count
            revolution.clear()
            revolution.started = False

    def _drop_revolution(self) -> None:
        self.dropped_nodes += self._revolution.count + self._hq.count
        self._revolution.clear()
        self._revolution.started = False
        self._hq.clear()
        self._hq.started = False

    # -- capsule streams (EXPRESS_SCAN answers)

    def _end_unpacker(self) -> None:
        if self._unpacker is not None:
            self._unpacker.break_chain()
            self._dropped_capsules += self._unpacker.dropped_capsules
            self._unpacker = None

    def _capsule_stream(self, pos: int, out: list[ResponseEvent]) -> int:
        """Capsules while in sync, a resynchronisation when not, until the bytes run out or
        a descriptor ends the stream; the position after what was taken."""
        while True:
            step = self._synced_capsules if self._synced else self._resync_capsules
            pos, done = step(pos, out)
            if done:
                return pos

    def _synced_capsules(self, pos: int, out: list[ResponseEvent]) -> tuple[int, bool]:
        """The whole capsules from ``pos`` up to the first bad one (which loses the sync);
        the position after them, and whether to wait for more bytes."""
        unpacker = self._unpacker
        assert unpacker is not None
        buffer = self._buffer
        length = unpacker.length
        end = len(buffer)
        if pos == end:
            return pos, True
        count = (end - pos) // length
        if count == 0:
            return self._capsule_tail(pos, out)
        rows = np.frombuffer(buffer, np.uint8, count * length, pos).reshape(count, length)
        ok = caps.capsules_ok(rows, unpacker.fmt)
        good = count if ok.all() else int(np.argmin(ok))
        if good:
            self.capsules += good
            self._accept_capsules(unpacker.push(rows[:good]), out)
            pos += good * length
        if good < count:
            self._lose_capsule_sync()
        return pos, False

    def _capsule_tail(self, pos: int, out: list[ResponseEvent]) -> tuple[int, bool]:
        """Bytes too short for a capsule: a descriptor (a short answer after the stream
        ended) is taken; a capsule starting A5 5A whose next bytes also read as a descriptor
        is the price (below 1 in 10^6 capsules). What may start a capsule waits for the rest;
        anything else loses the sync."""
        buffer = self._buffer
        end = len(buffer)
        if end - pos >= DESCRIPTOR_LENGTH and buffer[pos : pos + 2] == SYNC_RESPONSE:
            after = self._try_descriptor(pos, out)
            if after is not None:
                return after, True
        if (buffer[pos] >> 4 == 0xA) and (end - pos < 2 or buffer[pos + 1] >> 4 == 5):
            return pos, True
        self._lose_capsule_sync()  # no capsule starts here
        return pos, False

    def _lose_capsule_sync(self) -> None:
        assert self._unpacker is not None
        self._synced = False
        self.bad_capsules += 1
        self._unpacker.break_chain()

    def _resync_capsules(self, pos: int, out: list[ResponseEvent]) -> tuple[int, bool]:
        """Resynchronising: the next byte pair that can start a capsule (sync nibbles A, 5)
        or a descriptor (A5 5A, whose nibbles are the same); in sync again at a good
        capsule. The position reached, and whether to wait for more bytes."""
        unpacker = self._unpacker
        assert unpacker is not None
        buffer = self._buffer
        end = len(buffer)
        if end - pos < 2:
            return pos, True
        window = np.frombuffer(buffer, np.uint8, end - pos, pos)
        starts = np.flatnonzero(((window[:-1] >> 4) == 0xA) & ((window[1:] >> 4) == 0x5))
        if starts.size == 0:
            keep = 1 if (window[-1] >> 4) == 0xA else 0
            self.dropped_bytes += end - pos - keep
            return end - keep, True
        self.dropped_bytes += int(starts[0])
        pos += int(starts[0])
        if buffer[pos] == 0xA5 and buffer[pos + 1] == 0x5A:
            after = self._try_descriptor(pos, out)
            if after is not None:
                return after, True
        length = unpacker.length
        if end - pos < length:
            return pos, True
        row = np.frombuffer(buffer, np.uint8, length, pos).reshape(1, length)
        if caps.capsules_ok(row, unpacker.fmt)[0]:
            self._synced = True
            return pos, False
        self.dropped_bytes += 1
        return pos + 1, False

    def _accept_capsules(
        self, runs: list[tuple[caps.HqNodes, bool]], out: list[ResponseEvent]
    ) -> None:
        hq = self._hq
        assert self._unpacker is not None
        # samples received after each point: those of the later runs and the capsule kept back
        after = sum(nodes.size for nodes, _ in runs) + self._unpacker.samples
        for nodes, reset in runs:
            if reset:  # a new scan (the device's encoder reset): the revolution is lost
                self.dropped_nodes += hq.count
                hq.clear()
                hq.started = False
                continue
            n = nodes.size
            self.nodes += n
            after -= n
            begin = 0
            for start in [*np.flatnonzero(nodes.sync).tolist(), n]:
                if start > begin:
                    if hq.started:
                        hq.add(nodes, begin, start)
                    else:
                        self.dropped_nodes += start - begin
                if start == n:
                    break
                if hq.started and hq.count:
                    out.append(hq.take(n - start + after))
                    self.revolutions += 1
                hq.started = True
                begin = start
            if hq.count > MAX_REVOLUTION_NODES:
                self.dropped_nodes += hq.count
                hq.clear()
                hq.started = False
