"""``snake-host foxglove``: the robot live in Foxglove, through Foxglove's WebSocket protocol.

A :class:`FoxgloveBridge` reads the robot's telemetry over the uplink (a ``RobotClient`` as
observer) and serves it with ``foxglove-sdk``'s WebSocket server (``foxglove.websocket.v1``),
on the same channels as the robot's recordings (:mod:`hostlink.channels`: topics, Foxglove's
JSON schemas, the robot's clock as log time). Open ``ws://HOST:PORT`` in Foxglove ("Open
connection", Foxglove WebSocket) and load ``docs/foxglove-layout.json``.

``foxglove-sdk`` is the ``host`` extra, never a robot dependency.
"""

from __future__ import annotations

import threading
from typing import Any

import foxglove
from foxglove import Channel, Schema
from foxglove.websocket import ChannelView, Client, ServerListener

from hostlink.channels import TelemetryChannels
from hostlink.client import RobotClient
from protocol.foxglove import CHANNELS, MESSAGE_ENCODING, SCHEMA_ENCODING, encode, nanoseconds
from protocol.foxglove import schema_text as _schema_text

# what the uplink carries (hostlink.channels)
BRIDGED = ("/scan", "/map", "/tf", "/pose", "/path", "/events", "/joints", "/status")
# Sent when they change, which can be minutes apart: a client that subscribes later gets the
# latest message at once (as a latched ROS topic would), or it would see no map until the
# robot's next map update.
LATCHED = frozenset({"/map", "/path"})


class _Latch(ServerListener):
    """Keeps the latest message of each latched topic and sends it to each new subscriber
    (the SDK calls on_subscribe from its own thread)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[bytes, int]] = {}
        self.channels: dict[str, Any] = {}

    def keep(self, topic: str, data: bytes, log_time: int) -> None:
        if topic in LATCHED:
            with self._lock:
                self._latest[topic] = (data, log_time)

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._lock:
            latest = self._latest.get(channel.topic)
        target = self.channels.get(channel.topic)
        if latest is not None and target is not None:
            target.log(latest[0], log_time=latest[1], sink_id=client.id)


class FoxgloveBridge:
    """The server starts at construction (``port`` 0: any free one; see ``.port``)."""

    def __init__(self, client: RobotClient, *, host: str = "127.0.0.1", port: int = 8765) -> None:
        self._client = client
        self._context = foxglove.Context()
        self._latch = _Latch()
        self._server = foxglove.start_server(
            name="snake-onboard",
            host=host,
            port=port,
            context=self._context,
            server_listener=self._latch,
        )
        self._channels: dict[str, Any] = {}
        for topic in BRIDGED:
            name = CHANNELS[topic].schema_name
            schema = Schema(name=name, encoding=SCHEMA_ENCODING, data=_schema_text(name))
            self._channels[topic] = Channel(
                topic, schema=schema, message_encoding=MESSAGE_ENCODING, context=self._context
            )
        self._latch.channels = self._channels
        self._convert = TelemetryChannels(client.map_snapshot)
        self.count = 0

    @property
    def port(self) -> int:
        return int(self._server.port)

    async def run(self) -> None:
        """Serve until cancelled (or the client's telemetry ends)."""
        async for msg in self._client.telemetry():
            for topic, stamp, data in self._convert.convert(msg) + self._convert.map_update():
                payload, log_time = encode(data), nanoseconds(stamp)
                self._latch.keep(topic, payload, log_time)
                self._channels[topic].log(payload, log_time=log_time)
                self.count += 1

    def stop(self) -> None:
        self._server.stop()
        for channel in self._channels.values():
            channel.close()
