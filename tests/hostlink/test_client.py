"""RobotClient against the real UplinkServer: reconnection, filters, unreachable robot."""

from __future__ import annotations

import asyncio
import socket
from pathlib import Path

import pytest

from hostlink.client import ConnectionLost, RobotClient, RobotUnreachable
from protocol import uplink as u
from tests.hostlink.robotfake import TOKEN, FakeRobot, running_server, write_token


@pytest.fixture
def token_file(tmp_path: Path) -> Path:
    return write_token(tmp_path)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_unreachable_robot_raises_after_retries() -> None:
    url = f"ws://127.0.0.1:{_free_port()}/"
    client = RobotClient(url, TOKEN, retries=2, retry_delay_s=0.01)
    with pytest.raises(RobotUnreachable, match="cannot reach the robot"):
        await client.connect()


async def test_reconnects_after_the_server_restarts(token_file: Path) -> None:
    port = _free_port()
    robot = FakeRobot()
    client = RobotClient(
        f"ws://127.0.0.1:{port}/", TOKEN, u.Role.OPERATOR, retry_delay_s=0.05, max_retry_delay_s=0.1
    )
    async with running_server(token_file, robot, port=port):
        await client.connect()
        assert await client.ping() >= 0.0
    # The server is gone: commands fail with ConnectionLost until it is back.
    for _ in range(100):
        if not client.connected:
            break
        await asyncio.sleep(0.01)
    with pytest.raises(ConnectionLost):
        await client.stop()
    async with running_server(token_file, robot, port=port):
        await client.wait_connected(5.0)
        assert await client.stop() is None
        assert client.reconnects >= 1
        assert robot.operator_changes == [True, False, True]
    await client.close()


async def test_telemetry_filter_and_end_on_close(token_file: Path) -> None:
    async with running_server(token_file) as run:
        client = RobotClient(run.url, TOKEN)
        await client.connect()
        events = client.telemetry(kinds=[u.TelemetryKind.EVENT])
        everything = client.telemetry()
        await asyncio.sleep(0.05)
        run.server.publish(u.Pose(stamp_s=1.0, x_m=0, y_m=0, yaw_rad=0))
        run.server.publish(u.Event(stamp_s=1.0, kind=u.EventKind.INFO, message="hi"))
        first = await asyncio.wait_for(anext(events), 5.0)
        assert isinstance(first, u.Event)
        assert isinstance(await asyncio.wait_for(anext(everything), 5.0), u.Pose)
        await client.close()
        with pytest.raises(StopAsyncIteration):
            await asyncio.wait_for(anext(events), 5.0)
