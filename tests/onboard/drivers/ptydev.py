"""A pty standing in for a USB-serial device, at a stable path so it can be unplugged/replugged.

The device end is the pty master; the driver opens the slave through a symlink that this
helper owns (``port``). ``unplug()`` closes the master (the driver's pyserial then raises
``SerialException``, as with a real adapter pulled out) and removes the link (reopening fails
as for a vanished /dev node); ``replug()`` makes a fresh pty behind the same link.
"""

from __future__ import annotations

import contextlib
import os
import tty
from pathlib import Path


class PtyDevice:
    def __init__(self, link: Path) -> None:
        self.port = str(link)
        self._link = link
        self._master = -1
        self._slave = -1
        self.replug()

    @property
    def plugged(self) -> bool:
        return self._master >= 0

    def replug(self) -> None:
        if self.plugged:
            return
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        with contextlib.suppress(FileNotFoundError):
            self._link.unlink()
        self._link.symlink_to(os.ttyname(slave))

    def unplug(self) -> None:
        if not self.plugged:
            return
        os.close(self._master)
        os.close(self._slave)
        self._master = self._slave = -1
        with contextlib.suppress(FileNotFoundError):
            self._link.unlink()

    def write(self, data: bytes) -> None:
        """Send bytes to the driver (dropped while unplugged)."""
        if self.plugged and data:
            os.write(self._master, data)

    def read(self) -> bytes:
        """Every byte the driver has written so far (b"" if none or unplugged)."""
        out = bytearray()
        while self.plugged:
            try:
                chunk = os.read(self._master, 4096)
            except (BlockingIOError, OSError):
                break
            if not chunk:
                break
            out += chunk
        return bytes(out)

    def close(self) -> None:
        self.unplug()
