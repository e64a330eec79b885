"""The systemd notify protocol: a datagram to ``$NOTIFY_SOCKET``, a few lines of stdlib.

``READY=1`` once the uplink is bound and the devices are open (or known missing, said in
``STATUS=``), ``WATCHDOG=1`` only while the control loop keeps its deadline, ``STOPPING=1`` on
shutdown (DESIGN §10). Without ``$NOTIFY_SOCKET`` (not started by systemd) every call is a no-op.
An abstract socket address starts with ``@``.
"""

from __future__ import annotations

import os
import socket
from collections import deque

SENT_KEPT = 64


class Notifier:
    """Sends sd_notify messages; silent when the service was not started with Type=notify."""

    def __init__(self, address: str | None = None) -> None:
        self._address = address if address is not None else os.environ.get("NOTIFY_SOCKET")
        # The last messages sent (tests, diagnostics): bounded, as the service pings the
        # watchdog every second for as long as it runs. ``count`` counts them all.
        self.sent: deque[str] = deque(maxlen=SENT_KEPT)
        self.count = 0
        self.errors = 0

    @property
    def enabled(self) -> bool:
        return bool(self._address)

    def notify(self, *fields: str) -> bool:
        """Send ``KEY=VALUE`` fields in one datagram; False if nothing was sent."""
        if not self._address:
            return False
        address = self._address
        if address.startswith("@"):
            address = "\0" + address[1:]
        payload = "\n".join(fields).encode()
        try:
            with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC) as sock:
                sock.setblocking(False)
                sock.sendto(payload, address)
        except OSError:
            # systemd may have gone away (or the socket is full): never let this hurt the robot.
            self.errors += 1
            return False
        self.sent.append("\n".join(fields))
        self.count += 1
        return True

    def ready(self, status: str) -> bool:
        return self.notify("READY=1", f"STATUS={status}")

    def status(self, status: str) -> bool:
        return self.notify(f"STATUS={status}")

    def watchdog(self) -> bool:
        return self.notify("WATCHDOG=1")

    def stopping(self) -> bool:
        return self.notify("STOPPING=1", "STATUS=stopping")


def watchdog_interval_s() -> float | None:
    """Half of systemd's ``WATCHDOG_USEC`` (the recommended ping interval), or None."""
    usec = os.environ.get("WATCHDOG_USEC")
    pid = os.environ.get("WATCHDOG_PID")
    if not usec or (pid and pid != str(os.getpid())):
        return None
    try:
        return max(int(usec) / 2e6, 0.01)
    except ValueError:
        return None
