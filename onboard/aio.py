"""asyncio helpers the service needs beyond the standard library's.

:func:`wait_for` replaces ``asyncio.wait_for``. On Python 3.11 (which we support)
``asyncio.wait_for`` loses a cancellation that arrives in the loop iteration in which the
awaited future completes: it returns the result and the task runs on as if never cancelled
(fixed in 3.12, where ``wait_for`` is built on ``asyncio.timeout``). The FPGA driver awaits
USB jobs in its worker thread this way all the time, so a ``TaskGroup`` that cancelled the
driver (the uplink failing at start, SIGTERM) could wait for it for ever: the service hung
instead of exiting. ``asyncio.timeout`` has no such window.

:class:`PreciseEpollSelector` is the selector of the robot's event loop: epoll, which scales
to any number of descriptors (select() fails above 1023, and a peer can open that many
connections), with select()'s microsecond timeouts. epoll takes whole milliseconds and
Python rounds up, so a 50 Hz tick would wake 0-1 ms late every time; instead the timeout is
waited with select() on the epoll descriptor itself, which is readable exactly when epoll
has events (epoll(7)), and the events are then taken with a zero timeout.
"""

from __future__ import annotations

import asyncio
import select
import selectors
from collections.abc import Awaitable
from typing import TypeVar

T = TypeVar("T")


async def wait_for(aw: Awaitable[T], timeout_s: float | None) -> T:
    """Await ``aw`` for at most ``timeout_s`` seconds (None: no limit); raise TimeoutError
    (``aw`` cancelled) when it runs out. A cancellation of the caller is never lost."""
    async with asyncio.timeout(timeout_s):
        return await aw


class PreciseEpollSelector(selectors.EpollSelector):
    """epoll with microsecond timeouts (see the module's docstring). Linux only, as the
    service is."""

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        if timeout is None or timeout <= 0:
            return super().select(timeout)
        try:
            select.select([self.fileno()], [], [], timeout)
        except (ValueError, OSError):  # the epoll fd above select()'s range: ms timeouts
            return super().select(timeout)
        return super().select(0)
