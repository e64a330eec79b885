"""The uplink between the robot and a host PC: websocket messages, version 2.

The reference for implementers is ``docs/protocol-uplink.md``; the JSON Schema generated from
these models is checked in as ``protocol/uplink_schema.json``
(regenerate: ``.venv/bin/python -m protocol.uplink > protocol/uplink_schema.json``).

Public API::

    PROTOCOL_VERSION = 2
    MAX_MESSAGE_BYTES                      64 KiB, default limit of one client message
    Role, CommandMode, RobotMode, EventKind, TelemetryKind, ErrorCode, CloseCode   enums
    Hello                                  the client's first message
    SetGoal, Cancel, Stop, Estop, ReleaseEstop, SetMode, SetGait, SetSteering,
    GetMap, SaveMap, Release, Resume, Ping                     commands (``Command``)
    Welcome, Ack, Error                    replies
    Status, Pose, PathMessage, Scan, MapMessage, Joints, Event   telemetry (``Telemetry``)
    ClientMessage, ServerMessage           discriminated unions on ``type``
    parse_client_message(raw) -> ClientMessage     raises UplinkError
    parse_server_message(raw) -> ServerMessage     raises UplinkError
    encode_message(msg) -> str             compact JSON text
    MapTile, encode_map_tile(tile) -> bytes, decode_map_tile(data) -> MapTile
    grid_offset_cells(msg) -> (ox, oy)     the grid's cell offset in the tile lattice
    tile_span(ox, oy, width, height, tile_size) -> (tx0, ty0, tx1, ty1)   tiles over a grid
    json_schema() -> dict

Errors::

    ValueError
    └── UplinkError       code (ErrorCode), field (dotted path or None), message_id

Units and frames: SI units, the unit in every field name; positions in the robot's world frame
(x forward at start, y left), yaw counter-clockwise positive; radians inside the robot, degrees
only where a field name says ``_deg``. Times ``*_s`` are seconds on the robot's clock (the
service's event-loop clock; ``Welcome.server_time_s`` tells a client where that clock stands).

Everything here is pure: no I/O, no clocks. Parsing never raises anything but ``UplinkError``.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterable
from dataclasses import dataclass
from enum import IntEnum, StrEnum
from typing import Annotated, Any, Literal, Self

import numpy as np
import numpy.typing as npt
import pydantic_core
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    JsonValue,
    Strict,
    TypeAdapter,
    ValidationError,
    model_validator,
)

__all__ = [
    "MAP_FRAME_HEADER",
    "MAP_FRAME_MAGIC",
    "MAP_FRAME_VERSION",
    "MAX_MESSAGE_BYTES",
    "MAX_SERVER_MESSAGE_BYTES",
    "PROTOCOL_VERSION",
    "Ack",
    "Cancel",
    "ClientMessage",
    "CloseCode",
    "Command",
    "CommandMode",
    "Error",
    "ErrorCode",
    "Estop",
    "Event",
    "EventKind",
    "GetMap",
    "Hello",
    "Joints",
    "MapMessage",
    "MapTile",
    "PathMessage",
    "Ping",
    "Pose",
    "Release",
    "ReleaseEstop",
    "Resume",
    "RobotMode",
    "Role",
    "SaveMap",
    "Scan",
    "ServerMessage",
    "SetGait",
    "SetGoal",
    "SetMode",
    "SetSteering",
    "Status",
    "Stop",
    "Telemetry",
    "TelemetryKind",
    "TelemetryRates",
    "UplinkError",
    "Welcome",
    "decode_map_tile",
    "encode_map_tile",
    "encode_message",
    "grid_offset_cells",
    "json_schema",
    "parse_client_message",
    "parse_server_message",
    "tile_span",
]

PROTOCOL_VERSION = 2
MAX_MESSAGE_BYTES = 64 * 1024
"""Default limit of one client -> robot message, bytes of UTF-8."""
MAX_SERVER_MESSAGE_BYTES = 16 * 1024 * 1024
"""Default limit a client applies to one robot -> client message, bytes."""

MAX_POINTS = 20_000
"""Most points in a path curve (a 50 m path sampled every 2.5 mm)."""
MAX_BEAMS = 4096
MAX_JOINTS = 64
MAX_TILES = 65_536
MAX_TEXT = 1000
MAX_FAULTS = 64


# --------------------------------------------------------------------------- enums


class Role(StrEnum):
    """A client's role: one operator holds control; observers get telemetry (and may e-stop)."""

    OPERATOR = "operator"
    OBSERVER = "observer"


class CommandMode(StrEnum):
    """The modes a ``set_mode`` command may ask for."""

    IDLE = "idle"
    NAVIGATE = "navigate"
    FOLLOW = "follow"
    EXPLORE = "explore"


class RobotMode(StrEnum):
    """The robot's mission state as reported in ``status.mode``."""

    IDLE = "idle"
    PLANNING = "planning"
    TRACKING = "tracking"
    ARRIVED = "arrived"
    FOLLOWING = "following"
    BACKING = "backing"
    STOPPED = "stopped"
    ESTOP = "estop"
    FAULT = "fault"


class EventKind(StrEnum):
    """What an ``event`` message reports."""

    GOAL_ACCEPTED = "goal_accepted"
    GOAL_REACHED = "goal_reached"
    GOAL_CANCELLED = "goal_cancelled"
    PATH_PLANNED = "path_planned"
    PLANNING_FAILED = "planning_failed"
    TARGET_LOST = "target_lost"
    MODE_CHANGED = "mode_changed"
    STOPPED = "stopped"
    ESTOP = "estop"
    ESTOP_RELEASED = "estop_released"
    FAULT_RAISED = "fault_raised"
    FAULT_CLEARED = "fault_cleared"
    OPERATOR_CHANGED = "operator_changed"
    LINK_LOST = "link_lost"
    MAP_SAVED = "map_saved"
    FRONTIER_CHOSEN = "frontier_chosen"
    EXPLORATION_DONE = "exploration_done"
    INFO = "info"


class TelemetryKind(StrEnum):
    """The telemetry streams; the value is the message's ``type``."""

    STATUS = "status"
    POSE = "pose"
    PATH = "path"
    SCAN = "scan"
    MAP = "map"
    JOINTS = "joints"
    EVENT = "event"


class ErrorCode(StrEnum):
    """``error.code``: why a message was refused (docs/protocol-uplink.md, "Error codes")."""

    MALFORMED = "malformed"  # not UTF-8, not JSON, or not a JSON object
    TOO_LARGE = "too_large"  # longer than the robot's max message size
    UNKNOWN_TYPE = "unknown_type"  # "type" missing or not a message this side accepts
    INVALID_FIELD = "invalid_field"  # a field missing, of the wrong type or out of range
    UNSUPPORTED_PROTOCOL = "unsupported_protocol"  # hello with another protocol version
    HANDSHAKE_REQUIRED = "handshake_required"  # first message was not hello
    AUTH_FAILED = "auth_failed"  # wrong token
    OPERATOR_BUSY = "operator_busy"  # another client holds control
    NOT_OPERATOR = "not_operator"  # the command needs the operator role
    RATE_LIMITED = "rate_limited"  # over the per-connection command rate
    INVALID_STATE = "invalid_state"  # not allowed in the robot's current mode
    GOAL_REJECTED = "goal_rejected"  # goal in an obstacle, off the map, unreachable
    INVALID_PARAMETER = "invalid_parameter"  # the robot refused a parameter value
    REJECTED = "rejected"  # refused for another reason given in the message
    UNAVAILABLE = "unavailable"  # the data asked for does not exist yet (no map)
    INTERNAL = "internal"  # the robot failed to carry the command out (a bug)


class CloseCode(IntEnum):
    """Websocket close codes the robot uses (4000-4999 are the application's own)."""

    NORMAL = 1000
    GOING_AWAY = 1001  # the robot's service is shutting down
    MESSAGE_TOO_BIG = 1009  # a frame above the hard frame limit (the library closes)
    INTERNAL_ERROR = 1011
    HELLO_TIMEOUT = 4001  # no hello within hello_timeout_s
    HANDSHAKE_FAILED = 4002  # the first message was not a valid hello
    AUTH_FAILED = 4003  # wrong token
    UNSUPPORTED_PROTOCOL = 4004  # hello.protocol is not PROTOCOL_VERSION
    OPERATOR_BUSY = 4005  # hello asked for operator while another client holds control


# --------------------------------------------------------------------------- field types

_MODEL_CONFIG = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)

Num = Annotated[float, Strict()]
"""A finite JSON number (integers accepted; strings, booleans, NaN and infinities refused)."""
Int = Annotated[int, Strict()]
Flag = Annotated[bool, Strict()]
Text = Annotated[str, Strict(), Field(max_length=MAX_TEXT)]
Name = Annotated[str, Strict(), Field(min_length=1, max_length=64)]
Coordinate = Annotated[float, Strict(), Field(ge=-1e5, le=1e5)]
"""A world coordinate, metres (|value| <= 100 km)."""
Stamp = Annotated[float, Strict(), Field(ge=0.0)]
TileIndex = Annotated[int, Strict(), Field(ge=-(2**31), le=2**31 - 1)]
Point = tuple[Coordinate, Coordinate]
"""[x_m, y_m] in the world frame."""
MessageId = (
    Annotated[int, Strict(), Field(ge=-(2**53), le=2**53)]
    | Annotated[str, Strict(), Field(min_length=1, max_length=64)]
)
"""A client-chosen command id: an integer (|id| <= 2**53) or a string of 1..64 characters."""

_MAP_NAME_PATTERN = r"^[A-Za-z0-9_-][A-Za-z0-9_.-]{0,63}$"


class _Model(BaseModel):
    model_config = _MODEL_CONFIG


# --------------------------------------------------------------------------- client -> robot


class Hello(_Model):
    """The client's first message: protocol version, the shared token and the role it wants."""

    type: Literal["hello"] = "hello"
    protocol: Int = PROTOCOL_VERSION
    token: Annotated[str, Strict(), Field(min_length=1, max_length=256)]
    role: Role = Role.OBSERVER
    client_name: Annotated[str, Strict(), Field(max_length=64)] = ""


class _Command(_Model):
    id: MessageId


class SetGoal(_Command):
    """Navigate to (x_m, y_m) in the world frame; ``yaw_deg`` the optional final heading."""

    type: Literal["set_goal"] = "set_goal"
    x_m: Coordinate
    y_m: Coordinate
    yaw_deg: Annotated[float, Strict(), Field(ge=-360.0, le=360.0)] | None = None


class Cancel(_Command):
    """Drop the current goal or stop following; the robot goes idle."""

    type: Literal["cancel"] = "cancel"


class Stop(_Command):
    """Stop moving now, keeping the mission (a controlled stop, not an e-stop)."""

    type: Literal["stop"] = "stop"


class Estop(_Command):
    """Emergency stop: joints stop at once; any authenticated client may send it."""

    type: Literal["estop"] = "estop"


class ReleaseEstop(_Command):
    """Leave the e-stop into the stopped mode (the robot does not move by itself)."""

    type: Literal["release_estop"] = "release_estop"


class SetMode(_Command):
    """Switch mode: idle, navigate (to the current goal), follow (the round target) or explore
    (frontier after frontier on its own; ``return_home`` overrides the robot's setting of
    whether it drives back to its start when done, and is refused with any other mode)."""

    type: Literal["set_mode"] = "set_mode"
    mode: CommandMode
    return_home: Annotated[bool, Strict()] | None = None

    @model_validator(mode="after")
    def _home_only_when_exploring(self) -> SetMode:
        if self.return_home is not None and self.mode is not CommandMode.EXPLORE:
            raise ValueError("return_home goes only with mode explore")
        return self


class SetGait(_Command):
    """Creeping-gait parameters (paper eq. 5); omitted fields keep their value."""

    type: Literal["set_gait"] = "set_gait"
    amplitude_deg: Annotated[float, Strict(), Field(ge=0.0, le=60.0)] | None = None
    temporal_freq_radps: Annotated[float, Strict(), Field(ge=0.0, le=20.0)] | None = None
    spatial_freq_rad: Annotated[float, Strict(), Field(gt=0.0, le=math.pi)] | None = None

    @model_validator(mode="after")
    def _one_field(self) -> Self:
        values = (self.amplitude_deg, self.temporal_freq_radps, self.spatial_freq_rad)
        if all(v is None for v in values):
            raise ValueError("set_gait needs at least one parameter")
        return self


class SetSteering(_Command):
    """LOS guidance and PD steering parameters (paper eq. 3-4, 7-8); omitted fields keep theirs.

    ``k_p`` (1), ``k_d_s`` (s), ``u_lim_deg`` the steering clamp, ``r_los_m`` the LOS circle
    radius, ``r_ac_m`` the waypoint acceptance radius.
    """

    type: Literal["set_steering"] = "set_steering"
    k_p: Annotated[float, Strict(), Field(ge=0.0, le=100.0)] | None = None
    k_d_s: Annotated[float, Strict(), Field(ge=0.0, le=100.0)] | None = None
    u_lim_deg: Annotated[float, Strict(), Field(gt=0.0, le=90.0)] | None = None
    r_los_m: Annotated[float, Strict(), Field(gt=0.0, le=50.0)] | None = None
    r_ac_m: Annotated[float, Strict(), Field(gt=0.0, le=50.0)] | None = None

    @model_validator(mode="after")
    def _one_field(self) -> Self:
        values = (self.k_p, self.k_d_s, self.u_lim_deg, self.r_los_m, self.r_ac_m)
        if all(v is None for v in values):
            raise ValueError("set_steering needs at least one parameter")
        return self


class GetMap(_Command):
    """Ask for the full map: an ack, then a ``map`` message with ``full`` true and its tiles."""

    type: Literal["get_map"] = "get_map"


class SaveMap(_Command):
    """Save the robot's map on the robot (PGM + YAML) under ``name`` (a plain file stem)."""

    type: Literal["save_map"] = "save_map"
    name: Annotated[str, Strict(), Field(pattern=_MAP_NAME_PATTERN)] | None = None


class Release(_Command):
    """Give up operator control; the connection stays open as an observer."""

    type: Literal["release"] = "release"


class Resume(_Command):
    """Clear a fault once the devices are healthy again (the robot then stops, or replans)."""

    type: Literal["resume"] = "resume"


class Ping(_Command):
    """Liveness and latency probe; the ack's result holds ``server_time_s``."""

    type: Literal["ping"] = "ping"


_Commands = (
    SetGoal
    | Cancel
    | Stop
    | Estop
    | ReleaseEstop
    | SetMode
    | SetGait
    | SetSteering
    | GetMap
    | SaveMap
    | Release
    | Resume
    | Ping
)
Command = Annotated[_Commands, Field(discriminator="type")]
ClientMessage = Annotated[Hello | _Commands, Field(discriminator="type")]


# --------------------------------------------------------------------------- robot -> client


class TelemetryRates(_Model):
    """The robot's telemetry rates for one client, Hz (path and events are sent on change)."""

    status_hz: Annotated[float, Strict(), Field(gt=0.0, le=1000.0)]
    pose_hz: Annotated[float, Strict(), Field(gt=0.0, le=1000.0)]
    joints_hz: Annotated[float, Strict(), Field(gt=0.0, le=1000.0)]
    scan_hz: Annotated[float, Strict(), Field(gt=0.0, le=1000.0)]
    map_hz: Annotated[float, Strict(), Field(gt=0.0, le=1000.0)]


class Welcome(_Model):
    """The robot's answer to a good hello; ``role`` is the role granted.

    ``command_burst`` is the command token bucket's depth (with ``command_rate_limit_hz``),
    ``hello_timeout_s`` how long the robot waits for a hello, ``link_loss_timeout_s`` how long
    the operator may stay silent while the robot moves before it stops (null: it carries on).
    """

    type: Literal["welcome"] = "welcome"
    protocol: Int = PROTOCOL_VERSION
    robot_name: Name
    joint_count: Annotated[int, Strict(), Field(ge=1, le=MAX_JOINTS)]
    role: Role
    server_time_s: Stamp
    max_message_bytes: Annotated[int, Strict(), Field(ge=256)]
    command_rate_limit_hz: Annotated[float, Strict(), Field(gt=0.0)]
    rates: TelemetryRates
    command_burst: Annotated[int, Strict(), Field(ge=1)] | None = None
    hello_timeout_s: Annotated[float, Strict(), Field(gt=0.0)] | None = None
    link_loss_timeout_s: Annotated[float, Strict(), Field(gt=0.0)] | None = None


class Ack(_Model):
    """A command was accepted; ``result`` holds command-specific data (or null)."""

    type: Literal["ack"] = "ack"
    id: MessageId
    result: dict[str, JsonValue] | None = None


class Error(_Model):
    """A message was refused: ``id`` of the command (null if unknown), a code, a human message,
    and ``field``, the dotted path of the offending field when one is to blame."""

    type: Literal["error"] = "error"
    id: MessageId | None = None
    code: ErrorCode
    message: Text
    field: Annotated[str, Strict(), Field(max_length=200)] | None = None


class LidarScanStatus(_Model):
    """The LiDAR's scan: its mode's ``name`` (null before the device named it), the mode's
    ``sample_rate_hz`` and the beams of the last revolution."""

    mode: Name | None = None
    sample_rate_hz: Annotated[float, Strict(), Field(ge=0.0, le=1e6)] = 0.0
    beams_per_revolution: Annotated[int, Strict(), Field(ge=0, le=1_000_000)] = 0


class Status(_Model):
    """Robot health at ``stamp_s``: mode, battery, faults, loop health, link and progress.

    ``loop_lateness_p99_ms`` is the 99th percentile of the control loop's tick lateness over the
    last window, ``loop_lag_ms`` the event loop's current lag; ``speed_mps`` the head's speed
    over ground, ``cross_track_m`` the signed distance from the path (positive = left of it),
    ``goal`` the current goal [x_m, y_m]; ``target`` the tracked target's centre [x_m, y_m]
    while following one; ``devices`` each device's driver state (``starting``, ``running``,
    ``stalled``, ``unplugged``, ``device_error``, ``stopped``) by device name. Unknown values
    are null.
    """

    type: Literal["status"] = "status"
    stamp_s: Stamp
    mode: RobotMode
    estopped: Flag = False
    battery_v: Annotated[float, Strict(), Field(ge=0.0, le=1000.0)] | None = None
    faults: Annotated[list[Name], Field(max_length=MAX_FAULTS)] = []
    loop_lateness_p99_ms: Annotated[float, Strict(), Field(ge=0.0)] = 0.0
    loop_lag_ms: Annotated[float, Strict(), Field(ge=0.0)] = 0.0
    operator_present: Flag = False
    uptime_s: Stamp = 0.0
    speed_mps: Annotated[float, Strict(), Field(ge=0.0, le=100.0)] | None = None
    cross_track_m: Annotated[float, Strict(), Field(ge=-1e5, le=1e5)] | None = None
    goal: Point | None = None
    target: Point | None = None
    devices: Annotated[dict[Name, Name], Field(max_length=16)] = {}
    lidar: LidarScanStatus | None = None


class Pose(_Model):
    """The robot's (head's) pose estimate in the world frame.

    ``covariance`` is the 3x3 covariance of (x_m, y_m, yaw_rad), row-major (m², m·rad, rad²).
    """

    type: Literal["pose"] = "pose"
    stamp_s: Stamp
    x_m: Coordinate
    y_m: Coordinate
    yaw_rad: Annotated[float, Strict(), Field(ge=-4.0, le=4.0)]
    covariance: Annotated[list[Num], Field(min_length=9, max_length=9)] = [0.0] * 9


class PathMessage(_Model):
    """The planned path: the planner's corners and the smooth curve the tracker follows,
    each a list of [x_m, y_m] in the world frame. Both empty: no path."""

    type: Literal["path"] = "path"
    stamp_s: Stamp
    waypoints: Annotated[list[Point], Field(max_length=MAX_POINTS)]
    curve: Annotated[list[Point], Field(max_length=MAX_POINTS)]


class ScanPose(_Model):
    """A planar pose: x_m, y_m (metres, world frame), yaw_rad (counter-clockwise)."""

    x_m: Coordinate
    y_m: Coordinate
    yaw_rad: Annotated[float, Strict(), Field(ge=-4.0, le=4.0)]


class Scan(_Model):
    """One decimated LiDAR revolution in the laser frame (x forward, y left).

    ``angles_rad`` counter-clockwise from the laser's x axis; ``ranges_m`` null where the beam
    returned nothing; ``pose`` the laser's pose in the world frame when the scan was taken.
    """

    type: Literal["scan"] = "scan"
    stamp_s: Stamp
    pose: ScanPose
    angles_rad: Annotated[list[Num], Field(max_length=MAX_BEAMS)]
    ranges_m: Annotated[
        list[Annotated[float, Strict(), Field(ge=0.0)] | None], Field(max_length=MAX_BEAMS)
    ]

    @model_validator(mode="after")
    def _same_length(self) -> Self:
        if len(self.angles_rad) != len(self.ranges_m):
            raise ValueError("angles_rad and ranges_m must have the same length")
        return self


class MapMessage(_Model):
    """Occupancy-grid metadata; the cells follow in binary frames, one per listed tile.

    The grid has ``width`` columns (world x) and ``height`` rows (world y); cell [0, 0] has its
    lower-left corner at (origin_x_m, origin_y_m); cells are ``resolution_m`` square. Tiles of
    ``tile_size_cells`` square sit on a lattice fixed in the world for the map's life: tile
    (tx, ty) has its lower-left corner at ``(tile_origin_x_m + tx·T·r, tile_origin_y_m +
    ty·T·r)``, and the grid's origin lies a whole number of cells from the tile origin
    (``grid_offset_cells``). ``full`` true: reset the grid to unknown and apply the tiles
    (tiles that are entirely unknown may be left out); false: the grid of the previous version
    grown to this one's extent (it never shrinks in a diff), then the tiles applied. ``tiles``
    lists [tx, ty] of each tile frame that follows, each overlapping the grid. ``version``
    increases whenever the map changes.
    """

    type: Literal["map"] = "map"
    stamp_s: Stamp
    version: Annotated[int, Strict(), Field(ge=0, le=2**32 - 1)]
    resolution_m: Annotated[float, Strict(), Field(gt=0.0, le=100.0)]
    origin_x_m: Coordinate
    origin_y_m: Coordinate
    width: Annotated[int, Strict(), Field(ge=1, le=65535)]
    height: Annotated[int, Strict(), Field(ge=1, le=65535)]
    tile_size_cells: Annotated[int, Strict(), Field(ge=1, le=4096)]
    tile_origin_x_m: Coordinate
    tile_origin_y_m: Coordinate
    full: Flag
    tiles: Annotated[list[tuple[TileIndex, TileIndex]], Field(max_length=MAX_TILES)]

    @model_validator(mode="after")
    def _tiles_in_grid(self) -> Self:
        ox, oy = grid_offset_cells(self)
        tx0, ty0, tx1, ty1 = tile_span(ox, oy, self.width, self.height, self.tile_size_cells)
        if any(not (tx0 <= tx < tx1 and ty0 <= ty < ty1) for tx, ty in self.tiles):
            raise ValueError(
                f"tile outside the grid (its tiles are x {tx0}..{tx1 - 1}, y {ty0}..{ty1 - 1})"
            )
        if len(set(self.tiles)) != len(self.tiles):
            raise ValueError("tiles must be unique")
        return self


class Joints(_Model):
    """Joint targets sent to the FPGA and the angles it measured, degrees, joint 1 first."""

    type: Literal["joints"] = "joints"
    stamp_s: Stamp
    targets_deg: Annotated[list[Num], Field(max_length=MAX_JOINTS)]
    actual_deg: Annotated[list[Num], Field(max_length=MAX_JOINTS)]


class Event(_Model):
    """Something happened: ``kind``, a human ``message``, optional structured ``data``."""

    type: Literal["event"] = "event"
    stamp_s: Stamp
    kind: EventKind
    message: Text = ""
    data: dict[str, JsonValue] | None = None


Telemetry = Annotated[
    Status | Pose | PathMessage | Scan | MapMessage | Joints | Event, Field(discriminator="type")
]
ServerMessage = Annotated[
    Welcome | Ack | Error | Status | Pose | PathMessage | Scan | MapMessage | Joints | Event,
    Field(discriminator="type"),
]

_CLIENT_TYPES: dict[str, type[_Model]] = {
    m.model_fields["type"].default: m
    for m in (
        Hello,
        SetGoal,
        Cancel,
        Stop,
        Estop,
        ReleaseEstop,
        SetMode,
        SetGait,
        SetSteering,
        GetMap,
        SaveMap,
        Release,
        Resume,
        Ping,
    )
}
_SERVER_TYPES: dict[str, type[_Model]] = {
    m.model_fields["type"].default: m
    for m in (Welcome, Ack, Error, Status, Pose, PathMessage, Scan, MapMessage, Joints, Event)
}


# --------------------------------------------------------------------------- parse / encode


class UplinkError(ValueError):
    """A message was refused. ``code`` says why, ``field`` names the offending field (dotted
    path, e.g. ``"amplitude_deg"`` or ``"curve.3.0"``) or is None, ``message_id`` is the
    message's ``id`` when it could be read (so a reply can name the command)."""

    def __init__(
        self,
        code: ErrorCode,
        message: str,
        *,
        field: str | None = None,
        message_id: int | str | None = None,
    ) -> None:
        super().__init__(message)
        self.code = code
        self.message = message
        self.field = field
        self.message_id = message_id


def _read_id(obj: dict[str, Any]) -> int | str | None:
    raw = obj.get("id")
    if type(raw) is int and abs(raw) <= 2**53:
        return raw
    if type(raw) is str and 0 < len(raw) <= 64:
        return raw
    return None


TOO_LARGE_ID_FACTOR = 16
"""A message above ``max_bytes`` but at most this many times it is still parsed, to name its
``id`` in the ``too_large`` reply (1 MiB with the default limit, the server's frame limit)."""


def _salvage_id(raw: str | bytes, size: int, max_bytes: int) -> int | str | None:
    """The id of a message refused as too large, when it is JSON and small enough to read."""
    if size > TOO_LARGE_ID_FACTOR * max_bytes:
        return None
    try:
        obj = pydantic_core.from_json(raw, allow_inf_nan=True)
    except ValueError:
        return None
    return _read_id(obj) if isinstance(obj, dict) else None


def _not_json(raw: str | bytes, exc: ValueError) -> UplinkError:
    """The ``malformed`` error of text that is not JSON. When it is JSON but for ``NaN`` or
    ``Infinity`` (which JSON has not), the error names the message's id and the first field
    holding one."""
    try:
        obj = pydantic_core.from_json(raw, allow_inf_nan=True)
    except ValueError:
        return UplinkError(ErrorCode.MALFORMED, f"not valid JSON: {exc}")
    if not isinstance(obj, dict):
        return UplinkError(ErrorCode.MALFORMED, f"not valid JSON: {exc}")
    field = _non_finite_path(obj)
    where = f" in {field!r}" if field else ""
    return UplinkError(
        ErrorCode.MALFORMED,
        f"not valid JSON: NaN and Infinity are not JSON numbers{where}",
        field=field,
        message_id=_read_id(obj),
    )


def _non_finite_path(value: Any, path: tuple[str, ...] = ()) -> str | None:
    """The dotted path of the first non-finite float in a parsed JSON value, or None."""
    if isinstance(value, float) and not math.isfinite(value):
        return ".".join(path) or None
    items: Iterable[tuple[str, Any]] = ()
    if isinstance(value, dict):
        items = ((str(k), v) for k, v in value.items())
    elif isinstance(value, list):
        items = ((str(i), v) for i, v in enumerate(value))
    for key, item in items:
        found = _non_finite_path(item, (*path, key))
        if found is not None:
            return found
    return None


_UNION_TAGS = frozenset({"int", "str", "float", "bool", "none", "list", "dict", "tuple"})


def _field_path(loc: tuple[int | str, ...]) -> str | None:
    """The dotted field path of a pydantic error location, without pydantic's union tags."""
    parts = [
        str(p) for p in loc if isinstance(p, int) or (p.isidentifier() and p not in _UNION_TAGS)
    ]
    return ".".join(parts) or None


def _parse(raw: str | bytes, table: dict[str, type[_Model]], max_bytes: int, side: str) -> _Model:
    if not isinstance(raw, str | bytes):
        raise UplinkError(ErrorCode.MALFORMED, "a message must be text or bytes")
    # A str has at least one UTF-8 byte per character: cheap early refusal before encoding.
    size = len(raw) if isinstance(raw, bytes) or len(raw) > max_bytes else len(raw.encode())
    if size > max_bytes:
        raise UplinkError(
            ErrorCode.TOO_LARGE,
            f"message of {size} bytes exceeds the limit of {max_bytes}",
            message_id=_salvage_id(raw, size, max_bytes),
        )
    try:
        obj = pydantic_core.from_json(raw, allow_inf_nan=False)
    except ValueError as exc:
        raise _not_json(raw, exc) from None
    if not isinstance(obj, dict):
        raise UplinkError(ErrorCode.MALFORMED, "a message must be a JSON object")
    message_id = _read_id(obj)
    kind = obj.get("type")
    if not isinstance(kind, str):
        raise UplinkError(
            ErrorCode.UNKNOWN_TYPE, 'missing "type"', field="type", message_id=message_id
        )
    model = table.get(kind)
    if model is None:
        known = ", ".join(sorted(table))
        raise UplinkError(
            ErrorCode.UNKNOWN_TYPE,
            f"unknown {side} message type {kind[:40]!r} (known: {known})",
            field="type",
            message_id=message_id,
        )
    if model is Hello or model is Welcome:
        version = obj.get("protocol", PROTOCOL_VERSION)
        if type(version) is int and version != PROTOCOL_VERSION:
            raise UplinkError(
                ErrorCode.UNSUPPORTED_PROTOCOL,
                f"protocol {version} is not supported (this side speaks {PROTOCOL_VERSION})",
                field="protocol",
            )
    try:
        return model.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        field = _field_path(first["loc"])
        where = f" in {field!r}" if field else ""
        raise UplinkError(
            ErrorCode.INVALID_FIELD,
            f"{kind}: {first['msg']}{where}",
            field=field,
            message_id=message_id,
        ) from None


def parse_client_message(raw: str | bytes, *, max_bytes: int = MAX_MESSAGE_BYTES) -> ClientMessage:
    """A validated client -> robot message from one websocket message; raises ``UplinkError``."""
    return _parse(raw, _CLIENT_TYPES, max_bytes, "client")  # type: ignore[return-value]


def parse_server_message(
    raw: str | bytes, *, max_bytes: int = MAX_SERVER_MESSAGE_BYTES
) -> ServerMessage:
    """A validated robot -> client message from one websocket message; raises ``UplinkError``."""
    return _parse(raw, _SERVER_TYPES, max_bytes, "server")  # type: ignore[return-value]


def encode_message(msg: BaseModel) -> str:
    """Compact JSON text of a message (all fields, defaults included)."""
    return msg.model_dump_json()


# --------------------------------------------------------------------------- map tiles

MAP_FRAME_MAGIC = b"SNKM"
MAP_FRAME_VERSION = 2
MAP_FRAME_HEADER = struct.Struct("<4sBBHIiiHH")
"""magic, frame version, flags, reserved, map version, tile x, tile y, width, height."""

_OFFSET_TOLERANCE_CELLS = 1e-3


def grid_offset_cells(msg: MapMessage) -> tuple[int, int]:
    """(ox, oy): the grid's cell [0, 0] is cell (ox, oy) of the tile lattice (tile (tx, ty)
    holds lattice cells tx·T .. tx·T + T - 1 along x). Raises ValueError when the grid's
    origin is not a whole number of cells from the tile origin."""
    out = []
    for origin, tile_origin in (
        (msg.origin_x_m, msg.tile_origin_x_m),
        (msg.origin_y_m, msg.tile_origin_y_m),
    ):
        cells = (origin - tile_origin) / msg.resolution_m
        whole = round(cells)
        if abs(cells - whole) > _OFFSET_TOLERANCE_CELLS or abs(whole) > 2**40:
            raise ValueError("the grid's origin is not a whole number of cells from the tiles'")
        out.append(int(whole))
    return out[0], out[1]


def tile_span(
    ox: int, oy: int, width: int, height: int, tile_size: int
) -> tuple[int, int, int, int]:
    """(tx0, ty0, tx1, ty1): the tiles tx0 <= tx < tx1, ty0 <= ty < ty1 overlapping a grid of
    width x height cells whose cell [0, 0] is lattice cell (ox, oy)."""
    return (
        ox // tile_size,
        oy // tile_size,
        -(-(ox + width) // tile_size),
        -(-(oy + height) // tile_size),
    )


@dataclass(frozen=True, slots=True)
class MapTile:
    """One tile of map cells: ``cells`` int8 [row, column], T x T, its cell [0, 0] at lattice
    cell (tx·T, ty·T); values -1 (unknown) or 0..100 (occupancy percent: 0 free, 100
    occupied), as in ROS OccupancyGrid. ``version``: the map version at which the tile last
    changed."""

    version: int
    tx: int
    ty: int
    cells: npt.NDArray[np.int8]

    @property
    def size(self) -> int:
        return int(self.cells.shape[0])


def encode_map_tile(tile: MapTile) -> bytes:
    """The binary websocket frame of one tile: a 24-byte header, then the int8 cells row by row.

    Header (little-endian): ``b"SNKM"``, u8 frame version (2), u8 flags (0), u16 reserved (0),
    u32 map version, i32 tile x, i32 tile y, u16 width, u16 height (width = height = T).
    """
    cells = np.ascontiguousarray(tile.cells, dtype=np.int8)
    if cells.ndim != 2 or cells.size == 0 or cells.shape[0] != cells.shape[1]:
        raise ValueError("tile cells must be a non-empty square 2-D array")
    header = MAP_FRAME_HEADER.pack(
        MAP_FRAME_MAGIC,
        MAP_FRAME_VERSION,
        0,
        0,
        tile.version,
        tile.tx,
        tile.ty,
        cells.shape[1],
        cells.shape[0],
    )
    return header + cells.tobytes()


def decode_map_tile(data: bytes) -> MapTile:
    """A tile from its binary frame; raises ``UplinkError`` (code malformed) on a bad frame."""
    if len(data) < MAP_FRAME_HEADER.size:
        raise UplinkError(ErrorCode.MALFORMED, f"map frame of {len(data)} bytes is too short")
    magic, frame_version, _flags, _reserved, version, tx, ty, width, height = (
        MAP_FRAME_HEADER.unpack_from(data)
    )
    if magic != MAP_FRAME_MAGIC:
        raise UplinkError(
            ErrorCode.MALFORMED, f"map frame magic {magic!r} is not {MAP_FRAME_MAGIC!r}"
        )
    if frame_version != MAP_FRAME_VERSION:
        raise UplinkError(ErrorCode.MALFORMED, f"map frame version {frame_version} unsupported")
    expected = MAP_FRAME_HEADER.size + width * height
    if width == 0 or width != height or len(data) != expected:
        raise UplinkError(
            ErrorCode.MALFORMED,
            f"map frame of {len(data)} bytes, expected {expected} for a {width} x {height} tile "
            "(tiles are square)",
        )
    cells = np.frombuffer(data, dtype=np.int8, offset=MAP_FRAME_HEADER.size).reshape(height, width)
    if np.any((cells < -1) | (cells > 100)):
        raise UplinkError(ErrorCode.MALFORMED, "map cell values must be -1 or 0..100")
    return MapTile(version=version, tx=tx, ty=ty, cells=cells)


# --------------------------------------------------------------------------- schema

_ALL_MESSAGES: TypeAdapter[Any] = TypeAdapter(
    Annotated[
        Hello
        | SetGoal
        | Cancel
        | Stop
        | Estop
        | ReleaseEstop
        | SetMode
        | SetGait
        | SetSteering
        | GetMap
        | SaveMap
        | Release
        | Resume
        | Ping
        | Welcome
        | Ack
        | Error
        | Status
        | Pose
        | PathMessage
        | Scan
        | MapMessage
        | Joints
        | Event,
        Field(discriminator="type"),
    ]
)


def json_schema() -> dict[str, Any]:
    """The JSON Schema (draft 2020-12) of every uplink message, both directions."""
    schema: dict[str, Any] = {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": f"Snake robot uplink, protocol {PROTOCOL_VERSION}",
        "description": (
            "Every JSON text message of the robot <-> host websocket; 'type' discriminates. "
            "See docs/protocol-uplink.md."
        ),
    }
    schema.update(_ALL_MESSAGES.json_schema(mode="validation"))
    return schema


if __name__ == "__main__":
    import json

    print(json.dumps(json_schema(), indent=2, sort_keys=True))
