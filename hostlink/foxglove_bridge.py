"""``snake-host foxglove``: the robot live in Foxglove, through Foxglove's WebSocket protocol.

A :class:`FoxgloveBridge` reads the robot's telemetry over the uplink (a ``RobotClient`` as
observer) and serves it with ``foxglove-sdk``'s WebSocket server (``foxglove.websocket.v1``),
on the same channels as the robot's recordings (:mod:`hostlink.channels`: topics, Foxglove's
JSON schemas, the robot's clock as log time). Open ``ws://HOST:PORT`` in Foxglove ("Open
connection", Foxglove WebSocket) and load ``docs/foxglove-layout.json``.

``foxglove-sdk`` is the ``host`` extra, never a robot dependency.
"""

from __future__ import annotations

import asyncio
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
# Sent when they change, which can be minutes apart: the latest message of each is sent again
# when a client subscribes and once every RELATCH_S (as a latched ROS topic would serve it), or
# a client that subscribed later would see no map until the robot's next map update.
LATCHED = frozenset({"/map", "/path"})
RELATCH_S = 1.0


class _Latch(ServerListener):
    """The latest message of each latched topic, and whether a client has subscribed since it
    was last sent (the SDK calls on_subscribe from its own thread; the bridge's loop sends)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[bytes, int]] = {}
        self._wanted = False

    def keep(self, topic: str, data: bytes, log_time: int) -> None:
        if topic in LATCHED:
            with self._lock:
                self._latest[topic] = (data, log_time)

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        if channel.topic in LATCHED:
            with self._lock:
                self._wanted = True

    def take(self, due: bool) -> list[tuple[str, bytes, int]]:
        """The latched messages to send again now: when a client subscribed, or ``due``."""
        with self._lock:
            if not (due or self._wanted):
                return []
            self._wanted = False
            return [(topic, data, t) for topic, (data, t) in self._latest.items()]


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
        self._convert = TelemetryChannels(client.map_snapshot)
        self.count = 0

    @property
    def port(self) -> int:
        return int(self._server.port)

    async def run(self) -> None:
        """Serve until cancelled (or the client's telemetry ends)."""
        loop = asyncio.get_running_loop()
        relatched = loop.time()
        async for msg in self._client.telemetry():
            for topic, stamp, data in self._convert.convert(msg) + self._convert.map_update():
                payload, log_time = encode(data), nanoseconds(stamp)
                self._latch.keep(topic, payload, log_time)
                self._channels[topic].log(payload, log_time=log_time)
                self.count += 1
            due = loop.time() - relatched >= RELATCH_S
            if due:
                relatched = loop.time()
            for topic, payload, log_time in self._latch.take(due):
                self._channels[topic].log(payload, log_time=log_time)

    def stop(self) -> None:
        self._server.stop()
        for channel in self._channels.values():
            channel.close()
