"""The FPGA joint-controller driver over pyusb (protocol: docs/protocol-fpga.md, protocol/fpga.py).

Public API::

    FpgaParams(vendor_id=0x1209, product_id=0x0001, joint_count=16, kp_nm_per_rad=..., ...)
    FpgaDriver(params, *, backend=None, rng=None)
                                               backend: a pyusb IBackend (default:
                                               fpgausb.default_usb_backend()); rng: a random.Random
                                               for the sequence start (default: the OS's)
        .run()                                 long-running task: find, configure, exchange,
                                               reconnect with backoff; cancel to stop
        .send_targets(angles_rad, interpolation_s) -> JointReading | None
        .estop() / .clear_fault() -> JointReading | None
        .set_gains(kp, kd, torque_limit_nm) -> JointReading | None
        .ping() -> protocol.fpga.Info | None
        .latest: JointReading | None           the newest measured joint state
        .info: protocol.fpga.Info | None       what the FPGA reported at connect
        .health() -> DeviceHealth              counters: exchanges, lost_frames, crc_errors,
                                               link_rtt_us, link_jitter_us, ...
        .link_timing: LinkTiming               round-trip time and jitter of the link

The blocking pyusb calls (open, drain, one exchange, release) are ``onboard.drivers.fpgausb``'s
``FpgaUsb``, with ``default_usb_backend()`` (libusb-package's libusb, else the system's).

Threading: every USB call runs on ONE dedicated thread through
``loop.run_in_executor(self._executor, ...)`` (a single-thread ``ThreadPoolExecutor``), so a
simulated-time loop sees every exchange and freezes its clock while it runs. One exchange =
write one host frame, then read (pyusb timeouts) until the answer with the same sequence
arrives or ``max_reads_per_exchange`` reads came back empty.

Scheduling: commands wait in the driver, not in the executor. E-stop goes first, then the
other commands (clear fault, gains, ping) in order, then joint targets, of which only the
newest waits (a superseded ``send_targets`` returns ``None``). So an e-stop is sent as soon as
the exchange in flight ends, even when targets are queued, and the queued targets are dropped.

Connect sequence (docs/protocol-fpga.md §4): set configuration 1 only if it is not already
the active one (setting it again resets the device's endpoints, and on Linux fails while
another driver holds the interface); claim interface 0; drain the IN endpoint (reads with
``drain_timeout_ms`` until one times out: whatever a previous run left there) and start the
sequence at a random value, so a stale answer the drain missed matches a new request only
by a 1 in 65 536 chance (a JointState or Info with another sequence is counted in
``stale_replies`` and never taken as an answer); Ping -> Info, the frozen exchange every
protocol version answers (refuse a protocol version or joint count other than expected:
DEVICE_ERROR, retried with backoff);
SetGains -> JointState (the measured angles); then EStop if an e-stop was requested while
the device was away, else ClearFault when the only latched fault is WATCHDOG (our own
absence caused it) and finally JointTargets with the measured angles: the first command
after every (re)connect holds the current posture, so no joint jumps. Other latched faults
are left for the operator.

Link timing (``link_timing``, and the counters ``link_rtt_us``, ``link_rtt_max_us``,
``link_jitter_us``): the round-trip time of each answered exchange on the loop clock (write
to answer, smoothed with gain 1/16 as RFC 3550 smooths jitter, and its maximum), and the
interarrival jitter of the host -> FPGA path from the FPGA's clock in JointState (RFC 3550
§6.4.1: D = (device time difference) - (send time difference) of consecutive answered
exchanges, J += (|D| - J) / 16), which needs no synchronised clocks. Both start afresh at
each connect.

Failures (the retry loop is ``health.run_sessions``, shared with the LiDAR and IMU drivers):
USBError errno 19 (ENODEV) or a vanished device -> UNPLUGGED, ``find`` again with
backoff; ``max_missed_replies`` exchanges in a row without an answer -> STALLED, reconnect;
a halted endpoint (EPIPE) is cleared and the exchange counted as lost. Cancellation sends the
stop frame (hold posture by default, or EStop) before releasing the device, then re-raises.
Angles in radians, joint 1 (the neck) first; times in seconds on the loop clock.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import math
import random
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any, Literal

import usb.core
from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.aio import wait_for
from onboard.datatypes import JointReading
from onboard.drivers.fpgausb import (
    Exchange,
    FpgaUsb,
    Refused,
    Unplugged,
    is_enodev,
)
from onboard.drivers.health import (
    Backoff,
    DeviceHealth,
    DeviceState,
    HealthTracker,
    run_sessions,
)
from onboard.drivers.interfaces import RawTap
from onboard.scheduling import normal_scheduling
from protocol import fpga as link

_SMOOTHING = 1.0 / 16.0  # RFC 3550's jitter gain, also used for the round-trip time
_MAX_ANGLE_RAD = math.radians(327.0)  # the wire's int16 of 0.01 degrees
_MAX_GAIN = 1.0e6  # the wire's u32 of 0.001 units
# Health counters of the driver itself (the decoder's are added to them).
_COUNTERS = (
    "exchanges",
    "lost_frames",
    "stale_replies",
    "rejected_commands",
    "superseded_targets",
    "faults_reported",
    "usb_errors",
    "halts_cleared",
    "bad_joint_counts",
    "drained_bytes",
)


class FpgaParams(BaseModel):
    """Parameters of the FPGA driver. Gains are sent at every connect."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    vendor_id: int = Field(default=link.USB_VENDOR_ID, ge=0, le=0xFFFF)
    product_id: int = Field(default=link.USB_PRODUCT_ID, ge=0, le=0xFFFF)
    interface: int = Field(default=0, ge=0)
    joint_count: int = Field(default=16, ge=1, le=255)
    kp_nm_per_rad: float = Field(default=20.0, ge=0.0)
    kd_nms_per_rad: float = Field(default=0.5, ge=0.0)
    torque_limit_nm: float = Field(default=14.0, ge=0.0)
    write_timeout_ms: int = Field(default=20, ge=1)
    # An unanswered exchange waits max_reads_per_exchange x read_timeout_ms (libusb blocks
    # for each read's timeout): at most one control period (20 ms at 50 Hz) by default.
    read_timeout_ms: int = Field(default=10, ge=1)
    drain_timeout_ms: int = Field(default=5, ge=1)
    max_drain_reads: int = Field(default=64, ge=1)
    max_reads_per_exchange: int = Field(default=2, ge=1)
    exchange_timeout_s: float = Field(default=1.0, gt=0.0)
    max_missed_replies: int = Field(default=5, ge=1)
    idle_ping_s: float = Field(default=1.0, gt=0.0)
    stop_action: Literal["hold", "estop"] = "hold"
    backoff_initial_s: float = Field(default=0.1, gt=0.0)
    backoff_max_s: float = Field(default=5.0, gt=0.0)

    @model_validator(mode="after")
    def _check(self) -> FpgaParams:
        if self.backoff_max_s < self.backoff_initial_s:
            raise ValueError("backoff_max_s must be >= backoff_initial_s")
        return self


class _Stalled(Exception):
    pass


class _UsbFailure(Exception):
    """A USB error other than the device's absence (the message says which)."""


@dataclass(slots=True)
class LinkTiming:
    """Round-trip time (s, loop clock) and host -> FPGA jitter (s, RFC 3550) of the link;
    ``nan`` until measured (see the module docstring)."""

    rtt_s: float = math.nan
    rtt_max_s: float = math.nan
    jitter_s: float = math.nan
    samples: int = 0
    _last: tuple[float, int] | None = None  # (send time s, device time µs)

    def restart(self) -> None:
        """A new connection: the device clock may have restarted."""
        self.rtt_s = self.rtt_max_s = self.jitter_s = math.nan
        self.samples = 0
        self._last = None

    def add(self, sent_s: float, answered_s: float, device_time_us: int) -> None:
        """One exchange answered by a JointState."""
        rtt = answered_s - sent_s
        self.rtt_s = rtt if math.isnan(self.rtt_s) else self.rtt_s + _SMOOTHING * (rtt - self.rtt_s)
        self.rtt_max_s = rtt if math.isnan(self.rtt_max_s) else max(self.rtt_max_s, rtt)
        if self._last is not None:
            last_sent_s, last_device_us = self._last
            device_s = link.device_time_delta_us(device_time_us, last_device_us) * 1e-6
            d = abs(device_s - (sent_s - last_sent_s))
            self.jitter_s = (
                d if math.isnan(self.jitter_s) else self.jitter_s + _SMOOTHING * (d - self.jitter_s)
            )
        self._last = (sent_s, device_time_us)
        self.samples += 1


def _us(seconds: float) -> int:
    return -1 if math.isnan(seconds) else round(seconds * 1e6)


_Answer = JointReading | link.Info | None


@dataclass(slots=True)
class _Command:
    build: Callable[[int], link.Frame]
    future: asyncio.Future[_Answer] | None = None


def _reading(answer: _Answer) -> JointReading | None:
    return answer if isinstance(answer, JointReading) else None


class FpgaDriver:
    """Drives the joints through the FPGA; see the module docstring."""

    def __init__(
        self,
        params: FpgaParams | None = None,
        *,
        backend: Any | None = None,
        rng: random.Random | None = None,
    ) -> None:
        self.params = params if params is not None else FpgaParams()
        self._usb_half = FpgaUsb(self.params, backend)
        self._rng = rng if rng is not None else random.SystemRandom()
        self.link_timing = LinkTiming()
        self._health = HealthTracker("fpga")
        self._backoff = Backoff(self.params.backoff_initial_s, self.params.backoff_max_s)
        self._executor: ThreadPoolExecutor | None = None
        self._device: Any | None = None
        self._connected = False
        self.raw_tap: RawTap | None = None  # the frames' bytes both ways (the flight recorder)
        self._sequence = 0
        self._urgent: collections.deque[_Command] = collections.deque()
        self._targets: _Command | None = None
        self._wakeup = asyncio.Event()
        self._estop_wanted = False
        self._gains = (
            self.params.kp_nm_per_rad,
            self.params.kd_nms_per_rad,
            self.params.torque_limit_nm,
        )
        self.latest: JointReading | None = None
        self.info: link.Info | None = None
        self._counts = collections.Counter[str](dict.fromkeys(_COUNTERS, 0))
        self._missed_in_row = 0

    # -- public API ------------------------------------------------------------------------

    @property
    def connected(self) -> bool:
        return self._connected

    def health(self) -> DeviceHealth:
        d = self._usb_half.decoder
        counters = dict(self._counts)
        counters.update(
            crc_errors=d.crc_errors,
            dropped_bytes=d.dropped_bytes,
            unknown_versions=d.unknown_versions,
            unknown_types=d.unknown_types,
            bad_payloads=d.bad_payloads,
            link_rtt_us=_us(self.link_timing.rtt_s),
            link_rtt_max_us=_us(self.link_timing.rtt_max_s),
            link_jitter_us=_us(self.link_timing.jitter_s),
        )
        return self._health.snapshot(counters)

    async def send_targets(
        self, angles_rad: Sequence[float], interpolation_s: float
    ) -> JointReading | None:
        """Command joint angles (rad) reached over ``interpolation_s`` seconds.

        Returns the measured state the FPGA answered with, or ``None`` when the device is
        away or this command was superseded by a newer one before it was sent. Raises
        ``ValueError`` for a wrong joint count or a non-finite value.
        """
        angles = tuple(float(a) for a in angles_rad)
        if len(angles) != self.params.joint_count:
            raise ValueError(f"{len(angles)} angles given, the robot has {self.params.joint_count}")
        if not all(math.isfinite(a) and abs(a) <= _MAX_ANGLE_RAD for a in angles):
            raise ValueError("joint angles must be finite and within ±327 degrees")
        if not (math.isfinite(interpolation_s) and 0.0 <= interpolation_s <= 65.0):
            raise ValueError(f"interpolation_s = {interpolation_s} must lie in [0, 65] s")
        if not self._connected:
            return None
        cmd = self._command(lambda seq: link.JointTargets(seq, angles, interpolation_s))
        if self._targets is not None:
            self._resolve(self._targets, None)
            self._counts["superseded_targets"] += 1
        self._targets = cmd
        self._wakeup.set()
        return _reading(await self._await(cmd))

    async def estop(self) -> JointReading | None:
        """Latch the e-stop now (ahead of queued targets, which are dropped).

        If the device is away, the e-stop is sent first thing when it comes back.
        """
        self._estop_wanted = True
        if self._targets is not None:
            self._resolve(self._targets, None)
            self._targets = None
        if not self._connected:
            return None
        cmd = self._command(link.EStop)
        self._urgent.appendleft(cmd)
        self._wakeup.set()
        return _reading(await self._await(cmd))

    async def clear_fault(self) -> JointReading | None:
        """Clear the e-stop and the latched faults whose cause is gone."""
        self._estop_wanted = False
        return _reading(await self._queue_urgent(link.ClearFault))

    async def set_gains(self, kp: float, kd: float, torque_limit_nm: float) -> JointReading | None:
        """Set every joint's PD gains (N·m/rad, N·m·s/rad) and torque limit (N·m)."""
        for name, value in (("kp", kp), ("kd", kd), ("torque_limit_nm", torque_limit_nm)):
            if not (math.isfinite(value) and 0.0 <= value <= _MAX_GAIN):
                raise ValueError(f"{name} = {value} must be finite and in [0, {_MAX_GAIN:g}]")
        self._gains = (kp, kd, torque_limit_nm)
        answer = await self._queue_urgent(lambda seq: link.SetGains(seq, kp, kd, torque_limit_nm))
        return _reading(answer)

    async def ping(self) -> link.Info | None:
        """Ask the FPGA for its Info (firmware version, joint count)."""
        reply = await self._queue_urgent(link.Ping)
        return reply if isinstance(reply, link.Info) else None

    # -- the long-running task -------------------------------------------------------------

    async def run(self) -> None:
        """Connect, serve commands, reconnect on failure; runs until cancelled."""
        loop = asyncio.get_running_loop()
        # normal_scheduling: the thread must not inherit the loop's real-time priority.
        self._executor = ThreadPoolExecutor(
            max_workers=1, thread_name_prefix="fpga-usb", initializer=normal_scheduling
        )
        try:
            await run_sessions(
                self._health,
                self._backoff,
                lambda: self._session(loop),
                {
                    Unplugged: DeviceState.UNPLUGGED,
                    _Stalled: DeviceState.STALLED,
                    Refused: DeviceState.DEVICE_ERROR,
                    _UsbFailure: DeviceState.DEVICE_ERROR,
                },
            )
        finally:
            self._fail_pending()
            self._executor.shutdown(wait=False)

    async def _session(self, loop: asyncio.AbstractEventLoop) -> None:
        self._health.set_state(DeviceState.STARTING, loop.time())
        try:
            await self._connected_session(loop)
        except usb.core.USBError as exc:
            if is_enodev(exc):  # gone while draining or releasing
                raise Unplugged(f"USB device gone: {exc}") from exc
            raise _UsbFailure(f"USB error: {exc}") from exc

    async def _connected_session(self, loop: asyncio.AbstractEventLoop) -> None:
        usb_half = self._usb_half
        self._device = await self._usb(loop, usb_half.open)
        try:
            device = self._device
            self._counts["drained_bytes"] += await self._usb(loop, lambda: usb_half.drain(device))
            self._usb_half.decoder.discard()
            self._sequence = self._rng.randrange(0x10000)
            self.link_timing.restart()
            await self._handshake(loop)
            self._connected = True
            self._health.set_state(DeviceState.RUNNING, loop.time())
            self._backoff.reset()
            await self._serve(loop)
        except asyncio.CancelledError:
            await self._stop_safely(loop)
            raise
        finally:
            self._connected = False
            self._fail_pending()
            device, self._device = self._device, None
            with contextlib.suppress(Exception):
                await wait_for(
                    loop.run_in_executor(self._executor, usb_half.release, device),
                    self.params.exchange_timeout_s,
                )

    async def _handshake(self, loop: asyncio.AbstractEventLoop) -> None:
        p = self.params
        info = await self._exchange(loop, link.Ping)
        if not isinstance(info, link.Info):
            raise _Stalled("no Info answer to Ping")
        self.info = info
        if info.protocol_version != link.PROTOCOL_VERSION:
            raise Refused(
                f"FPGA firmware {info.firmware_major}.{info.firmware_minor} speaks protocol "
                f"version {info.protocol_version}, this driver version {link.PROTOCOL_VERSION}"
            )
        if info.joint_count != p.joint_count:
            raise Refused(
                f"FPGA reports {info.joint_count} joints, the robot has {p.joint_count}: "
                "refusing to drive it"
            )
        kp, kd, limit = self._gains
        state = await self._exchange(loop, lambda seq: link.SetGains(seq, kp, kd, limit))
        if not isinstance(state, link.JointState):
            raise _Stalled("no JointState answer to SetGains")
        if self._estop_wanted:
            await self._exchange(loop, link.EStop)
            return
        if state.faults == link.FaultFlags.WATCHDOG:
            state = await self._exchange(loop, link.ClearFault)
            if not isinstance(state, link.JointState):
                raise _Stalled("no JointState answer to ClearFault")
        if state.faults or state.status & link.StatusFlags.ESTOP:
            self._health.last_error = (
                f"FPGA has latched faults {state.faults!r} / status {state.status!r}: "
                "holding until clear_fault()"
            )
            return
        hold = state.angles_rad
        await self._exchange(loop, lambda seq: link.JointTargets(seq, hold, 0.0))

    async def _serve(self, loop: asyncio.AbstractEventLoop) -> None:
        while True:
            cmd = self._take()
            if cmd is None:
                self._wakeup.clear()
                try:
                    async with asyncio.timeout(self.params.idle_ping_s):
                        await self._wakeup.wait()
                    continue
                except TimeoutError:
                    cmd = _Command(link.Ping)  # idle: make sure the device is still there
            try:
                reply = await self._exchange(loop, cmd.build)
            except BaseException:
                # the device vanished (or we are cancelled) mid-exchange: the caller must
                # hear "no answer" now, not after its own timeout
                self._resolve(cmd, None)
                raise
            if isinstance(reply, link.JointState):
                self._resolve(cmd, self.latest)
            else:
                self._resolve(cmd, reply if isinstance(reply, link.Info) else None)

    async def _stop_safely(self, loop: asyncio.AbstractEventLoop) -> None:
        """On cancellation: leave the joints holding (or e-stopped). Never raises."""
        if self._device is None:
            return
        build: Callable[[int], link.Frame]
        if self.params.stop_action == "estop" or self.latest is None:
            build = link.EStop
        else:
            hold = self.latest.angles_rad
            build = lambda seq: link.JointTargets(seq, hold, 0.0)  # noqa: E731
        with contextlib.suppress(Exception):
            await self._exchange(loop, build)

    # -- exchanges -------------------------------------------------------------------------

    async def _exchange(
        self, loop: asyncio.AbstractEventLoop, build: Callable[[int], link.Frame]
    ) -> link.Frame | None:
        """Send one host frame and return its answer (``None`` if none came)."""
        self._sequence = (self._sequence + 1) & 0xFFFF
        frame = build(self._sequence)
        data = link.encode(frame)
        expect_info = isinstance(frame, link.Ping)
        if self.raw_tap is not None:
            self.raw_tap("tx", data)
        sent_s = loop.time()
        try:
            result = await wait_for(
                loop.run_in_executor(
                    self._executor, self._exchange_on_usb_thread, data, frame.sequence, expect_info
                ),
                self.params.exchange_timeout_s,
            )
        except TimeoutError:
            result = Exchange()
        except usb.core.USBError as exc:
            if is_enodev(exc):
                raise Unplugged(f"USB device gone: {exc}") from exc
            self._counts["usb_errors"] += 1
            self._health.last_error = f"USB error: {exc}"
            result = Exchange()
        self._counts["exchanges"] += 1
        now = loop.time()
        if self.raw_tap is not None:
            for chunk in result.received:
                self.raw_tap("rx", chunk)
        for other in result.others:
            self._note_other(other, now)
        if result.halted:
            self._counts["halts_cleared"] += 1
        reply = result.reply
        if reply is None:
            self._counts["lost_frames"] += 1
            self._missed_in_row += 1
            if self._missed_in_row >= self.params.max_missed_replies:
                raise _Stalled(f"{self._missed_in_row} exchanges in a row without an answer")
            return None
        self._missed_in_row = 0
        if isinstance(reply, link.JointState):
            self.link_timing.add(sent_s, now, reply.device_time_us)
            self._take_state(reply, now)
        return reply

    def _take_state(self, state: link.JointState, now_s: float) -> None:
        if len(state.angles_rad) != self.params.joint_count:
            self._counts["bad_joint_counts"] += 1
            return
        if state.status & link.StatusFlags.COMMAND_REJECTED:
            self._counts["rejected_commands"] += 1
        self.latest = JointReading(
            stamp_s=now_s,
            angles_rad=state.angles_rad,
            status=int(state.status),
            faults=int(state.faults),
            battery_v=state.battery_v,
        )
        self._health.data(now_s)

    def _note_other(self, frame: link.Frame, now_s: float) -> None:
        if isinstance(frame, link.Fault):
            self._counts["faults_reported"] += 1
            self._health.last_error = (
                f"FPGA fault {frame.code!r} (detail {frame.detail}) at t={now_s:.3f} s"
            )
        elif isinstance(frame, link.JointState | link.Info):
            self._counts["stale_replies"] += 1  # the answer to an exchange that timed out

    def _exchange_on_usb_thread(self, data: bytes, sequence: int, expect_info: bool) -> Exchange:
        """One exchange with the device of now (none: nothing sent), on the USB thread."""
        return self._usb_half.exchange(self._device, data, sequence, expect_info)

    def _usb(self, loop: asyncio.AbstractEventLoop, func: Callable[[], Any]) -> Any:
        return wait_for(loop.run_in_executor(self._executor, func), self.params.exchange_timeout_s)

    # -- command queue ---------------------------------------------------------------------

    def _command(self, build: Callable[[int], link.Frame]) -> _Command:
        return _Command(build, asyncio.get_running_loop().create_future())

    async def _queue_urgent(self, build: Callable[[int], link.Frame]) -> _Answer:
        if not self._connected:
            return None
        cmd = self._command(build)
        self._urgent.append(cmd)
        self._wakeup.set()
        return await self._await(cmd)

    async def _await(self, cmd: _Command) -> _Answer:
        assert cmd.future is not None
        # The serving task always resolves the future; the bound is a second line of defence.
        bound_s = self.params.exchange_timeout_s * (2 + len(self._urgent))
        try:
            return await wait_for(asyncio.shield(cmd.future), bound_s)
        except TimeoutError:
            return None

    def _take(self) -> _Command | None:
        if self._urgent:
            return self._urgent.popleft()
        cmd, self._targets = self._targets, None
        return cmd

    @staticmethod
    def _resolve(cmd: _Command, value: _Answer) -> None:
        if cmd.future is not None and not cmd.future.done():
            cmd.future.set_result(value)

    def _fail_pending(self) -> None:
        while self._urgent:
            self._resolve(self._urgent.popleft(), None)
        if self._targets is not None:
            self._resolve(self._targets, None)
            self._targets = None
