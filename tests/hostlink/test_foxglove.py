"""snake-host record FILE.mcap and the Foxglove bridge, against a real UplinkServer.

The bridge is checked with a Foxglove WebSocket client written here from Foxglove's protocol
spec (github.com/foxglove/ws-protocol docs/spec.md: serverInfo and advertise as JSON,
subscribe, then binary messageData frames: opcode 0x01, u32 subscription id, u64 log time in
ns, the payload). foxglove-sdk's server names the subprotocol ``foxglove.sdk.v1`` (its
handshake.rs), the spec's older name is ``foxglove.websocket.v1``: the client offers both.
"""

from __future__ import annotations

import asyncio
import json
import struct
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import jsonschema
import pytest
import websockets
from websockets.typing import Subprotocol

from hostlink.cli import main
from hostlink.client import RobotClient
from hostlink.foxglove_bridge import BRIDGED, FoxgloveBridge
from onboard.recorder import read_messages
from protocol import foxglove as fg
from protocol.uplink import Role
from tests.hostlink.robotfake import TOKEN, write_token
from tests.hostlink.test_cli import ThreadedServer


@pytest.fixture
def token_file(tmp_path: Path) -> Path:
    return write_token(tmp_path)


@pytest.fixture
def robot(token_file: Path) -> Iterator[ThreadedServer]:
    server = ThreadedServer(token_file)
    yield server
    server.close()


def test_record_writes_mcap_with_the_robots_channels(
    robot: ThreadedServer, token_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "host.mcap"
    args = ["--url", robot.url, "--token-file", str(token_file), "--timeout", "5"]
    assert main([*args, "record", str(path), "--duration", "1.0"]) == 0
    assert "recorded" in capsys.readouterr().out
    rec = read_messages(path)
    assert rec.complete
    schemas = rec.schemas()
    assert schemas["/pose"] == "foxglove.PoseInFrame"
    assert schemas["/tf"] == "foxglove.FrameTransform"
    assert schemas["/status"] == "snake.Status"
    assert schemas["/map"] == "foxglove.Grid"
    assert schemas["/path"] == "foxglove.PosesInFrame"
    for m in rec.messages:
        jsonschema.Draft7Validator(fg.schema(m.schema_name)).validate(m.data)
    grid = rec.topic("/map")[0].data
    assert grid["column_count"] == 40 and grid["cell_size"]["x"] == 0.05
    times = [m.log_time_ns for m in rec.topic("/pose")]
    assert times == sorted(times) and len(times) >= 5


async def _foxglove_client(port: int, want: set[str]) -> tuple[dict[str, Any], dict[str, Any]]:
    """Subscribe to every advertised channel; return the advertised channels by topic and
    the first message received on each topic in ``want``."""
    uri = f"ws://127.0.0.1:{port}/"
    got: dict[str, Any] = {}
    offered = [Subprotocol("foxglove.sdk.v1"), Subprotocol("foxglove.websocket.v1")]
    async with websockets.connect(uri, subprotocols=offered) as ws:
        assert ws.subprotocol in offered
        channels: dict[int, dict[str, Any]] = {}
        subs: dict[int, dict[str, Any]] = {}
        try:
            async with asyncio.timeout(10.0):
                await _receive(ws, want, got, channels, subs)
        except TimeoutError:
            raise AssertionError(f"only {sorted(got)} of {sorted(want)} in 10 s") from None
    return {c["topic"]: c for c in channels.values()}, got


async def _receive(
    ws: Any, want: set[str], got: dict[str, Any], channels: dict[int, Any], subs: dict[int, Any]
) -> None:
    """Subscribe to every channel as it is advertised, until ``got`` has each topic of
    ``want`` (the first message on it)."""
    while not want <= set(got):
        frame = await ws.recv()
        if isinstance(frame, str):
            msg = json.loads(frame)
            if msg["op"] == "advertise":
                new = [c for c in msg["channels"] if c["id"] not in channels]
                for c in new:
                    channels[c["id"]] = c
                    subs[len(subs) + 1] = c
                await ws.send(json.dumps({
                    "op": "subscribe",
                    "subscriptions": [
                        {"id": sid, "channelId": c["id"]} for sid, c in subs.items() if c in new
                    ],
                }))  # fmt: skip
            continue
        assert frame[0] == 0x01  # messageData
        sid, log_ns = struct.unpack_from("<IQ", frame, 1)
        got.setdefault(subs[sid]["topic"], {"log_ns": log_ns, "data": json.loads(frame[13:])})


async def test_the_bridge_serves_the_robots_channels_to_a_foxglove_client(
    robot: ThreadedServer,
) -> None:
    async with RobotClient(robot.url, TOKEN, Role.OBSERVER, open_timeout_s=5.0) as client:
        bridge = FoxgloveBridge(client, port=0)
        task = asyncio.create_task(bridge.run())
        try:
            advertised, got = await _foxglove_client(
                bridge.port, {"/pose", "/tf", "/status", "/map"}
            )
        finally:
            task.cancel()
            bridge.stop()
    assert set(advertised) == set(BRIDGED)
    for topic, channel in advertised.items():
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        assert channel["schemaName"] == fg.CHANNELS[topic].schema_name
    for topic, item in got.items():
        schema = json.loads(advertised[topic]["schema"])
        assert schema["title"] == fg.CHANNELS[topic].schema_name
        jsonschema.Draft7Validator(schema).validate(item["data"])
    pose = got["/pose"]
    assert pose["data"]["pose"]["position"]["x"] == 0.5
    ts = pose["data"]["timestamp"]
    assert pose["log_ns"] == ts["sec"] * 1_000_000_000 + ts["nsec"]  # the robot's clock
    assert got["/map"]["data"]["column_count"] == 40


def test_the_layout_shows_only_channels_we_record() -> None:
    layout = json.loads((Path(__file__).parents[2] / "docs" / "foxglove-layout.json").read_text())
    topics: set[str] = set()
    for panel in layout["configById"].values():
        topics.update(panel.get("topics", {}))
        topics.update(p["value"].split(".")[0] for p in panel.get("paths", []))
        for key in ("topicToRender", "topicPath"):
            if key in panel:
                topics.add(panel[key])
    assert topics >= {"/map", "/scan", "/path", "/pose", "/events", "/steering", "/status"}
    assert topics <= set(fg.CHANNELS)
    # every panel the layout places is configured, and every configured panel is placed
    placed: set[str] = set()

    def walk(node: Any) -> None:
        if isinstance(node, str):
            placed.add(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(layout["layout"])
    assert placed == set(layout["configById"])
