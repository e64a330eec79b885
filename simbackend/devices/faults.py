"""Fault injection for the emulated devices, driven from tests.

Every device owns one :class:`FaultInjector` (``device.faults``), the same small interface for
all three::

    faults.drop_bytes(probability=1.0, count=None)     lose outgoing bytes
    faults.corrupt_bytes(probability=1.0, count=None)  flip bits in outgoing bytes
    faults.delay_bytes(delay_s)                        hold outgoing bytes back (FIFO kept)
    faults.stall() / faults.resume()                   stop / restart sending altogether
    faults.unplug() / faults.replug()                  the device leaves / returns
    faults.clear()                                     all byte faults off (not the plug)
    faults.plugged                                     True unless unplugged

"Outgoing" is device -> host (scan nodes, IMU frames, FPGA state frames). With ``count`` set,
a drop or corruption hits exactly the next ``count`` bytes (deterministic) and then switches
itself off; without it every byte is hit with ``probability``, drawn from the device's seeded
generator, until cleared. Delays are in simulated seconds.

What the host sees is what the real libraries report (DESIGN §3): a serial device that is
unplugged has its pty master closed, so pyserial raises ``SerialException`` on the open port
and cannot open the path (its symlink is removed); replug opens a new pty and points the same
path at it. A USB device that is unplugged raises ``usb.core.USBError`` errno 19 (ENODEV) on
every call of a handle opened before, and ``usb.core.find`` no longer lists it; a stalled or
silent one makes ``read`` raise ``usb.core.USBTimeoutError`` errno 110. See each device.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np

__all__ = ["FaultInjector"]


class FaultInjector:
    """The byte faults of one device's outgoing stream, plus its plug state.

    ``rng`` draws the random drops and corruptions; ``on_unplug`` / ``on_replug`` are the
    device's own actions (close its transport, open a new one).
    """

    def __init__(
        self,
        rng: np.random.Generator,
        on_unplug: Callable[[], None],
        on_replug: Callable[[], None],
    ) -> None:
        self._rng = rng
        self._on_unplug = on_unplug
        self._on_replug = on_replug
        self._drop_probability = 0.0
        self._drop_count: int | None = None
        self._corrupt_probability = 0.0
        self._corrupt_count: int | None = None
        self._delay_s = 0.0
        self._queue: deque[tuple[float, bytes]] = deque()
        self._stalled = False
        self._plugged = True
        self.dropped_bytes = 0
        self.corrupted_bytes = 0

    # -- the interface for tests -------------------------------------------------------------

    def drop_bytes(self, probability: float = 1.0, count: int | None = None) -> None:
        """Drop outgoing bytes: the next ``count`` ones, or each with ``probability``."""
        p = _probability(probability)
        self._drop_count = _count(count)
        self._drop_probability = 1.0 if self._drop_count is not None else p

    def corrupt_bytes(self, probability: float = 1.0, count: int | None = None) -> None:
        """Corrupt outgoing bytes (XOR with a random non-zero byte): next ``count``, or each
        with ``probability``."""
        p = _probability(probability)
        self._corrupt_count = _count(count)
        self._corrupt_probability = 1.0 if self._corrupt_count is not None else p

    def delay_bytes(self, delay_s: float) -> None:
        """Hold every outgoing byte back by ``delay_s`` simulated seconds (0 = no delay)."""
        if not (math.isfinite(delay_s) and delay_s >= 0.0):
            raise ValueError(f"delay_s must be a finite number >= 0, got {delay_s!r}")
        self._delay_s = float(delay_s)

    def stall(self) -> None:
        """Stop sending: bytes the device produces meanwhile are lost, delayed ones held."""
        self._stalled = True

    def resume(self) -> None:
        """Undo ``stall``."""
        self._stalled = False

    def unplug(self) -> None:
        """The device disappears from the host (see the module docstring). Idempotent."""
        if self._plugged:
            self._plugged = False
            self._queue.clear()
            self._on_unplug()

    def replug(self) -> None:
        """The device comes back (a fresh transport at the same port / USB ids). Idempotent."""
        if not self._plugged:
            self._plugged = True
            self._on_replug()

    def clear(self) -> None:
        """Switch every byte fault off; queued delayed bytes are still delivered."""
        self._drop_probability = 0.0
        self._drop_count = None
        self._corrupt_probability = 0.0
        self._corrupt_count = None
        self._delay_s = 0.0
        self._stalled = False

    @property
    def plugged(self) -> bool:
        return self._plugged

    @property
    def stalled(self) -> bool:
        return self._stalled

    @property
    def active(self) -> bool:
        """True if any byte fault is on or delayed bytes are pending."""
        return bool(
            self._stalled
            or self._drop_probability > 0.0
            or self._corrupt_probability > 0.0
            or self._delay_s > 0.0
            or self._queue
        )

    # -- the interface for devices ------------------------------------------------------------

    def process(self, data: bytes, now_s: float) -> bytes:
        """The bytes to put on the wire at ``now_s`` given the device produced ``data`` now.

        Applies stall, drop, corruption, then delay; delayed bytes that fall due now come
        first, and everything leaves in production order.
        """
        if not self._plugged:
            return b""
        if self._stalled:  # nothing leaves the device; delayed bytes wait for resume()
            self.dropped_bytes += len(data)
            return b""
        if data and self._drop_probability > 0.0:
            data = self._drop(data)
        if data and self._corrupt_probability > 0.0:
            data = self._corrupt(data)
        if self._delay_s > 0.0 or self._queue:
            if data:
                self._queue.append((now_s + self._delay_s, data))
            out = bytearray()
            while self._queue and self._queue[0][0] <= now_s:
                out += self._queue.popleft()[1]
            return bytes(out)
        return data

    def _hit_mask(self, size: int, probability: float, count: int | None) -> np.ndarray:
        if count is not None:
            mask = np.zeros(size, dtype=bool)
            mask[: min(count, size)] = True
            return mask
        if probability >= 1.0:
            return np.ones(size, dtype=bool)
        return np.asarray(self._rng.random(size) < probability)

    def _drop(self, data: bytes) -> bytes:
        mask = self._hit_mask(len(data), self._drop_probability, self._drop_count)
        hits = int(mask.sum())
        self.dropped_bytes += hits
        if self._drop_count is not None:
            self._drop_count -= hits
            if self._drop_count <= 0:
                self._drop_probability, self._drop_count = 0.0, None
        return bytes(np.frombuffer(data, dtype=np.uint8)[~mask].tobytes())

    def _corrupt(self, data: bytes) -> bytes:
        mask = self._hit_mask(len(data), self._corrupt_probability, self._corrupt_count)
        hits = int(mask.sum())
        self.corrupted_bytes += hits
        if self._corrupt_count is not None:
            self._corrupt_count -= hits
            if self._corrupt_count <= 0:
                self._corrupt_probability, self._corrupt_count = 0.0, None
        buf = np.frombuffer(data, dtype=np.uint8).copy()
        buf[mask] ^= self._rng.integers(1, 256, size=hits, dtype=np.uint8)
        return buf.tobytes()


def _probability(p: float) -> float:
    if not (math.isfinite(p) and 0.0 <= p <= 1.0):
        raise ValueError(f"probability must lie in [0, 1], got {p!r}")
    return float(p)


def _count(count: int | None) -> int | None:
    if count is None:
        return None
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count!r}")
    return int(count)
