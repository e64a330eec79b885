"""Flow control of the uplink: command rate limit, telemetry rate gates, bounded queues.

Pure and clock-free: every method takes ``now_s``, seconds on the event loop's clock.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


class TokenBucket:
    """A token bucket: ``rate_hz`` tokens a second, at most ``burst`` stored."""

    def __init__(self, rate_hz: float, burst: int, now_s: float) -> None:
        self._rate_hz = rate_hz
        self._burst = float(burst)
        self._tokens = float(burst)
        self._last_s = now_s

    def take(self, now_s: float) -> bool:
        """Take one token if there is one."""
        elapsed = max(0.0, now_s - self._last_s)
        self._last_s = max(self._last_s, now_s)
        self._tokens = min(self._burst, self._tokens + elapsed * self._rate_hz)
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False

    def seconds_to_token(self, now_s: float) -> float:
        """How long from ``now_s`` until :meth:`take` would succeed (0 if it would now)."""
        elapsed = max(0.0, now_s - self._last_s)
        tokens = min(self._burst, self._tokens + elapsed * self._rate_hz)
        return max(0.0, (1.0 - tokens) / self._rate_hz)


class RateGate:
    """Lets messages through at most ``rate_hz`` on average.

    A message is let through when it is no more than a quarter period early, so a publisher
    whose rate equals the gate's passes every message despite jitter; the schedule advances by
    whole periods, so a faster publisher is thinned to ``rate_hz`` on average, and it never
    catches up after a pause (no bursts).
    """

    def __init__(self, rate_hz: float) -> None:
        self._period_s = 1.0 / rate_hz
        self._tolerance_s = 0.25 * self._period_s
        self._next_s = float("-inf")

    def due(self, now_s: float) -> bool:
        """Whether :meth:`admit` would let a message through at ``now_s`` (consumes nothing)."""
        return now_s >= self._next_s - self._tolerance_s

    def admit(self, now_s: float) -> bool:
        if not self.due(now_s):
            return False
        self._next_s = max(
            self._next_s + self._period_s, now_s + self._period_s - self._tolerance_s
        )
        return True


@dataclass(frozen=True, slots=True)
class QueueItem:
    """One telemetry item: its stream, its JSON text, and whether it may be dropped for newer
    telemetry when the queue is full (status, pose, joints, scan: yes; path, events: no)."""

    kind: str
    text: str
    droppable: bool


class TelemetryQueue:
    """A bounded queue that drops the oldest droppable item (then the oldest item) when full."""

    def __init__(self, depth: int) -> None:
        self._depth = depth
        self._items: deque[QueueItem] = deque()
        self.dropped = 0

    def __len__(self) -> int:
        return len(self._items)

    def push(self, item: QueueItem) -> None:
        if len(self._items) >= self._depth:
            self._drop_one()
        self._items.append(item)

    def pop(self) -> QueueItem:
        return self._items.popleft()

    def _drop_one(self) -> None:
        for i, queued in enumerate(self._items):
            if queued.droppable:
                del self._items[i]
                break
        else:
            self._items.popleft()
        self.dropped += 1
