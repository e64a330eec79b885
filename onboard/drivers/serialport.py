"""Opening, reading and closing a serial port through pyserial-asyncio, with timeouts.

Shared by the LiDAR and IMU drivers. ``open_port`` wraps
``serial_asyncio_fast.open_serial_connection`` (works over ``os.openpty`` ptys, DESIGN §3);
``read_some`` turns the ways a vanished port shows itself (``SerialException``, ``OSError``,
end of file) into one ``PortGone`` error; ``close_port`` never raises and never waits longer
than its timeout. All times are seconds on the event loop's clock.
"""

from __future__ import annotations

import asyncio
import contextlib

import serial
import serial_asyncio_fast

from onboard.errors import DeviceError

READ_CHUNK_BYTES = 4096


class PortGone(DeviceError):
    """The serial port vanished or cannot be opened (unplugged, closed pty, no such device)."""


class SerialPort:
    """An open serial port: a stream reader and writer pair."""

    def __init__(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self.reader = reader
        self.writer = writer

    def write(self, data: bytes) -> None:
        """Queue ``data`` for sending; raises ``PortGone`` if the port has closed."""
        if self.writer.is_closing():
            raise PortGone("serial port closed")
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
        return data

    def discard_input(self) -> int:
        """Drop every byte already buffered in the reader; returns how many."""
        buffered = getattr(self.reader, "_buffer", None)
        if isinstance(buffered, bytearray):
            count = len(buffered)
            buffered.clear()
            return count
        return 0


async def open_port(port: str, baudrate: int, timeout_s: float) -> SerialPort:
    """Open ``port`` at ``baudrate`` within ``timeout_s`` seconds; ``PortGone`` if impossible."""
    try:
        async with asyncio.timeout(timeout_s):
            reader, writer = await serial_asyncio_fast.open_serial_connection(
                url=port, baudrate=baudrate
            )
    except TimeoutError as exc:
        raise PortGone(f"opening {port} timed out after {timeout_s} s") from exc
    except (serial.SerialException, OSError, ValueError) as exc:
        raise PortGone(f"cannot open {port}: {exc}") from exc
    return SerialPort(reader, writer)


async def close_port(port: SerialPort | None, timeout_s: float) -> None:
    """Close ``port`` (``None`` allowed), waiting at most ``timeout_s``; never raises."""
    if port is None:
        return
    with contextlib.suppress(Exception):
        port.writer.close()
    with contextlib.suppress(Exception):
        async with asyncio.timeout(timeout_s):
            await port.writer.wait_closed()
