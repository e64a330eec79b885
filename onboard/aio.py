"""asyncio helpers the service needs beyond the standard library's.

:func:`wait_for` replaces ``asyncio.wait_for``. On Python 3.11 (which we support)
``asyncio.wait_for`` loses a cancellation that arrives in the loop iteration in which the
awaited future completes: it returns the result and the task runs on as if never cancelled
(fixed in 3.12, where ``wait_for`` is built on ``asyncio.timeout``). The FPGA driver awaits
USB jobs in its worker thread this way all the time, so a ``TaskGroup`` that cancelled the
driver (the uplink failing at start, SIGTERM) could wait for it for ever: the service hung
instead of exiting. ``asyncio.timeout`` has no such window.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable
from typing import TypeVar

T = TypeVar("T")


async def wait_for(aw: Awaitable[T], timeout_s: float | None) -> T:
    """Await ``aw`` for at most ``timeout_s`` seconds (None: no limit); raise TimeoutError
    (``aw`` cancelled) when it runs out. A cancellation of the caller is never lost."""
    async with asyncio.timeout(timeout_s):
        return await aw
