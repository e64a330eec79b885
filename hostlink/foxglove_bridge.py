"""``snake-host foxglove``: the robot live in Foxglove, through Foxglove's WebSocket protocol.

A :class:`FoxgloveBridge` reads the robot's telemetry over the uplink (a ``RobotClient`` as
observer) and serves it with ``foxglove-sdk``'s WebSocket server (``foxglove.websocket.v1``),
on the same channels as the robot's recordings (:mod:`hostlink.channels`: topics, Foxglove's
JSON schemas, the robot's clock as log time). Open ``ws://HOST:PORT`` in Foxglove ("Open
connection", Foxglove WebSocket) and load ``docs/foxglove-layout.json``.

``foxglove-sdk`` is the ``host`` extra, never a robot dependency.
"""

from __future__ import annotations

from typing import Any

import foxglove
from foxglove import Channel, Schema

from hostlink.channels import TelemetryChannels
from hostlink.client import RobotClient
from protocol.foxglove import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING, encode, nanoseconds
from protocol.foxglove import schema_text as _schema_text

# what the uplink carries (hostlink.channels)
BRIDGED = ("/scan", "/map", "/tf", "/pose", "/path", "/events", "/joints", "/status")


class FoxgloveBridge:
    """The server starts at construction (``port`` 0: any free one; see ``.port``)."""

    def __init__(self, client: RobotClient, *, host: str = "127.0.0.1", port: int = 8765) -> None:
        self._client = client
        self._context = foxglove.Context()
        self._server = foxglove.start_server(
            name="snake-onboard", host=host, port=port, context=self._context
        )
        self._channels: dict[str, Any] = {}
        for topic in BRIDGED:
            name = CHANNELS[topic].schema_name
            schema = Schema(name=name, encoding=SCHEMA_ENCODING, data=_schema_text(name))
            self._channels[topic] = Channel(
                topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=self._context
            )
        self._convert = TelemetryChannels(client.map_snapshot)
        self.count = 0

    @property
    def port(self) -> int:
        return int(self._server.port)

    async def run(self) -> None:
        """Serve until cancelled (or the client's telemetry ends)."""
        async for msg in self._client.telemetry():
            for topic, stamp, data in self._convert.convert(msg) + self._convert.map_update():
                self._channels[topic].log(encode(data), log_time=nanoseconds(stamp))
                self.count += 1

    def stop(self) -> None:
        self._server.stop()
        for channel in self._channels.values():
            channel.close()
