"""Opening, reading and closing a serial port through pyserial-asyncio, with timeouts.

Shared by the LiDAR and IMU drivers. ``open_port`` wraps
``serial_asyncio_fast.open_serial_connection`` (works over ``os.openpty`` ptys, DESIGN §3);
``read_some`` turns the ways a vanished port shows itself (``SerialException``, ``OSError``,
end of file) into one ``PortGone`` error; ``close_port`` never raises and never waits longer
than its timeout. All times are seconds on the event loop's clock.

``open_callback_port`` opens a port whose bytes go to a callback as they arrive, in the event
loop's read callback, for a stream of many small chunks (the IMU's 200 a second): a reader
task would be woken, and a read timeout armed and cancelled, for every chunk. Its ``lost``
future holds the ``PortGone`` that ended it (or the callback's own exception).

Both use serial_asyncio_fast's transport with its read callback replaced: one ``os.read`` of
what the port holds (up to ``TRANSPORT_READ_BYTES``) where the library goes through pyserial's
``Serial.read`` (a ``select`` before and after each read, timeout objects) for at most 1024
bytes, so a LiDAR burst of 8 kB took eight turns of the event loop. A vanished device is
reported as pyserial reports it (``serial.SerialException``: a read error, or readiness with no
data), so the rest of the transport, and these helpers, see what they saw before.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import os
from collections.abc import Awaitable, Callable
from typing import TypeVar

import serial
import serial_asyncio_fast

from onboard.errors import DeviceError

READ_CHUNK_BYTES = 65536
# What the transport reads at most per read callback (serial_asyncio_fast's own: 1024 bytes).
TRANSPORT_READ_BYTES = 65536

T = TypeVar("T")


class PortGone(DeviceError):
    """The serial port vanished or cannot be opened (unplugged, closed pty, no such device)."""


class SerialPort:
    """An open serial port: a stream reader and writer pair."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer
        self.tap: Callable[[str, bytes], None] | None = None  # the bytes as they pass

    def write(self, data: bytes) -> None:
        """Queue ``data`` for sending; raises ``PortGone`` if the port has closed."""
        if self.writer.is_closing():
            raise PortGone("serial port closed")
        if self.tap is not None:
            self.tap("tx", data)
        try:
            self.writer.write(data)
        except (serial.SerialException, OSError) as exc:
            raise PortGone(f"write failed: {exc}") from exc

    async def read_some(self, timeout_s: float) -> bytes:
        """Up to ``READ_CHUNK_BYTES`` bytes; ``b""`` if none arrived within ``timeout_s``.

        Raises ``PortGone`` when the port reports an error or end of file.
        """
        try:
            async with asyncio.timeout(max(timeout_s, 0.0)):
                data = await self.reader.read(READ_CHUNK_BYTES)
        except TimeoutError:
            return b""
        except (serial.SerialException, OSError) as exc:
            raise PortGone(f"read failed: {exc}") from exc
        if not data:
            raise PortGone("serial port reached end of file (device gone)")
        if self.tap is not None:
            self.tap("rx", data)
        return data

    def discard_input(self) -> int:
        """Drop every byte already buffered in the reader; returns how many."""
        buffered = getattr(self.reader, "_buffer", None)
        if isinstance(buffered, bytearray):
            count = len(buffered)
            buffered.clear()
            return count
        return 0

    def close(self) -> None:
        self.writer.close()

    async def wait_closed(self) -> None:
        await self.writer.wait_closed()


class _CallbackProtocol(asyncio.Protocol):
    """Hands every chunk received to ``on_data``; ends ``lost`` with what ended the port."""

    def __init__(
        self, on_data: Callable[[bytes], None], lost: asyncio.Future[BaseException]
    ) -> None:
        self._on_data = on_data
        self.lost = lost
        self.transport: asyncio.BaseTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport

    def data_received(self, data: bytes) -> None:
        if self.lost.done():
            return
        try:
            self._on_data(data)
        except Exception as exc:  # the session ends with it, as a reader task's would
            self._end(exc)
            if self.transport is not None:
                self.transport.close()

    def connection_lost(self, exc: Exception | None) -> None:
        if exc is None:
            self._end(PortGone("serial port reached end of file (device gone)"))
        else:
            self._end(PortGone(f"read failed: {exc}"))

    def _end(self, exc: BaseException) -> None:
        if not self.lost.done():
            self.lost.set_result(exc)


class CallbackPort:
    """An open serial port whose received bytes go to a callback (``open_callback_port``)."""

    def __init__(self, transport: asyncio.BaseTransport, protocol: _CallbackProtocol) -> None:
        self.transport = transport
        self._protocol = protocol

    @property
    def lost(self) -> asyncio.Future[BaseException]:
        """Done once the port has gone: its result is the ``PortGone`` (or the callback's
        exception) to end the session with."""
        return self._protocol.lost

    def close(self) -> None:
        self.transport.close()

    async def wait_closed(self) -> None:
        await self._protocol.lost


# pyserial's words for a port that polls readable but reads nothing (a vanished device).
_NO_DATA = (
    "device reports readiness to read but returned no data "
    "(device disconnected or multiple access on port?)"
)


class _PortTransport(serial_asyncio_fast.SerialTransport):
    """serial_asyncio_fast's transport reading with one ``os.read`` per read callback (see the
    module docstring); everything else is the library's."""

    def __init__(
        self, loop: asyncio.AbstractEventLoop, protocol: asyncio.Protocol, port: serial.Serial
    ) -> None:
        super().__init__(loop, protocol, port)
        self._fd = port.fileno()

    def _read_ready(self) -> None:
        try:
            data = os.read(self._fd, TRANSPORT_READ_BYTES)
        except (BlockingIOError, InterruptedError):
            return  # another reader took the bytes: nothing now
        except OSError as exc:
            self._close(exc=serial.SerialException(f"read failed: {exc}"))
            return
        if not data:
            self._close(exc=serial.SerialException(_NO_DATA))
            return
        self._protocol.data_received(data)


async def _connect(
    port: str, baudrate: int, protocol_factory: Callable[[], asyncio.Protocol]
) -> tuple[_PortTransport, asyncio.Protocol]:
    """Open ``port`` as serial_asyncio_fast's ``create_serial_connection`` does (pyserial's
    open in an executor), with :class:`_PortTransport`."""
    loop = asyncio.get_running_loop()
    opened: serial.Serial = await loop.run_in_executor(
        None, functools.partial(serial.serial_for_url, port, baudrate=baudrate)
    )
    protocol = protocol_factory()
    try:
        return _PortTransport(loop, protocol, opened), protocol
    except BaseException:
        opened.close()
        raise


async def _opening(port: str, timeout_s: float, connect: Awaitable[T]) -> T:
    try:
        async with asyncio.timeout(timeout_s):
            return await connect
    except TimeoutError as exc:
        raise PortGone(f"opening {port} timed out after {timeout_s} s") from exc
    except (serial.SerialException, OSError, ValueError) as exc:
        raise PortGone(f"cannot open {port}: {exc}") from exc


async def open_port(port: str, baudrate: int, timeout_s: float) -> SerialPort:
    """Open ``port`` at ``baudrate`` within ``timeout_s`` seconds; ``PortGone`` if impossible."""
    loop = asyncio.get_running_loop()
    reader = asyncio.StreamReader(limit=2 * TRANSPORT_READ_BYTES, loop=loop)
    stream = asyncio.StreamReaderProtocol(reader, loop=loop)
    transport, _ = await _opening(port, timeout_s, _connect(port, baudrate, lambda: stream))
    return SerialPort(reader, asyncio.StreamWriter(transport, stream, reader, loop))


async def open_callback_port(
    port: str, baudrate: int, timeout_s: float, on_data: Callable[[bytes], None]
) -> CallbackPort:
    """Open ``port`` as :func:`open_port` does; every chunk of bytes received then goes to
    ``on_data`` as it arrives (an exception from it ends the port: see ``CallbackPort.lost``)."""
    loop = asyncio.get_running_loop()
    protocol = _CallbackProtocol(on_data, loop.create_future())
    transport, _ = await _opening(port, timeout_s, _connect(port, baudrate, lambda: protocol))
    return CallbackPort(transport, protocol)


async def close_port(port: SerialPort | CallbackPort | None, timeout_s: float) -> None:
    """Close ``port`` (``None`` allowed), waiting at most ``timeout_s``; never raises."""
    if port is None:
        return
    with contextlib.suppress(Exception):
        port.close()
    with contextlib.suppress(Exception):
        async with asyncio.timeout(timeout_s):
            await port.wait_closed()
