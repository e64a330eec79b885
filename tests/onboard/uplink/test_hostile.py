"""Hostile peers against the real UplinkServer over 127.0.0.1: the service survives them and
the well-behaved clients keep their telemetry (onboard.uplink.guard, invariant 6)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import resource
from collections.abc import Callable
from pathlib import Path

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from hostlink.client import RobotClient
from onboard.uplink.flow import RateGate
from protocol import uplink as u
from tests.hostlink.robotfake import TOKEN, running_server, write_token

IDLE_CONNECTIONS = 2000
HELLO_OBS = {"type": "hello", "protocol": 2, "token": TOKEN, "role": "observer"}


def _raise_fd_limit(needed: int) -> None:
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < needed:
        if hard != resource.RLIM_INFINITY and hard < needed:
            pytest.skip(f"needs {needed} open files, the hard limit is {hard}")
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (needed, hard))
        except (ValueError, OSError) as exc:
            pytest.skip(f"cannot raise the open-file limit to {needed}: {exc}")


@pytest.fixture
def token_file(tmp_path: Path) -> Path:
    return write_token(tmp_path)


def _pose(t: float) -> u.Pose:
    return u.Pose(stamp_s=t, x_m=0.0, y_m=0.0, yaw_rad=0.0)


async def _eof(reader: asyncio.StreamReader) -> bool:
    """True once the server has closed this idle connection."""
    try:
        return await reader.read(1) == b""
    except ConnectionError:
        return True


async def test_idle_slow_and_flooding_peers_cost_the_others_nothing(token_file: Path) -> None:
    # the test's own 2,000 sockets, the server's (capped) and some slack
    _raise_fd_limit(IDLE_CONNECTIONS + 600)
    hello_timeout_s = 1.0
    receive_rate_hz = 200.0
    async with running_server(
        token_file,
        hello_timeout_s=hello_timeout_s,
        max_connections=32,
        max_unauthenticated=8,
        receive_rate_hz=receive_rate_hz,
        receive_burst=50,
    ) as run:
        loop = asyncio.get_running_loop()
        guard = run.server.guard
        assert guard is not None
        observer = RobotClient(run.url, TOKEN)
        await observer.connect()
        poses = 0
        published: list[float] = []  # the loop's time of every pose published
        stop = asyncio.Event()
        most_open = 0

        async def consume() -> None:
            nonlocal poses
            async for _ in observer.telemetry(kinds=["pose"]):
                poses += 1

        async def control_loop() -> None:  # publishes at 50 Hz, t0 + k * period
            nonlocal most_open
            t0 = loop.time()
            k = 0
            while not stop.is_set():
                k += 1
                await asyncio.sleep(max(0.0, t0 + k * 0.02 - loop.time()))
                published.append(loop.time())
                run.server.publish(_pose(published[-1]))
                most_open = max(most_open, guard.open)

        consumer = asyncio.create_task(consume())
        control = asyncio.create_task(control_loop())

        # 1. 2,000 idle TCP connections (no HTTP upgrade, no hello)
        idle = [
            await asyncio.open_connection("127.0.0.1", run.port) for _ in range(IDLE_CONNECTIONS)
        ]
        assert guard.open <= guard.max_connections
        assert guard.refused + guard.evicted >= IDLE_CONNECTIONS - guard.max_unauthenticated

        # 2. a slow hello: the upgrade, then nothing
        slow = await connect(run.url, ping_interval=None, compression=None, proxy=None)

        # 3. a sustained flood of pings from one authenticated client
        flood = await connect(run.url, ping_interval=None, compression=None, proxy=None)
        await flood.send(json.dumps(HELLO_OBS))
        assert json.loads(await asyncio.wait_for(flood.recv(), 5.0))["type"] == "welcome"
        flood_replies = 0

        async def flood_send() -> None:
            i = 0
            with contextlib.suppress(ConnectionClosed):
                while True:
                    await flood.send(json.dumps({"type": "ping", "id": i}))
                    i += 1
                    if i % 50 == 0:
                        await asyncio.sleep(0)

        async def flood_read() -> None:
            nonlocal flood_replies
            with contextlib.suppress(ConnectionClosed):
                async for raw in flood:
                    if json.loads(raw).get("type") in ("ack", "error"):
                        flood_replies += 1

        sender = asyncio.create_task(flood_send())
        reader = asyncio.create_task(flood_read())
        t_flood = loop.time()
        await asyncio.sleep(3.0)
        # an e-stop from the observer goes through during the flood
        assert await observer.estop() is None
        flood_s = loop.time() - t_flood
        sender.cancel()
        reader.cancel()
        for task in (sender, reader):
            with contextlib.suppress(asyncio.CancelledError):
                await task

        # the flood was handled at the client's intake rate, no faster
        assert 0 < flood_replies <= receive_rate_hz * flood_s + 50 + 10, (flood_replies, flood_s)

        # the slow hello was closed with 4001, every idle connection by the deadline
        with pytest.raises(ConnectionClosed):
            await asyncio.wait_for(slow.recv(), 5.0)
        assert slow.close_code == u.CloseCode.HELLO_TIMEOUT
        closed = await asyncio.gather(*(asyncio.wait_for(_eof(r), 5.0) for r, _ in idle))
        assert all(closed)
        for _, writer in idle:
            writer.close()

        stop.set()
        await control
        # what the observer's 20 Hz gate let through of the poses published (the server's
        # clock reads a moment after the publisher's, hence the slack of a few)
        gate = RateGate(20.0)
        admitted = sum(gate.admit(t) for t in published)
        assert admitted >= 20, admitted  # the run lasted seconds: the stream is not empty
        await _wait_until(lambda: poses >= admitted - 3)
        consumer.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await consumer

        # the observer got every pose its rate allows, whatever the machine's load: none was
        # dropped or held back for the hostile peers
        assert poses >= admitted - 3, (poses, admitted)
        assert most_open <= guard.max_connections
        # and the service still takes new clients
        async with RobotClient(run.url, TOKEN) as late:
            assert late.welcome is not None
        await observer.close()
        # the flood's backlog sits in the sockets' buffers, queued before any close frame:
        # the hostile client just drops its connection
        flood.transport.abort()
        await slow.close()
        await _wait_until(lambda: run.server.counters().clients == 0)


async def _wait_until(condition: Callable[[], bool], timeout_s: float = 5.0) -> None:
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not condition():
        assert loop.time() < deadline, "condition not met in time"
        await asyncio.sleep(0.01)


async def test_the_oldest_unauthenticated_connection_makes_room(token_file: Path) -> None:
    async with running_server(token_file, max_unauthenticated=4, hello_timeout_s=5.0) as run:
        guard = run.server.guard
        assert guard is not None
        idle = [await asyncio.open_connection("127.0.0.1", run.port) for _ in range(4)]
        await asyncio.sleep(0.05)  # the server accepts them
        assert guard.unauthenticated == 4
        # a legitimate client still gets in: the oldest idle connection is dropped for it
        async with RobotClient(run.url, TOKEN) as client:
            assert client.welcome is not None
        assert guard.evicted >= 1
        assert await asyncio.wait_for(_eof(idle[0][0]), 5.0)
        for _, writer in idle:
            writer.close()


async def test_connections_above_the_cap_are_closed_at_once(token_file: Path) -> None:
    async with running_server(token_file, max_connections=3, max_unauthenticated=3) as run:
        guard = run.server.guard
        assert guard is not None
        clients = [RobotClient(run.url, TOKEN) for _ in range(3)]
        for c in clients:
            await c.connect()
        reader, writer = await asyncio.open_connection("127.0.0.1", run.port)
        assert await asyncio.wait_for(_eof(reader), 5.0)
        assert guard.refused == 1
        writer.close()
        for c in clients:
            await c.close()


def test_the_cap_leaves_descriptors_in_reserve() -> None:
    from onboard.uplink.guard import effective_connection_cap

    soft, _ = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft == resource.RLIM_INFINITY:
        pytest.skip("no open-file limit")
    assert effective_connection_cap(10**6, 100) == soft - 100
    assert effective_connection_cap(5, 100) == min(5, soft - 100)


async def test_a_refused_accept_is_one_warning_not_a_traceback_each(
    caplog: pytest.LogCaptureFixture,
) -> None:
    import errno

    from onboard.uplink.guard import ConnectionGuard, install_accept_handler

    loop = asyncio.get_running_loop()
    guard = ConnectionGuard(
        max_connections=4,
        max_unauthenticated=2,
        hello_timeout_s=1.0,
        read_chunk_bytes=4096,
        loop=loop,
    )
    restore = install_accept_handler(loop, guard)
    try:
        exc = OSError(errno.EMFILE, "Too many open files")
        with caplog.at_level(logging.WARNING):
            for _ in range(50):  # what asyncio reports on each refused accept
                loop.call_exception_handler(
                    {"message": "socket.accept() out of system resource", "exception": exc}
                )
        records = [r for r in caplog.records if "accept() refused" in r.getMessage()]
        assert len(records) == 1 and records[0].exc_info is None
        assert "Too many open files" in records[0].getMessage()
        assert guard.accept_failures == 50
    finally:
        restore()
    assert loop.get_exception_handler() is None
