"""``snake-host record FILE.mcap``: the robot's telemetry as an MCAP file Foxglove opens.

The messages are :mod:`hostlink.channels`' (the robot recorder's topics and schemas, JSON
encoded); log and publish times are the robot's stamps. Each second of the robot's clock the
chunk is closed and flushed, so an interrupted recording reads up to its last second
(``mcap``'s StreamReader, or ``onboard.recorder.read_messages`` on the robot side).
"""

from __future__ import annotations

from pathlib import Path
from types import TracebackType
from typing import Any, Self

from mcap.writer import CompressionType, Writer

from protocol.foxglove import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING, encode, nanoseconds
from protocol.foxglove import schema_text as _schema_text

CHUNK_S = 1.0


class McapTelemetryFile:
    """One MCAP file written from the host (``with McapTelemetryFile(path) as f: f.write(...)``)."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._stream = path.open("wb")
        self._writer = Writer(
            self._stream, chunk_size=16 * 1024 * 1024, compression=CompressionType.ZSTD
        )
        self._writer.start(profile="", library="snake-host")
        self._channels: dict[str, int] = {}
        self._flushed_ns: int | None = None
        self.count = 0

    def write(self, topic: str, stamp_s: float, message: dict[str, Any]) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            name = CHANNELS[topic].schema_name
            schema_id = self._writer.register_schema(name, SCHEMA_ENCODING, _schema_text(name))
            channel = self._writer.register_channel(topic, MESSAGE_ENCODING, schema_id)
            self._channels[topic] = channel
        ns = nanoseconds(stamp_s)
        self._writer.add_message(channel, log_time=ns, data=encode(message), publish_time=ns)
        self.count += 1
        if self._flushed_ns is None:
            self._flushed_ns = ns
        elif ns - self._flushed_ns >= CHUNK_S * 1e9:
            self._writer.flush()  # type: ignore[no-untyped-call]
            self._flushed_ns = ns

    def close(self) -> None:
        try:
            self._writer.finish()  # type: ignore[no-untyped-call]
        finally:
            self._stream.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self, et: type[BaseException] | None, e: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()
