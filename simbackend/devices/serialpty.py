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
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import shutil
import tempfile
import tty
from pathlib import Path

__all__ = ["SerialPty"]

_READ_CHUNK = 4096


class SerialPty:
    """A pty pair whose slave is reachable at the stable path ``port``.

    ``name`` is the symlink's file name; ``link_dir`` the directory for it (a private
    temporary directory, removed on :meth:`close`, when None).
    """

    def __init__(self, name: str, link_dir: str | os.PathLike[str] | None = None) -> None:
        if not name or os.sep in name or name in (".", ".."):
            raise ValueError(f"name must be a plain file name, got {name!r}")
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

    def write(self, data: bytes) -> int:
        """Write without blocking; returns the bytes the host will get (the rest is lost)."""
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

    def read(self) -> bytes:
        """Everything the host has written so far (b"" if nothing, closed or unplugged)."""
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
