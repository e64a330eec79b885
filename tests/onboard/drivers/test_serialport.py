"""The callback serial port (onboard.drivers.serialport.open_callback_port) on a pty."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Any

import pytest

from onboard.drivers.serialport import PortGone, close_port, open_callback_port, open_port
from simbackend import simloop
from tests.onboard.drivers.ptydev import PtyDevice


def _run(tmp_path: Path, body: Callable[[PtyDevice], Coroutine[Any, Any, None]]) -> None:
    dev = PtyDevice(tmp_path / "dev")
    try:
        simloop.run(body(dev))
    finally:
        dev.close()


def test_bytes_reach_the_callback_in_order_and_close_ends_the_port(tmp_path: Path) -> None:
    async def body(dev: PtyDevice) -> None:
        got = bytearray()
        port = await open_callback_port(dev.port, 115200, 1.0, got.extend)
        for k in range(5):
            dev.write(bytes([k]) * 100)
            await asyncio.sleep(0.01)
        assert bytes(got) == b"".join(bytes([k]) * 100 for k in range(5))
        assert not port.lost.done()
        await close_port(port, 0.5)
        assert port.lost.done()  # a result (nobody need retrieve an exception)

    _run(tmp_path, body)


def test_unplug_ends_the_port_with_port_gone(tmp_path: Path) -> None:
    async def body(dev: PtyDevice) -> None:
        port = await open_callback_port(dev.port, 115200, 1.0, lambda data: None)
        dev.write(b"x")
        await asyncio.sleep(0.01)
        dev.unplug()
        ended = await asyncio.wait_for(asyncio.shield(port.lost), 1.0)
        assert isinstance(ended, PortGone)
        await close_port(port, 0.5)

    _run(tmp_path, body)


def test_an_exception_in_the_callback_ends_the_port_with_it(tmp_path: Path) -> None:
    async def body(dev: PtyDevice) -> None:
        calls: list[bytes] = []

        def on_data(data: bytes) -> None:
            calls.append(data)
            raise ValueError("bad frame handler")

        port = await open_callback_port(dev.port, 115200, 1.0, on_data)
        dev.write(b"abc")
        ended = await asyncio.wait_for(asyncio.shield(port.lost), 1.0)
        assert isinstance(ended, ValueError) and "bad frame handler" in str(ended)
        dev.write(b"more")
        await asyncio.sleep(0.05)
        assert len(calls) == 1  # nothing more is handed on once the port has ended
        await close_port(port, 0.5)

    _run(tmp_path, body)


def test_opening_a_missing_port_is_port_gone(tmp_path: Path) -> None:
    async def body() -> None:
        with pytest.raises(PortGone, match="cannot open"):
            await open_callback_port(str(tmp_path / "nothing"), 115200, 1.0, lambda data: None)

    simloop.run(body())


def test_a_burst_is_taken_in_a_few_reads_not_1024_bytes_at_a_time(tmp_path: Path) -> None:
    # 8 kB at once (a LiDAR chunk): serial_asyncio_fast alone hands over 1024 bytes per turn
    # of the event loop; the drivers' ports take what the pty holds (it passes up to 4 kB at a
    # time). How the kernel splits the burst depends on the machine's load, so the test asks
    # only what the port decides: every byte, in order, and reads larger than 1024 bytes.
    burst = bytes(range(256)) * 32

    async def body(dev: PtyDevice) -> None:
        chunks: list[bytes] = []
        port = await open_callback_port(dev.port, 115200, 1.0, chunks.append)
        dev.write(burst)
        await _until(lambda: sum(map(len, chunks)) >= len(burst))
        assert b"".join(chunks) == burst
        assert max(map(len, chunks)) > 1024, [len(c) for c in chunks]
        await close_port(port, 0.5)
        stream = await open_port(dev.port, 256000, 1.0)
        dev.write(burst)
        pieces: list[bytes] = []
        while sum(map(len, pieces)) < len(burst):
            piece = await stream.read_some(0.5)
            assert piece, "the burst stopped short"
            pieces.append(piece)
        assert b"".join(pieces) == burst
        assert max(map(len, pieces)) > 1024, [len(p) for p in pieces]
        await close_port(stream, 0.5)

    _run(tmp_path, body)


async def _until(condition: Callable[[], bool], wall_s: float = 10.0) -> None:
    """Wait, turning the loop, until ``condition`` holds: the pty's bytes travel in the kernel
    in wall time while the simulated clock stands still."""
    deadline = time.monotonic() + wall_s
    while not condition():
        assert time.monotonic() < deadline, "condition not met in time"
        await asyncio.sleep(0.001)


def test_unplug_ends_a_stream_port_with_port_gone(tmp_path: Path) -> None:
    async def body(dev: PtyDevice) -> None:
        port = await open_port(dev.port, 256000, 1.0)
        dev.write(b"abc")
        assert await port.read_some(0.5) == b"abc"
        assert await port.read_some(0.05) == b""  # nothing more: a timeout, not an error
        dev.unplug()
        with pytest.raises(PortGone):
            for _ in range(10):
                await port.read_some(0.1)
        await close_port(port, 0.5)

    _run(tmp_path, body)
