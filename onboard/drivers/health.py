"""Device health as the drivers report it, and the small helpers every driver shares.

Public API:

- ``DeviceState``: what a driver is doing now (an ``Enum``).
- ``DeviceHealth``: a frozen snapshot of one device's health, for the service and the uplink.
- ``HealthTracker``: the mutable record a driver keeps and snapshots.
- ``Backoff``: exponential retry delays (seconds), deterministic (no jitter).
- ``RateMeter``: an exponentially smoothed event rate (Hz) measured on the loop clock.

Times are seconds on the service's clock (the event loop's ``loop.time()``), never wall time.

State table (every driver)::

    STARTING      opening the port / handshaking; also after each restart
    RUNNING       data arrives (LiDAR: scanning, IMU: streaming, FPGA: exchanging)
    STALLED       the port is open but data stopped (LiDAR: no revolution for stall_timeout_s;
                  IMU: no sample for stale_after_s); the driver restarts it with backoff
    UNPLUGGED     the port or USB device is gone (SerialException / OSError / ENODEV); the
                  driver reopens it with backoff
    DEVICE_ERROR  the device answers but reports or shows an error (health error, garbage
                  only, joint count mismatch); ``last_error`` says which
    STOPPED       the driver's run() task ended (cancelled); the device was left safe
"""

from __future__ import annotations

import asyncio
import enum
import math
from collections.abc import Awaitable, Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType

# Deadlines are compared with this slack (s): a timer set for ``deadline - now`` may fire one
# float rounding step before ``deadline``, and on a simulated clock that would spin forever.
TIME_EPS_S = 1e-6


class DeviceState(enum.Enum):
    """What a driver is doing now; see the module docstring for the table."""

    STARTING = "starting"
    RUNNING = "running"
    STALLED = "stalled"
    UNPLUGGED = "unplugged"
    DEVICE_ERROR = "device_error"
    STOPPED = "stopped"


@dataclass(frozen=True, slots=True)
class DeviceHealth:
    """A snapshot of one device's health.

    ``state_since_s``: loop time at which ``state`` was entered; ``last_data_s``: loop time of
    the last good datum (revolution, sample, joint state), ``nan`` if none yet; ``rate_hz``:
    smoothed rate of good data (0 when none); ``restarts``: sessions started after the first;
    ``counters``: device-specific integer counters (decoder drops, CRC errors, lost frames,
    revolutions, ...), read-only.
    """

    device: str
    state: DeviceState
    state_since_s: float
    last_data_s: float
    rate_hz: float
    restarts: int
    last_error: str | None
    counters: Mapping[str, int] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        """True while the device delivers data."""
        return self.state is DeviceState.RUNNING

    def as_dict(self) -> dict[str, object]:
        """Plain JSON-friendly form (the state as its string value)."""
        return {
            "device": self.device,
            "state": self.state.value,
            "state_since_s": self.state_since_s,
            "last_data_s": None if math.isnan(self.last_data_s) else self.last_data_s,
            "rate_hz": self.rate_hz,
            "restarts": self.restarts,
            "last_error": self.last_error,
            "counters": dict(self.counters),
        }


class HealthTracker:
    """The mutable health record of one driver (only that driver writes it)."""

    def __init__(self, device: str, now_s: float = 0.0) -> None:
        self.device = device
        self.state = DeviceState.STARTING
        self.state_since_s = now_s
        self.last_data_s = math.nan
        self.restarts = 0
        self.last_error: str | None = None
        self.rate = RateMeter()

    def set_state(self, state: DeviceState, now_s: float, error: str | None = None) -> None:
        """Enter ``state`` (no-op on the time stamp if already in it); record ``error`` if given."""
        if state is not self.state:
            self.state = state
            self.state_since_s = now_s
        if error is not None:
            self.last_error = error

    def data(self, now_s: float) -> None:
        """Record one good datum at loop time ``now_s``."""
        self.last_data_s = now_s
        self.rate.tick(now_s)

    def snapshot(self, counters: Mapping[str, int]) -> DeviceHealth:
        return DeviceHealth(
            device=self.device,
            state=self.state,
            state_since_s=self.state_since_s,
            last_data_s=self.last_data_s,
            rate_hz=self.rate.rate_hz,
            restarts=self.restarts,
            last_error=self.last_error,
            counters=MappingProxyType(dict(counters)),
        )


class Backoff:
    """Exponential retry delays: ``initial_s``, then times ``factor`` up to ``max_s`` seconds.

    Deterministic on purpose (one robot, nothing to de-synchronise) so simulated runs repeat.
    """

    def __init__(self, initial_s: float, max_s: float, factor: float = 2.0) -> None:
        if not (initial_s > 0.0 and max_s >= initial_s and factor >= 1.0):
            raise ValueError("need initial_s > 0, max_s >= initial_s and factor >= 1")
        self._initial_s = initial_s
        self._max_s = max_s
        self._factor = factor
        self._next_s = initial_s

    def next_delay_s(self) -> float:
        """The delay before the next attempt, seconds; each call grows the following one."""
        delay = self._next_s
        self._next_s = min(self._next_s * self._factor, self._max_s)
        return delay

    def reset(self) -> None:
        """Call after a success: the next failure waits ``initial_s`` again."""
        self._next_s = self._initial_s


class RateMeter:
    """Smoothed event rate in Hz from event times in seconds (EWMA of the intervals)."""

    def __init__(self, smoothing: float = 0.2) -> None:
        if not 0.0 < smoothing <= 1.0:
            raise ValueError("smoothing must lie in (0, 1]")
        self._smoothing = smoothing
        self._last_s = math.nan
        self._interval_s = math.nan

    def tick(self, now_s: float) -> None:
        if not math.isnan(self._last_s):
            dt = now_s - self._last_s
            if dt > 0.0:
                if math.isnan(self._interval_s):
                    self._interval_s = dt
                else:
                    self._interval_s += self._smoothing * (dt - self._interval_s)
        self._last_s = now_s

    def reset(self) -> None:
        """Forget the last event (after a restart the first gap is not an interval)."""
        self._last_s = math.nan

    @property
    def interval_s(self) -> float:
        """Smoothed interval between events, seconds; ``nan`` before two events."""
        return self._interval_s

    @property
    def rate_hz(self) -> float:
        i = self._interval_s
        return 0.0 if math.isnan(i) or i <= 0.0 else 1.0 / i


async def run_sessions(
    health: HealthTracker,
    backoff: Backoff,
    session: Callable[[], Awaitable[None]],
    failures: Mapping[type[Exception], DeviceState | None],
) -> None:
    """A driver's ``run()``: ``session()`` again and again until cancelled.

    A session that ends with one of the ``failures`` exceptions puts the health into the state
    mapped to it (``None``: the session already set the state) with the exception's text, and
    the next session starts after the backoff delay; anything else propagates. On the way out
    (cancellation) the state becomes STOPPED.
    """
    loop = asyncio.get_running_loop()
    kinds = tuple(failures)
    first = True
    try:
        while True:
            if not first:
                health.restarts += 1
            first = False
            try:
                await session()
            except kinds as exc:
                state = next(s for k, s in failures.items() if isinstance(exc, k))
                if state is not None:
                    health.set_state(state, loop.time(), str(exc))
            await asyncio.sleep(backoff.next_delay_s())
    finally:
        health.set_state(DeviceState.STOPPED, loop.time())
