"""Reading recordings back: every complete message, also from a file a crash cut short.

:func:`read_messages` walks the file with the ``mcap`` library's ``StreamReader`` (record by
record, no footer needed): a file cut anywhere, as a power cut leaves it, reads up to its last
complete chunk, and ``Recording.complete`` says whether the footer was reached.
:func:`scan_from_message` and :func:`imu_from_message` turn ``/scan`` and ``/imu`` messages
back into the service's own types, exactly (the replay's inputs).
"""

from __future__ import annotations

import base64
import json
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.records import Channel, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader

from onboard.datatypes import ImuSample, LaserScan


class RecordingError(ValueError):
    """The file is not a recording we can read at all (not MCAP, or not ours)."""


@dataclass(frozen=True, slots=True)
class RecordedMessage:
    """One message: its channel's topic and schema name, MCAP log time (ns), decoded JSON."""

    topic: str
    schema_name: str
    log_time_ns: int
    data: dict[str, Any]


@dataclass(slots=True)
class Recording:
    """The complete messages of one file in file order; ``complete`` False for a cut file
    (``problem`` says where reading stopped)."""

    messages: list[RecordedMessage] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    complete: bool = False
    problem: str = ""

    def topic(self, name: str) -> list[RecordedMessage]:
        return [m for m in self.messages if m.topic == name]

    def schemas(self) -> dict[str, str]:
        """topic -> schema name, for every channel with a message."""
        return {m.topic: m.schema_name for m in self.messages}


def read_messages(path: Path) -> Recording:
    """Every complete message of the MCAP file at ``path`` (raises :class:`RecordingError`
    only if it is not MCAP at all, OSError if it cannot be opened)."""
    out = Recording()
    schemas: dict[int, str] = {}
    channels: dict[int, tuple[str, str]] = {}
    with path.open("rb") as f:
        reader = StreamReader(f, record_size_limit=1 << 30)
        records = reader.records
        while True:
            try:
                record = next(records)
            except StopIteration:
                break
            except (McapError, EOFError, struct.error, ValueError) as exc:
                if not out.messages and not channels and not schemas:
                    raise RecordingError(f"{path}: not an MCAP file ({exc})") from None
                out.problem = f"cut short after {len(out.messages)} messages ({exc or 'end'})"
                break
            if isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                channels[record.id] = (record.topic, schemas.get(record.schema_id, ""))
            elif isinstance(record, Message):
                topic, schema_name = channels.get(record.channel_id, ("", ""))
                try:
                    data = json.loads(record.data)
                except ValueError:
                    continue
                out.messages.append(RecordedMessage(topic, schema_name, record.log_time, data))
            elif isinstance(record, Metadata):
                out.metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                out.complete = True
    return out


def undelta_bits(text: str) -> np.ndarray[Any, Any]:
    """The float64 values ``onboard.recorder.hook.delta_bits`` wrote, bit for bit."""
    steps = np.frombuffer(base64.b64decode(text), dtype="<u8")
    return np.cumsum(steps, dtype="<u8").view("<f8").astype(np.float64)


def scan_from_message(data: dict[str, Any]) -> LaserScan:
    """The scan the service saw, from a ``/scan`` message with its exact beams; without them
    (``scan_exact = false``) the Foxglove fields: beams at equal steps, 0 = no return."""
    ranges = np.asarray(data["ranges"], dtype=np.float64)
    ranges[~(ranges > 0.0)] = np.nan
    intensities = data.get("intensities") or []
    quality = np.asarray(intensities, dtype=np.uint8) if len(intensities) else None
    if "angles_delta_bits" in data:
        angles = undelta_bits(data["angles_delta_bits"])
        packed = data.get("point_times_delta_bits")
        times = undelta_bits(packed) if packed is not None else None
        stamp = float(data["stamp_s"])
    else:
        angles = np.linspace(data["start_angle"], data["end_angle"], ranges.size)
        angles = np.arctan2(np.sin(angles), np.cos(angles))
        times = None
        ts = data["timestamp"]
        stamp = ts["sec"] + ts["nsec"] * 1e-9
    return LaserScan(
        stamp_s=stamp,
        angles_rad=angles,
        ranges_m=ranges,
        range_min_m=float(data.get("range_min", 0.2)),
        range_max_m=float(data.get("range_max", 25.0)),
        quality=quality,
        point_times_s=times,
    )


def imu_from_message(data: dict[str, Any]) -> ImuSample:
    """The IMU sample the service received, from an ``/imu`` message."""
    rate = data["rate"]
    accel = data["accel"]
    return ImuSample(
        stamp_s=float(data["stamp_s"]),
        roll_rad=float(data["roll"]),
        pitch_rad=float(data["pitch"]),
        yaw_rad=float(data["yaw"]),
        rate_radps=(float(rate[0]), float(rate[1]), float(rate[2])),
        accel_mps2=(float(accel[0]), float(accel[1]), float(accel[2])),
    )
