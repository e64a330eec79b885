"""The WIT-motion IMU driver: finds and configures the sensor, then serial frames in,
timestamped ``ImuSample`` s out.

Public API::

    ImuParams(port, baudrate=115200, rate_hz=200.0, content=("acc", "gyro", "angle"),
              configure=True, stale_after_s=0.1, reopen_after_s=1.0, ...)
    WitImuDriver(params)
        .run()            long-running task: find, configure, stream, detect staleness,
                          reopen on unplug
        .probe(samples=3) one look at the sensor without writing to it (``snake-onboard
                          probe``): an ``ImuProbe`` (baud, rate, content, version, samples)
                          or ``ImuProbeError`` with a one-line reason
        .samples          Mailbox[ImuSample] (bounded, newest wins; .latest = newest sample)
        .settings         SensorSettings the sensor reported last (None before)
        .health()         DeviceHealth (counters: samples, frames, dropped_bytes, ...)

Connecting (each session, so also after an unplug or a power cycle), as WIT's own SDK scans
(``AutoScanSensor`` in its Linux example: a register read at each baud, 200 ms, twice):

1. **Find the baud.** For the configured ``baudrate`` first, then ``probe_bauds`` (9600, the
   factory rate, 115200, then WIT's other rates), open the port, send a register read of
   RSW, RRATE and BAUD (``FF AA 27 02 00``) and wait ``probe_timeout_s`` for the 0x5F answer,
   ``probe_attempts`` times (once more if frames came meanwhile). The baud is found when the
   answer comes, or, for firmware without register reads, when ``probe_min_frames`` valid
   frames arrived. After a stall or an unplug, the next ``QUICK_FINDS`` (3) sessions look
   only at the baud the sensor was found at, so it is back within a read of its return.
2. **Configure if needed.** If the content (RSW), output rate (RRATE) or baud differ from the
   configuration (and ``configure``), unlock (``FF AA 69 88 B5``), set the baud first (the
   sensor switches at once, so the port is reopened at the new baud and unlocked again),
   then content and rate, and save (``FF AA 00 00 00``), ``command_gap_s`` between
   commands; then read the registers again: a mismatch is DEVICE_ERROR. A sensor already
   right gets no write at all.
3. **Stream.** One ``ImuSample`` per 0x53 angles frame, stamped with the loop time at which
   its bytes were read, carrying the latest 0x52 angular rate and 0x51 acceleration seen
   before it (the device sends its frames in ascending type order each cycle). The port's
   bytes are decoded as they arrive, in the event loop's read callback
   (``open_callback_port``): at 200 samples a second a reader task would be woken, and a
   read timeout armed and cancelled, for every sample. A watch task wakes only at the
   deadlines below (one timer each, moved on by the samples). Units: radians, rad/s, m/s².
   The sensor is mounted with its axes along the head's (x forward, y left, z up), so its
   frame is the ``ImuSample`` body frame as is.

Health: STARTING while finding and configuring; DEVICE_ERROR when no baud gives a valid
frame (with bytes seen: a broken line or a non-WIT device) or the settings do not take,
STALLED when the port stays silent at every baud; then the session is retried with backoff.
While streaming: RUNNING while samples arrive; STALLED when no byte arrived for
``stale_after_s``; DEVICE_ERROR when bytes arrive but none forms a sample for
``stale_after_s`` (garbage); the decoder's drop counters are in ``counters`` and any growth
is noted in ``last_error``. After ``reopen_after_s`` without a sample the session ends and
starts again (finding the baud anew); an unplugged port (``SerialException`` /
``OSError``) is UNPLUGGED and reopened the same way. Times are loop seconds (simulated or
real), never wall time; every wait has a timeout.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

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
from onboard.errors import DeviceError
from protocol import imu as wit

ContentName = Literal[
    "time", "acc", "gyro", "angle", "mag", "port", "press", "gps", "velocity", "quater", "gsa"
]

# The bauds tried after the configured one: the factory rate, the usual one, then the rest.
DEFAULT_PROBE_BAUDS = (9600, 115200, 2400, 4800, 19200, 38400, 57600, 230400, 460800, 921600)
# Sessions that look only at the baud the sensor was last found at, before a whole search.
QUICK_FINDS = 3


class ImuParams(BaseModel):
    """Parameters of the WIT IMU driver (times in seconds on the loop clock).

    ``baudrate``, ``rate_hz`` and ``content`` are what the sensor is brought to (WIT's
    rates: ``protocol.imu.BAUD_CODES`` and ``RATE_CODES``; ``content`` names RSW bits and
    must hold ``angle``, the frame that makes a sample); ``configure = false`` never writes
    to the sensor (it is only found and read as it is).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    port: str = "/dev/snake-imu"
    baudrate: int = Field(default=115200, gt=0)
    rate_hz: float = 200.0
    content: tuple[ContentName, ...] = ("acc", "gyro", "angle")
    configure: bool = True
    probe_bauds: tuple[int, ...] = DEFAULT_PROBE_BAUDS
    probe_timeout_s: float = Field(default=0.25, gt=0.0)
    probe_attempts: int = Field(default=2, ge=1)
    probe_min_frames: int = Field(default=3, ge=1)
    command_gap_s: float = Field(default=0.05, ge=0.0)
    stale_after_s: float = Field(default=0.1, gt=0.0)
    reopen_after_s: float = Field(default=1.0, gt=0.0)
    open_timeout_s: float = Field(default=2.0, gt=0.0)
    close_timeout_s: float = Field(default=0.5, gt=0.0)
    backoff_initial_s: float = Field(default=0.1, gt=0.0)
    backoff_max_s: float = Field(default=5.0, gt=0.0)
    queue_capacity: int = Field(default=64, ge=1)

    @field_validator("baudrate")
    @classmethod
    def _wit_baud(cls, v: int) -> int:
        wit.baud_code(v)
        return v

    @field_validator("probe_bauds")
    @classmethod
    def _wit_bauds(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        bad = [b for b in v if b not in wit.BAUD_CODES]
        if bad:
            raise ValueError(f"not WIT baud rates: {bad} (use {sorted(wit.BAUD_CODES)})")
        return v

    @field_validator("rate_hz")
    @classmethod
    def _wit_rate(cls, v: float) -> float:
        wit.rate_code(v)
        return float(v)

    @field_validator("content")
    @classmethod
    def _has_angles(cls, v: tuple[ContentName, ...]) -> tuple[ContentName, ...]:
        if "angle" not in v:
            raise ValueError("content must hold 'angle' (the 0x53 frame makes each sample)")
        return v

    @model_validator(mode="after")
    def _check_times(self) -> ImuParams:
        if self.reopen_after_s < self.stale_after_s:
            raise ValueError("reopen_after_s must be >= stale_after_s")
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be >= backoff_initial_s")
        need = self.rate_hz * wit.FRAME_LENGTH * len(set(self.content))
        if need > self.baudrate / 10.0:
            raise ValueError(
                f"{self.rate_hz:g} Hz of {len(set(self.content))} frames needs {need:g} B/s, "
                f"more than {self.baudrate} baud carries ({self.baudrate // 10} B/s)"
            )
        return self

    @property
    def content_flags(self) -> wit.Content:
        """``content`` as RSW bits."""
        flags = wit.Content(0)
        for name in self.content:
            flags |= wit.Content[name.upper()]
        return flags


@dataclass(frozen=True, slots=True)
class SensorSettings:
    """What the sensor reports: its ``baudrate`` (the port's), output ``rate_hz`` (None for
    RRATE 'once', 'none' or an unknown ``rate_code``), ``content`` (RSW bits) and firmware
    ``version`` (the 0x53 frame's fourth word; None before one arrived). ``content`` and
    ``rate_code`` are None when the firmware does not answer register reads."""

    baudrate: int
    rate_code: int | None
    content: wit.Content | None
    version: int | None

    @property
    def rate_hz(self) -> float | None:
        return None if self.rate_code is None else wit.rate_hz_of(self.rate_code)

    @property
    def content_names(self) -> tuple[str, ...]:
        """The RSW bits as lower-case names (``acc``, ``gyro``, ...), in frame order."""
        if self.content is None:
            return ()
        return tuple((c.name or "").lower() for c in wit.Content if c.value & self.content.value)


@dataclass(frozen=True, slots=True)
class ImuProbe:
    """The answer of :meth:`WitImuDriver.probe`."""

    port: str
    settings: SensorSettings
    samples: tuple[ImuSample, ...]


class ImuProbeError(DeviceError):
    """The IMU could not be probed; the message is a one-line reason."""


class _Restart(Exception):
    """The session should end and the port be reopened (stale for too long)."""


class _NoSensor(Exception):
    """No baud gave a valid frame; ``state`` is the health state to report."""

    def __init__(self, message: str, state: DeviceState) -> None:
        super().__init__(message)
        self.state = state


class _ConfigFailed(Exception):
    """The sensor did not take the settings written to it."""


def _write_port(port: CallbackPort, data: bytes) -> None:
    transport = port.transport
    if port.lost.done() or not isinstance(transport, asyncio.WriteTransport):
        raise PortGone("serial port closed")
    try:
        transport.write(data)
    except Exception as exc:  # pyserial and OS errors alike: the port is gone
        raise PortGone(f"write failed: {exc}") from exc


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
        self._writes = 0  # configuration commands written (unlock, set, save)
        self._version: int | None = None
        self.settings: SensorSettings | None = None
        self._quick_finds = 0  # sessions since the last whole search (see _find)
        # While finding and configuring (not streaming): valid frames seen, and the future a
        # register read waits on.
        self._streaming = False
        self._frames_seen = 0
        self._answer: asyncio.Future[wit.RegisterValues] | None = None
        # The stream of the current session (see _session): the last sample's loop time, bytes
        # since it, whether the silence has lasted long enough to reopen, and the future the
        # watch waits on (resolved by its timer, by the port's loss or by a due reopen).
        self._last_sample_s = 0.0
        self._bytes_since_sample = 0
        self._restart_due = False
        self._wake: asyncio.Future[None]
        self.raw_tap: RawTap | None = None  # every byte both ways (the flight recorder)

    @property
    def samples(self) -> Mailbox[ImuSample]:
        return self._samples

    def health(self) -> DeviceHealth:
        d = self._decoder
        s = self.settings
        return self._health.snapshot(
            {
                "samples": self._sample_count,
                "frames": d.frames,
                "dropped_bytes": d.dropped_bytes,
                "bad_checksums": d.bad_checksums,
                "unknown_types": d.unknown_types,
                "overwritten": self._samples.overwritten,
                "baudrate": s.baudrate if s is not None else 0,
                "config_writes": self._writes,
                "firmware_version": self._version if self._version is not None else -1,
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
            {
                PortGone: DeviceState.UNPLUGGED,
                _Restart: None,
                _NoSensor: None,
                _ConfigFailed: DeviceState.DEVICE_ERROR,
            },
        )

    async def probe(self, samples: int = 3, timeout_s: float = 3.0) -> ImuProbe:
        """Find the sensor and read ``samples`` samples without writing to it (only register
        reads); at most ``timeout_s`` for the samples once found. Not while :meth:`run` is
        running. Raises ``ImuProbeError`` with a one-line reason."""
        loop = asyncio.get_running_loop()
        port: CallbackPort | None = None
        try:
            port, settings = await self._find(loop)
            self._streaming = True
            self._samples.drain()
            got: list[ImuSample] = []
            with contextlib.suppress(TimeoutError):
                async with asyncio.timeout(timeout_s):
                    while len(got) < samples:
                        got.append(await self._samples.get())
            self.settings = settings = self._with_version(settings)
            return ImuProbe(self.params.port, settings, tuple(got))
        except (PortGone, _NoSensor) as exc:
            raise ImuProbeError(f"IMU at {self.params.port}: {exc}") from exc
        finally:
            self._streaming = False
            await close_port(port, self.params.close_timeout_s)

    # -- a session ---------------------------------------------------------------------------

    async def _session(self, loop: asyncio.AbstractEventLoop) -> None:
        p = self.params
        self._health.set_state(DeviceState.STARTING, loop.time())
        port: CallbackPort | None = None
        self._streaming = False
        try:
            try:
                port, settings = await self._find(loop)
            except _NoSensor as exc:
                self._health.set_state(exc.state, loop.time(), str(exc))
                raise
            if p.configure and self._differs(settings):
                port, settings = await self._configure(loop, port, settings)
            self.settings = settings
            self._last_sample_s = loop.time()
            self._bytes_since_sample = 0
            self._restart_due = False
            self._wake = loop.create_future()
            self._streaming = True
            d = self._decoder
            self._reported_garbage = d.dropped_bytes + d.bad_checksums  # the search's own
            self._health.rate.reset()
            await self._watch(loop, port)
        finally:
            self._streaming = False
            await close_port(port, p.close_timeout_s)

    async def _open(self, baud: int) -> CallbackPort:
        p = self.params
        loop = asyncio.get_running_loop()
        return await open_callback_port(
            p.port, baud, p.open_timeout_s, lambda data: self._on_data(loop, data)
        )

    async def _find(self, loop: asyncio.AbstractEventLoop) -> tuple[CallbackPort, SensorSettings]:
        """Open the port at each candidate baud until the sensor answers (see the module
        docstring); returns the open port and what the sensor reported."""
        p = self.params
        # Where the sensor was found last (a stall or an unplug restarts the session): that
        # baud alone, QUICK_FINDS times, before the whole search again.
        known = self.settings.baudrate if self.settings is not None else None
        if known is not None and self._quick_finds < QUICK_FINDS:
            self._quick_finds += 1
            bauds = [known]
        else:
            self._quick_finds = 0
            bauds = [p.baudrate, *(b for b in p.probe_bauds if b != p.baudrate)]
        silent = True
        for baud in bauds:
            port = await self._open(baud)
            try:
                bytes_before = self._decoder_bytes()
                settings = await self._probe_at(loop, port, baud)
                silent &= self._decoder_bytes() == bytes_before
            except BaseException:
                await close_port(port, p.close_timeout_s)
                raise
            if settings is not None:
                self._quick_finds = 0
                return port, settings
            await close_port(port, p.close_timeout_s)
        tried = ", ".join(str(b) for b in bauds)
        if silent:
            raise _NoSensor(f"no data at any baud rate ({tried})", DeviceState.STALLED)
        raise _NoSensor(
            f"bytes but no valid WIT frame at any baud rate ({tried}): not a WIT sensor, "
            "or a damaged line?",
            DeviceState.DEVICE_ERROR,
        )

    def _decoder_bytes(self) -> int:
        d = self._decoder
        return d.dropped_bytes + wit.FRAME_LENGTH * (d.frames + d.unknown_types)

    async def _probe_at(
        self, loop: asyncio.AbstractEventLoop, port: CallbackPort, baud: int
    ) -> SensorSettings | None:
        """The sensor's settings if it answers at ``baud`` (registers unknown when it sends
        valid frames but no 0x5F answer), else None."""
        p = self.params
        self._frames_seen = 0
        self._version = None
        for attempt in range(p.probe_attempts + 1):
            if attempt == p.probe_attempts and self._frames_seen < p.probe_min_frames:
                return None
            # (one more read once frames arrive: a unit that just came back answers it)
            answer = await self._read_registers(loop, port, p.probe_timeout_s)
            if answer is not None:
                rsw, rrate, _baud_code, _ = answer.words
                return SensorSettings(baud, rrate, wit.Content(rsw & 0x7FF), self._version)
        return SensorSettings(baud, None, None, self._version)

    async def _read_registers(
        self, loop: asyncio.AbstractEventLoop, port: CallbackPort, timeout_s: float
    ) -> wit.RegisterValues | None:
        """Read RSW, RRATE, BAUD and the next register; None without an answer in time."""
        answer: asyncio.Future[wit.RegisterValues] = loop.create_future()
        self._answer = answer
        try:
            self._write(port, wit.encode_read(wit.REG_RSW))
            await asyncio.wait(
                (answer, port.lost), timeout=timeout_s, return_when=asyncio.FIRST_COMPLETED
            )
        finally:
            self._answer = None
        if port.lost.done():
            raise port.lost.result()
        return answer.result() if answer.done() else None

    def _differs(self, s: SensorSettings) -> bool:
        p = self.params
        return (
            s.baudrate != p.baudrate
            or s.content != p.content_flags
            or s.rate_code != wit.RATE_CODES[p.rate_hz]
        )

    def _write(self, port: CallbackPort, data: bytes) -> None:
        if self.raw_tap is not None:
            self.raw_tap("tx", data)
        _write_port(port, data)

    async def _command(self, port: CallbackPort, data: bytes) -> None:
        self._write(port, data)
        self._writes += 1
        await asyncio.sleep(self.params.command_gap_s)

    async def _configure(
        self, loop: asyncio.AbstractEventLoop, port: CallbackPort, s: SensorSettings
    ) -> tuple[CallbackPort, SensorSettings]:
        """Bring the sensor to the configured settings and save them; returns the port (at
        the new baud) and the settings read back."""
        p = self.params
        try:
            await self._command(port, wit.encode_unlock())
            if s.baudrate != p.baudrate:
                await self._command(port, wit.encode_set_baud(p.baudrate))
                await close_port(port, p.close_timeout_s)
                port = await self._open(p.baudrate)
                await self._command(port, wit.encode_unlock())
            want_content = p.content_flags
            if s.content != want_content:
                await self._command(port, wit.encode_set_content(want_content))
            if s.rate_code != wit.RATE_CODES[p.rate_hz]:
                await self._command(port, wit.encode_set_rate(p.rate_hz))
            await self._command(port, wit.encode_save())
            after = await self._probe_at(loop, port, p.baudrate)
        except BaseException:
            await close_port(port, p.close_timeout_s)
            raise
        if after is None:
            await close_port(port, p.close_timeout_s)
            raise _ConfigFailed(
                f"no answer at {p.baudrate} baud after setting it (sensor was at {s.baudrate})"
            )
        if after.rate_code is None:
            self._health.last_error = (
                "the sensor does not answer register reads: its settings are not verified"
            )
        elif self._differs(after):
            await close_port(port, p.close_timeout_s)
            raise _ConfigFailed(
                f"the sensor reports {self._describe(after)} after configuration, "
                f"not {self._describe_wanted()}"
            )
        return port, after

    def _describe(self, s: SensorSettings) -> str:
        content = "+".join(s.content_names) or "nothing"
        rate = f"{s.rate_hz:g} Hz" if s.rate_hz is not None else f"rate code {s.rate_code}"
        return f"{s.baudrate} baud, {rate}, content {content}"

    def _describe_wanted(self) -> str:
        p = self.params
        return f"{p.baudrate} baud, {p.rate_hz:g} Hz, content {'+'.join(p.content)}"

    def _with_version(self, s: SensorSettings) -> SensorSettings:
        if self._version is None or s.version == self._version:
            return s
        return SensorSettings(s.baudrate, s.rate_code, s.content, self._version)

    # -- bytes in ----------------------------------------------------------------------------

    def _on_data(self, loop: asyncio.AbstractEventLoop, data: bytes) -> None:
        """Bytes from the port, as they arrive (the port's callback: no task is woken)."""
        now = loop.time()
        if self.raw_tap is not None:
            self.raw_tap("rx", data)
        frames = self._decoder.feed(data)
        if not self._streaming:
            for frame in frames:
                self._handshake_frame(frame)
            return
        self._bytes_since_sample += len(data)
        got_sample = False
        for frame in frames:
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

    def _handshake_frame(self, frame: wit.ImuFrame) -> None:
        if isinstance(frame, wit.RegisterValues):
            if self._answer is not None and not self._answer.done():
                self._answer.set_result(frame)
            return
        self._frames_seen += 1
        if isinstance(frame, wit.Angles):
            self._version = frame.version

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
            self._version = frame.version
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
