"""A bounded asyncio mailbox where the newest item wins.

The drivers hand their data (LiDAR scans, IMU samples) to consumers through one of these: a
producer never blocks and never grows memory; when the consumer falls behind, the oldest
items are dropped and counted (``overwritten``). ``latest`` always holds the newest item, so a
consumer that only wants the current value need not drain the queue.
"""

from __future__ import annotations

import asyncio
from typing import Generic, TypeVar

T = TypeVar("T")


class Mailbox(Generic[T]):
    """Bounded FIFO of at most ``capacity`` items; ``put`` drops the oldest when full."""

    def __init__(self, capacity: int = 1) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self._queue: asyncio.Queue[T] = asyncio.Queue(maxsize=capacity)
        self.latest: T | None = None
        self.overwritten = 0
        self.delivered = 0

    def put(self, item: T) -> None:
        """Store ``item`` without waiting; the oldest queued item goes if the box is full."""
        if self._queue.full():
            self._queue.get_nowait()
            self.overwritten += 1
        self._queue.put_nowait(item)
        self.latest = item

    async def get(self, timeout_s: float | None = None) -> T:
        """The oldest queued item, waiting at most ``timeout_s`` seconds (``TimeoutError``)."""
        queue = self._queue
        if not queue.empty():
            item = queue.get_nowait()  # what Queue.get does then, without arming a timeout
        elif timeout_s is None:
            item = await queue.get()
        else:
            async with asyncio.timeout(timeout_s):
                item = await queue.get()
        self.delivered += 1
        return item

    def get_nowait(self) -> T | None:
        """The oldest queued item, or ``None`` if the box is empty."""
        try:
            item = self._queue.get_nowait()
        except asyncio.QueueEmpty:
            return None
        self.delivered += 1
        return item

    def drain(self) -> list[T]:
        """Every queued item, oldest first, emptying the box."""
        items: list[T] = []
        while (item := self.get_nowait()) is not None:
            items.append(item)
        return items

    def qsize(self) -> int:
        return self._queue.qsize()
