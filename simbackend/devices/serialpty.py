"""The serial transport of an emulated device: a pty pair behind a stable path.

The host opens :attr:`SerialPty.port` with pyserial exactly as it would open
``/dev/ttyUSB0``. That path is a symlink, in a directory the emulator owns, to the pty's slave
(``/dev/pts/N``); the emulator reads and writes the master without ever blocking.

Semantics that mirror a USB-serial adapter:

* bytes written while no host has the port open are lost (the emulator sees ``POLLHUP`` on
  the master and discards them), and bytes the host cannot take fast enough (the pty buffer
  is full) are lost as on an overrun;
* :meth:`unplug` closes the master and removes the symlink: the host's open port then raises
  ``serial.SerialException`` on read (pyserial: "device reports readiness to read but
  returned no data") and opening the path fails like a missing device;
* :meth:`replug` opens a new pty and points the same symlink at it (a new ``/dev/pts/M``), as
  udev re-creates ``/dev/serial/by-path/...`` for a re-enumerated adapter.

Reads from the master ``poll`` it first: a tty's ``poll`` flushes the line discipline's work
queue, so bytes the host wrote are seen in the same loop iteration (deterministic; DESIGN §4).

**The wire** (``baud`` given): a pty moves bytes as fast as the kernel copies them, so a paced
port puts a UART between the emulator and the pty, in simulated time:

* 8N1 framing, ``baud / 10`` bytes a second each way. What the device writes goes into its TX
  FIFO (``tx_buffer_bytes``; what does not fit is dropped and counted in ``overflow_bytes``,
  as a device's output buffer overruns) and reaches the host as the line carries it: a byte
  written at ``t`` arrives once its ten bits have gone, ``t + 10 / baud`` at the earliest, so
  the emulator calls :meth:`pump` at every step while ``tx_pending``. What the host writes
  reaches the device at the same rate (:meth:`read` returns the bytes whose bits have arrived).
* The line runs whether or not a host listens: bytes carried while no host holds the port
  open are lost (``lost_bytes``).
* The host's rate is the one it configured on the port (read from the pty master with
  ``TCGETS2``; :meth:`host_baud`). When it differs from :attr:`device_baud` by more than a
  UART's tolerance, each direction goes through a receiver sampling the sender's bit stream
  at its own rate (:func:`resample_uart`): the host reads framing garbage, never clean bytes,
  and the device hears garbage, exactly as a sensor left at another baud would.
* Modem lines do not exist on a Linux pty (``TIOCMGET``/``TIOCMBIS`` fail with ``ENOTTY``),
  so an emulator cannot see DTR or RTS.
"""

from __future__ import annotations

import array
import contextlib
import errno
import fcntl
import math
import os
import select
import shutil
import tempfile
import tty
from pathlib import Path

__all__ = ["SerialPty", "resample_uart"]

_READ_CHUNK = 4096
# _IOR('T', 0x2A, struct termios2): 44 bytes, c_ispeed and c_ospeed the 10th and 11th int.
_TCGETS2 = 0x802C542A
_BITS_PER_BYTE = 10  # 8N1: start, eight data bits, stop
# Two UARTs agree while their clocks differ by less than about half a bit over a frame.
_BAUD_TOLERANCE = 0.03


def resample_uart(data: bytes, sender_baud: int, receiver_baud: int) -> bytes:
    """What a receiver at ``receiver_baud`` reads from ``data`` sent back to back, 8N1, at
    ``sender_baud``: it waits for a start bit (the line low, and still low at the middle of
    the receiver's bit time, or it is a glitch), samples eight data bits
    (LSB first) and the stop bit at the middle of its own bit times, and hunts for the next
    start bit after that. A frame whose stop bit is low (a framing error) is delivered as
    sampled, as Linux does in raw mode (``INPCK`` off). Pure and deterministic."""
    if not data:
        return b""
    levels = bytearray()
    for byte in data:
        levels.append(0)
        levels.extend((byte >> i) & 1 for i in range(8))
        levels.append(1)
    n = len(levels)
    step = sender_baud / receiver_baud  # one receiver bit, in sender bit times
    out = bytearray()
    pos = 0.0
    while True:
        start = math.ceil(pos - 1e-9)
        try:
            start = levels.index(0, start)
        except ValueError:
            break
        t0 = max(float(start), pos)
        mid = int(t0 + 0.5 * step)
        if mid >= n or levels[mid]:
            pos = float(start + 1)  # high again at the start bit's middle: a glitch
            continue
        value = 0
        for k in range(8):
            i = int(t0 + (1.5 + k) * step)
            if i < n and levels[i]:
                value |= 1 << k
            elif i >= n:
                value |= 1 << k  # the idle line after the last byte is high
        out.append(value)
        pos = t0 + 9.5 * step
        if pos >= n:
            break
    return bytes(out)


class _Wire:
    """One direction of a paced line: a FIFO whose bytes leave at ``baud / 10`` a second."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.fifo = bytearray()
        self.busy_until_s = 0.0  # when the byte on the line has gone out

    def push(self, data: bytes, start_s: float) -> int:
        """Queue ``data``; an idle line starts sending it at ``start_s``. Returns the bytes
        that fit."""
        if not self.fifo:
            self.busy_until_s = max(self.busy_until_s, start_s)
        room = max(0, self.capacity - len(self.fifo))
        accepted = data[:room]
        self.fifo += accepted
        return len(accepted)

    def take(self, now_s: float, baud: int) -> bytes:
        """The bytes fully on the other side by ``now_s``, removed from the FIFO."""
        if not self.fifo:
            return b""
        byte_s = _BITS_PER_BYTE / baud
        count = math.floor((now_s - self.busy_until_s) / byte_s + 1e-9)
        if count <= 0:
            return b""
        count = min(count, len(self.fifo))
        out = bytes(self.fifo[:count])
        del self.fifo[:count]
        self.busy_until_s += count * byte_s
        return out

    def clear(self) -> None:
        self.fifo.clear()


class SerialPty:
    """A pty pair whose slave is reachable at the stable path ``port``.

    ``name`` is the symlink's file name; ``link_dir`` the directory for it (a private
    temporary directory, removed on :meth:`close`, when None). ``baud`` paces the line at
    the device's UART rate (see the module docstring); None moves bytes unpaced, as fast as
    the pty takes them. ``tx_buffer_bytes`` is the device's output buffer.
    """

    def __init__(
        self,
        name: str,
        link_dir: str | os.PathLike[str] | None = None,
        *,
        baud: int | None = None,
        tx_buffer_bytes: int = 4096,
    ) -> None:
        if not name or os.sep in name or name in (".", ".."):
            raise ValueError(f"name must be a plain file name, got {name!r}")
        if baud is not None and baud <= 0:
            raise ValueError(f"baud must be positive, got {baud}")
        if tx_buffer_bytes <= 0:
            raise ValueError(f"tx_buffer_bytes must be positive, got {tx_buffer_bytes}")
        self._baud = baud
        self._tx = _Wire(tx_buffer_bytes)
        self._rx = _Wire(1 << 20)  # the host's writes: the pty holds them anyway
        self.overflow_bytes = 0  # dropped because the device's TX buffer was full
        self._last_read_s = 0.0
        if link_dir is None:
            self._dir = Path(tempfile.mkdtemp(prefix="snake-sim-"))
            self._own_dir = True
        else:
            self._dir = Path(link_dir)
            self._dir.mkdir(parents=True, exist_ok=True)
            self._own_dir = False
        self._link = self._dir / name
        self._master: int | None = None
        self._poll = select.poll()
        self._known_connected: bool | None = None
        self.lost_bytes = 0
        self.writes = 0  # write calls that put bytes on the pty
        self._open()

    @property
    def port(self) -> str:
        """The path the host opens (a symlink to the current pty slave)."""
        return str(self._link)

    @property
    def slave_path(self) -> str | None:
        """The current ``/dev/pts/N``, or None while unplugged."""
        return os.readlink(self._link) if self._master is not None else None

    @property
    def connected(self) -> bool:
        """True while plugged in and some host holds the port open."""
        if self._master is None:
            return False
        events = self._poll.poll(0)
        return not any(ev & select.POLLHUP for _, ev in events)

    def host_open(self) -> bool:
        """Like :attr:`connected`, but reuses the answer of a :meth:`read` in this same step
        (no second poll)."""
        known = self._known_connected
        return self.connected if known is None else known

    def _connected_for_write(self) -> bool:
        # read() just polled in this same instant (the host cannot open or close the port
        # in between: same thread, no await), so its answer saves a second poll.
        known, self._known_connected = self._known_connected, None
        return self.connected if known is None else known

    def _open(self) -> None:
        master, slave = os.openpty()
        try:
            tty.setraw(slave)  # no echo, no line editing, no CR/LF translation
            slave_path = os.ttyname(slave)
        finally:
            # Nobody holds the slave open until the host does: the master then reports
            # POLLHUP, which is how the emulator knows the port is closed.
            os.close(slave)
        os.set_blocking(master, False)
        self._master = master
        self._poll = select.poll()
        self._poll.register(master, select.POLLIN)
        tmp = self._link.with_name(self._link.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        os.symlink(slave_path, tmp)
        os.replace(tmp, self._link)

    @property
    def device_baud(self) -> int | None:
        """The device UART's rate (None: an unpaced port). A device that switches its baud
        sets it at the instant it would switch; bytes still in its FIFO go at the new rate."""
        return self._baud

    @device_baud.setter
    def device_baud(self, baud: int) -> None:
        if self._baud is None:
            raise ValueError("an unpaced port has no baud rate to change")
        if baud <= 0:
            raise ValueError(f"baud must be positive, got {baud}")
        self._baud = baud

    @property
    def tx_pending(self) -> int:
        """Bytes in the device's TX FIFO, not yet carried to the host."""
        return len(self._tx.fifo)

    def host_baud(self) -> int | None:
        """The rate the host set on its end of the port, or None while no host holds it open
        (or the kernel cannot say)."""
        if self._master is None or not self.host_open():
            return None
        buf = array.array("i", [0] * 11)
        try:
            fcntl.ioctl(self._master, _TCGETS2, buf, True)
        except OSError:
            return None
        return buf[10] or None

    def _line_garbles(self) -> tuple[int, int] | None:
        """(device, host) rates when they disagree beyond a UART's tolerance, else None."""
        device = self._baud
        host = self.host_baud()
        if device is None or host is None:
            return None
        if abs(host - device) <= _BAUD_TOLERANCE * device:
            return None
        return device, host

    def write(self, data: bytes, now_s: float | None = None) -> int:
        """Unpaced: write without blocking and return the bytes the host will get (the rest is
        lost). Paced: queue ``data`` in the TX FIFO at ``now_s`` (simulated s), carry what the
        line has sent by then, and return the bytes the FIFO accepted."""
        if self._baud is None:
            return self._write_now(data)
        if now_s is None:
            raise ValueError("a paced port needs now_s")
        if self._master is None:
            self._known_connected = None
            self.lost_bytes += len(data)
            return 0
        self.pump(now_s)  # what the line has sent by now leaves before the new bytes queue
        accepted = self._tx.push(data, now_s)
        self.overflow_bytes += len(data) - accepted
        return accepted

    def pump(self, now_s: float) -> None:
        """Carry to the host what the line has sent by ``now_s`` (a paced port only)."""
        if self._baud is None or self._master is None:
            self._known_connected = None
            return
        sent = self._tx.take(now_s, self._baud)
        if not sent:
            self._known_connected = None
            return
        garble = self._line_garbles()
        if garble is not None:
            sent = resample_uart(sent, garble[0], garble[1])
        self._write_now(sent)

    def _write_now(self, data: bytes) -> int:
        if not data:
            self._known_connected = None
            return 0
        if not self._connected_for_write():
            self.lost_bytes += len(data)
            return 0
        assert self._master is not None
        try:
            written = os.write(self._master, data)
        except BlockingIOError:
            written = 0
        except OSError as exc:
            if exc.errno not in (errno.EIO, errno.EAGAIN):
                raise
            written = 0
        self.lost_bytes += len(data) - written
        self.writes += int(written > 0)
        return written

    def read(self, now_s: float | None = None) -> bytes:
        """Unpaced: everything the host has written so far (b"" if nothing, closed or
        unplugged). Paced: what the device's UART has received by ``now_s``: the host's bytes
        at the line's rate, garbled when the two ends disagree on the baud."""
        if self._baud is None:
            return self._read_now()
        if now_s is None:
            raise ValueError("a paced port needs now_s")
        baud = self._baud
        garble = self._line_garbles()
        fresh = self._read_now()
        if fresh:
            if garble is not None:
                # The host's UART sends at its rate; the device samples at its own.
                fresh = resample_uart(fresh, garble[1], garble[0])
            # The host wrote them at some instant since the last read: the line may have
            # carried them by now.
            self._rx.push(fresh, self._last_read_s)
        self._last_read_s = now_s
        return self._rx.take(now_s, baud) if self._rx.fifo else b""

    def _read_now(self) -> bytes:
        self._known_connected = None
        if self._master is None:
            return b""
        out = bytearray()
        while True:
            events = self._poll.poll(0)
            if not out:
                self._known_connected = not any(ev & select.POLLHUP for _, ev in events)
            if not any(ev & select.POLLIN for _, ev in events):
                break
            try:
                chunk = os.read(self._master, _READ_CHUNK)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as exc:
                if exc.errno == errno.EIO:  # no slave open
                    break
                raise
            if not chunk:
                break
            out += chunk
        return bytes(out)

    def unplug(self) -> None:
        """Close the master and remove the path (the host's port fails). Idempotent."""
        self._known_connected = None
        if self._master is None:
            return
        master, self._master = self._master, None
        self._tx.clear()  # a powered-off device's buffers are gone
        self._rx.clear()
        with contextlib.suppress(OSError):
            self._poll.unregister(master)
        os.close(master)
        with contextlib.suppress(FileNotFoundError):
            self._link.unlink()

    def replug(self) -> None:
        """Open a fresh pty at the same path. Idempotent while plugged."""
        if self._master is None:
            self._open()

    def close(self) -> None:
        """Unplug for good and remove the private directory. Idempotent."""
        self.unplug()
        if self._own_dir:
            shutil.rmtree(self._dir, ignore_errors=True)
            self._own_dir = False
