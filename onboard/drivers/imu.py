"""The WIT-motion IMU driver: serial frames in, timestamped ``ImuSample`` s out.

Public API::

    ImuParams(port, baudrate=115200, stale_after_s=0.1, reopen_after_s=1.0, ...)
    WitImuDriver(params)
        .run()            long-running task: open, stream, detect staleness, reopen on unplug
        .samples          Mailbox[ImuSample] (bounded, newest wins; .latest = newest sample)
        .health()         DeviceHealth (counters: samples, frames, dropped_bytes, ...)

One ``ImuSample`` per 0x53 angles frame, stamped with the loop time at which its bytes were
read, carrying the latest 0x52 angular rate and 0x51 acceleration seen before it (the device
sends 0x51, 0x52, 0x53 in that order each cycle). The port's bytes are decoded as they arrive,
in the event loop's read callback (``open_callback_port``): at 200 samples a second a reader
task would be woken, and a read timeout armed and cancelled, for every sample. A watch task
wakes only at the deadlines below (one timer each, moved on by the samples). Units: radians,
rad/s, m/s². The sensor is mounted with its axes along the head's (x forward, y left, z up), so
its frame is the ``ImuSample`` body frame as is.

Health: RUNNING while samples arrive; STALLED when no byte arrived for ``stale_after_s``;
DEVICE_ERROR when bytes arrive but none forms a sample for ``stale_after_s`` (garbage: wrong
baud rate or a broken line); the decoder's drop counters are in ``counters`` and any growth is
noted in ``last_error``. After ``reopen_after_s`` without a sample the port is closed and
reopened, with backoff; an unplugged port (``SerialException`` / ``OSError``) is UNPLUGGED and
reopened the same way. Times are loop seconds (simulated or real), never wall time.
"""

from __future__ import annotations

import asyncio

from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.datatypes import ImuSample
from onboard.drivers.health import (
    TIME_EPS_S,
    Backoff,
    DeviceHealth,
    DeviceState,
    HealthTracker,
    run_sessions,
)
from onboard.drivers.interfaces import RawTap
from onboard.drivers.mailbox import Mailbox
from onboard.drivers.serialport import CallbackPort, PortGone, close_port, open_callback_port
from protocol import imu as wit


class ImuParams(BaseModel):
    """Parameters of the WIT IMU driver (times in seconds on the loop clock)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    port: str = "/dev/snake-imu"
    baudrate: int = Field(default=115200, gt=0)
    stale_after_s: float = Field(default=0.1, gt=0.0)
    reopen_after_s: float = Field(default=1.0, gt=0.0)
    open_timeout_s: float = Field(default=2.0, gt=0.0)
    close_timeout_s: float = Field(default=0.5, gt=0.0)
    backoff_initial_s: float = Field(default=0.1, gt=0.0)
    backoff_max_s: float = Field(default=5.0, gt=0.0)
    queue_capacity: int = Field(default=64, ge=1)

    @model_validator(mode="after")
    def _check_times(self) -> ImuParams:
        if self.reopen_after_s < self.stale_after_s:
            raise ValueError("reopen_after_s must be >= stale_after_s")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be >= backoff_initial_s")
        return self


class _Restart(Exception):
    """The session should end and the port be reopened (stale for too long)."""


class WitImuDriver:
    """Reads a WIT-motion IMU on a serial port; see the module docstring."""

    def __init__(self, params: ImuParams | None = None) -> None:
        self.params = params if params is not None else ImuParams()
        self._samples: Mailbox[ImuSample] = Mailbox(self.params.queue_capacity)
        self._decoder = wit.FrameDecoder()
        self._health = HealthTracker("imu")
        self._backoff = Backoff(self.params.backoff_initial_s, self.params.backoff_max_s)
        self._rate: tuple[float, float, float] | None = None
        self._accel: tuple[float, float, float] | None = None
        self._sample_count = 0
        self._reported_garbage = 0
        # The stream of the current session (see _session): the last sample's loop time, bytes
        # since it, whether the silence has lasted long enough to reopen, and the future the
        # watch waits on (resolved by its timer, by the port's loss or by a due reopen).
        self._last_sample_s = 0.0
        self._bytes_since_sample = 0
        self._restart_due = False
        self._wake: asyncio.Future[None]
        self.raw_tap: RawTap | None = None  # every byte received (the flight recorder)

    @property
    def samples(self) -> Mailbox[ImuSample]:
        return self._samples

    def health(self) -> DeviceHealth:
        d = self._decoder
        return self._health.snapshot(
            {
                "samples": self._sample_count,
                "frames": d.frames,
                "dropped_bytes": d.dropped_bytes,
                "bad_checksums": d.bad_checksums,
                "unknown_types": d.unknown_types,
                "overwritten": self._samples.overwritten,
            }
        )

    async def run(self) -> None:
        """Stream until cancelled; failures are reported in ``health()`` and retried."""
        loop = asyncio.get_running_loop()
        self._health.set_state(DeviceState.STARTING, loop.time())
        # a stale stream (_Restart) has set its state and error when it went stale
        await run_sessions(
            self._health,
            self._backoff,
            lambda: self._session(loop),
            {PortGone: DeviceState.UNPLUGGED, _Restart: None},
        )

    async def _session(self, loop: asyncio.AbstractEventLoop) -> None:
        p = self.params
        self._health.set_state(DeviceState.STARTING, loop.time())
        port: CallbackPort | None = None
        self._last_sample_s = loop.time()
        self._bytes_since_sample = 0
        self._restart_due = False
        self._wake = loop.create_future()
        try:
            port = await open_callback_port(
                p.port, p.baudrate, p.open_timeout_s, lambda data: self._on_data(loop, data)
            )
            self._health.rate.reset()
            await self._watch(loop, port)
        finally:
            await close_port(port, p.close_timeout_s)

    def _on_data(self, loop: asyncio.AbstractEventLoop, data: bytes) -> None:
        """Bytes from the port, as they arrive (the port's callback: no task is woken)."""
        now = loop.time()
        if self.raw_tap is not None:
            self.raw_tap("rx", data)
        self._bytes_since_sample += len(data)
        got_sample = False
        for frame in self._decoder.feed(data):
            got_sample |= self._handle(frame, now)
        self._note_garbage(now)
        if got_sample:
            self._last_sample_s = now
            self._bytes_since_sample = 0
            self._health.set_state(DeviceState.RUNNING, now)
            self._backoff.reset()
        elif self._check_silence(now):
            self._restart_due = True
            self._wake_up()

    async def _watch(self, loop: asyncio.AbstractEventLoop, port: CallbackPort) -> None:
        """Wake when the stream would go stale, then when it would be time to reopen (one
        timer per deadline: a sample only moves the deadline on), until the port goes."""

        def on_lost(_: asyncio.Future[BaseException]) -> None:
            self._wake_up()

        port.lost.add_done_callback(on_lost)
        try:
            await self._watch_deadlines(loop, port)
        finally:
            port.lost.remove_done_callback(on_lost)

    async def _watch_deadlines(self, loop: asyncio.AbstractEventLoop, port: CallbackPort) -> None:
        p = self.params
        while True:
            if self._restart_due:
                raise _Restart
            if port.lost.done():
                raise port.lost.result()
            stale_at = self._last_sample_s + p.stale_after_s
            if loop.time() < stale_at - TIME_EPS_S:
                wake_at = stale_at
            else:
                wake_at = self._last_sample_s + p.reopen_after_s
            timer = loop.call_at(wake_at, self._wake_up)
            try:
                await self._wake
            finally:
                timer.cancel()
            self._wake = loop.create_future()
            now = loop.time()
            if port.lost.done() or self._restart_due:
                continue
            if now < self._last_sample_s + p.stale_after_s - TIME_EPS_S:
                continue  # a sample came meanwhile: the deadline moved on
            if self._check_silence(now):
                raise _Restart

    def _wake_up(self) -> None:
        if not self._wake.done():
            self._wake.set_result(None)

    def _check_silence(self, now: float) -> bool:
        """Mark the stream stale once ``stale_after_s`` has passed without a sample (garbage
        or silence); True once ``reopen_after_s`` has."""
        p = self.params
        silent_s = now - self._last_sample_s
        if now >= self._last_sample_s + p.stale_after_s - TIME_EPS_S:
            if self._bytes_since_sample > 0:
                self._health.set_state(
                    DeviceState.DEVICE_ERROR,
                    now,
                    f"{self._bytes_since_sample} bytes but no valid sample for {silent_s:.3f} s "
                    "(garbage: wrong baud rate or a damaged line?)",
                )
            else:
                self._health.set_state(DeviceState.STALLED, now, f"no data for {silent_s:.3f} s")
        return now >= self._last_sample_s + p.reopen_after_s - TIME_EPS_S

    def _handle(self, frame: wit.ImuFrame, now_s: float) -> bool:
        """Take one decoded frame; True if it completed a sample."""
        if isinstance(frame, wit.AngularRate):
            self._rate = (frame.wx_radps, frame.wy_radps, frame.wz_radps)
        elif isinstance(frame, wit.Acceleration):
            self._accel = (frame.ax_mps2, frame.ay_mps2, frame.az_mps2)
        elif isinstance(frame, wit.Angles):
            sample = ImuSample(
                stamp_s=now_s,
                roll_rad=frame.roll_rad,
                pitch_rad=frame.pitch_rad,
                yaw_rad=frame.yaw_rad,
                rate_radps=self._rate if self._rate is not None else (0.0, 0.0, 0.0),
                accel_mps2=self._accel if self._accel is not None else (0.0, 0.0, 9.80665),
            )
            self._samples.put(sample)
            self._sample_count += 1
            self._health.data(now_s)
            return True
        return False

    def _note_garbage(self, now_s: float) -> None:
        d = self._decoder
        garbage = d.dropped_bytes + d.bad_checksums
        if garbage > self._reported_garbage:
            self._reported_garbage = garbage
            self._health.last_error = (
                f"garbage in the stream at t={now_s:.3f} s: {d.dropped_bytes} bytes dropped, "
                f"{d.bad_checksums} bad checksums so far"
            )
