"""An emulated RPLIDAR on a pty: an A3M1, or an older A-series unit (DESIGN §8).

The unit is ``LidarEmuParams.profile`` (``PROFILES``): ``"A3"`` (firmware 1.29, 256000
baud, the mode table it reports: Standard, Express, Boost, Sensitivity (typical), Stability)
or ``"A1"`` (firmware 1.20, 115200 baud, Standard and legacy Express only). The pty is paced
at the profile's baud (``paced``; simbackend/devices/serialpty.py): a host at another rate
reads framing garbage. The host talks ``protocol.rplidar`` as Slamtec's SDK does: GET_INFO,
GET_HEALTH, GET_SAMPLERATE, SCAN, FORCE_SCAN, EXPRESS_SCAN (a mode id; 0 is legacy express),
STOP, RESET and, on the A3, GET_LIDAR_CONF, GET_ACC_BOARD_FLAG and SET_MOTOR_PWM are
answered as the device does; the A1 ignores those three (its motor runs on the adapter's DTR
line, which a pty cannot carry: it always runs). Unknown commands and modes are ignored
(``unsupported_requests``); GET_* requests during a scan are ignored, as the device does not
answer them while streaming; STOP ends a scan. ``requests`` lists what the device received.

Measurement model (defaults: A3 datasheet, DESIGN §8):

* the device samples at its scan mode's rate (``1 / µs per sample``: 15,873/s in the A3's
  Sensitivity mode, 4,000/s in Standard; the typical mode's while idle), beam ``k`` at
  ``t0 + k / rate``, while the motor runs (PWM > 0); a scan in a mode of another rate goes on
  from the current rotor angle at the new spacing; the rotor turns at ``rotation_hz`` and its
  speed varies from revolution to revolution by ``rotation_jitter_fraction`` (Gaussian, 1
  sigma, clipped at 3 sigma), so a revolution holds about ``N = rate / rotation_hz`` beams
  (1587 ± 8 at the default 0.5 % in Sensitivity) at angles ``a0 + i · 360°/N · speed``,
  **clockwise** from the device's forward mark (the head's x axis), ``a0`` the overshoot past
  0° of the previous revolution;
* the stream is the mode's: standard nodes (0x81), or capsules (express 0x82, ultra 0x84;
  protocol.rplidar_capsules) whose start angles are the rotor's at their first sample; a
  capsule is sent once the sample after it is measured. In ultra capsules the host subtracts
  the SDK's distance-dependent angle compensation from the interpolated rotor angle, so a
  sample is cast where the host will place it: at the rotor angle less the compensation of
  the range last seen there;
* each physics step, the beams measured since the last one are cast from the LiDAR's pose
  *at that step* (at counter-clockwise angles ``-a``), so head motion distorts a revolution
  as on the robot (the ranges are a :class:`simbackend.lidarcast.LidarCaster`'s): a caster
  that casts later has each step's pose kept (``caster.pose``) and the beams of a whole
  chunk worked out and cast in one go before it is written (``caster.cast_poses``: the
  analytic caster, the same ranges); another casts each step's beams at once
  (``caster.cast``: Bullet's); the
  range noise of held beams is drawn in one go too, before the device's generator draws
  anything else (a revolution's speed, the dropouts, a byte fault), so every beam gets the
  number it would get drawn at its step;
* their nodes reach the host in chunks, as through a USB-serial adapter: the held nodes are
  written the step before a revolution's start node and again at the step that measures it
  (so the host reads a revolution complete at the same instant, and in the same loop
  iteration, as with per-step writes: a revolution ends when the next start node is read),
  at the latest ``max_write_hold_s`` after the oldest held beam, before any answer to a
  request, and at every step while a byte fault is active (faults see bytes at their
  production time) or no host holds the port open (the bytes are lost, as unheld ones
  would be); ``max_write_hold_s = 0`` writes every step. Chunking saves pty writes (each
  costs a kernel flush and a host read) and casts, not accuracy: the bytes are the same. On a
  paced line a chunk enters the device's TX FIFO at the time its bytes were produced (as late
  as lets its last byte out when it was complete), so the host reads them when the line
  would have carried them; one pty write a step keeps what the host reads deterministic;
* a true range below ``blind_zone_m``, beyond ``range_max_m`` or without a hit gives no return
  (distance 0, quality 0); others get Gaussian noise of ``range_noise_std_m`` and a quality
  falling from ``quality_max`` (at the blind zone) to ``quality_min`` (at ``range_max_m``);
  ``dropout_probability`` loses returns at random. Beyond the mode's max distance, or what
  the format carries (16.38 m in a standard node or express capsule), a return reaches the
  host as "no return";
* SCAN starts at the current rotor angle: the first revolution is partial, and the start
  flag is set on the node at 0°;
* the motor starts at ``motor_pwm_default`` on power-up; SET_MOTOR_PWM 0 stops it (no scan
  data until it runs again); RESET stops the scan, ignores requests for ``reset_time_s`` and
  then prints the device's text banner (the host must discard it); a health ERROR
  (``set_health``) stops a scan and refuses new ones, as the device's protection stop does.

Unplug (``faults.unplug()``) removes the port and powers the device off; replug boots it.
"""

from __future__ import annotations

import math
import os
import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from protocol import rplidar
from protocol import rplidar_capsules as caps
from simbackend.devices.faults import FaultInjector
from simbackend.devices.serialpty import SerialPty
from simbackend.lidarcast import LidarCaster, LidarPose

__all__ = ["PROFILES", "LidarEmuParams", "LidarEmulator", "LidarProfile"]

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class LidarProfile:
    """What a unit reports and supports (see PROFILES)."""

    description: str
    model: int
    firmware_major: int
    firmware_minor: int
    hardware: int
    baud: int
    modes: tuple[rplidar.ScanMode, ...]
    typical_mode: int
    #: GET_SAMPLERATE answer: standard and legacy express µs per sample.
    samplerate_us: tuple[int, int]
    #: GET_LIDAR_CONF answered (firmware 1.24 and later).
    lidar_conf: bool
    #: The adapter drives the motor by SET_MOTOR_PWM (GET_ACC_BOARD_FLAG bit 0); otherwise
    #: by DTR, which a pty cannot carry: the motor then always runs.
    motor_pwm: bool
    #: DESIRED_ROT_FREQ: rpm and the reference PWM.
    desired_rpm: int
    pwm_ref: int


def _mode(mode_id: int, name: str, us: float, max_m: float, answer: int) -> rplidar.ScanMode:
    return rplidar.ScanMode(mode_id, name, us, max_m, answer)


#: The units the emulator can be. ``A3``: an RPLIDAR A3M1, firmware 1.29, with the mode table
#: it reports (ids, names, µs per sample, max distance, answer type; typical Sensitivity) and
#: a USB adapter that controls the motor by PWM. ``A1``: an older A-series unit (A1M8,
#: firmware 1.20): standard and legacy express scan only, no GET_LIDAR_CONF, no
#: GET_ACC_BOARD_FLAG, its motor on the adapter's DTR line.
PROFILES: dict[str, LidarProfile] = {
    "A3": LidarProfile(
        description="RPLIDAR A3M1",
        model=0x31,
        firmware_major=1,
        firmware_minor=29,
        hardware=6,
        baud=256000,
        modes=(
            _mode(0, "Standard", 250.0, 25.0, rplidar.DataType.SCAN),
            _mode(1, "Express", 126.0, 25.0, rplidar.DataType.EXPRESS_CAPSULE),
            _mode(2, "Boost", 63.0, 25.0, rplidar.DataType.ULTRA_CAPSULE),
            _mode(3, "Sensitivity", 63.0, 25.0, rplidar.DataType.ULTRA_CAPSULE),
            _mode(4, "Stability", 100.0, 25.0, rplidar.DataType.ULTRA_CAPSULE),
        ),
        typical_mode=3,
        samplerate_us=(250, 126),
        lidar_conf=True,
        motor_pwm=True,
        desired_rpm=600,
        pwm_ref=660,
    ),
    "A1": LidarProfile(
        description="RPLIDAR A1M8 (firmware 1.20)",
        model=0x18,
        firmware_major=1,
        firmware_minor=20,
        hardware=0,
        baud=115200,
        modes=(
            _mode(0, "Standard", 500.0, 12.0, rplidar.DataType.SCAN),
            _mode(1, "Express", 250.0, 12.0, rplidar.DataType.EXPRESS_CAPSULE),
        ),
        typical_mode=1,
        samplerate_us=(500, 250),
        lidar_conf=False,
        motor_pwm=False,
        desired_rpm=0,
        pwm_ref=0,
    ),
}


class LidarEmuParams(BaseModel):
    """Parameters of the emulated LiDAR (units in the names; angles of the device clockwise).

    ``profile`` is the unit (PROFILES); ``model``, ``firmware_*`` and ``hardware`` override
    what it reports (None: the profile's). ``paced``: the pty carries bytes at the
    profile's baud rate (8N1), as the real link does.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    profile: Literal["A3", "A1"] = "A3"
    paced: bool = True
    rotation_hz: float = Field(default=10.0, ge=5.0, le=15.0)
    blind_zone_m: float = Field(default=0.2, ge=0.0, le=5.0)
    range_max_m: float = Field(default=25.0, gt=0.0, le=100.0)
    range_noise_std_m: float = Field(default=0.01, ge=0.0, le=1.0)
    dropout_probability: float = Field(default=0.0, ge=0.0, le=1.0)
    rotation_jitter_fraction: float = Field(default=0.005, ge=0.0, le=0.05)
    quality_max: int = Field(default=47, ge=1, le=63)
    quality_min: int = Field(default=10, ge=1, le=63)
    motor_pwm_default: int = Field(default=660, ge=0, le=1023)
    reset_time_s: float = Field(default=0.2, ge=0.0, le=5.0)
    max_write_hold_s: float = Field(default=0.1, ge=0.0, le=0.5)
    model: int | None = Field(default=None, ge=0, le=255)
    firmware_major: int | None = Field(default=None, ge=0, le=255)
    firmware_minor: int | None = Field(default=None, ge=0, le=255)
    hardware: int | None = Field(default=None, ge=0, le=255)
    serial_number: bytes = Field(default=b"SNAKE-SIM-LIDAR\x00", min_length=16, max_length=16)


def _info(params: LidarEmuParams) -> rplidar.DeviceInfo:
    prof = PROFILES[params.profile]

    def pick(value: int | None, default: int) -> int:
        return default if value is None else value

    return rplidar.DeviceInfo(
        pick(params.model, prof.model),
        pick(params.firmware_major, prof.firmware_major),
        pick(params.firmware_minor, prof.firmware_minor),
        pick(params.hardware, prof.hardware),
        params.serial_number,
    )


def _banner(info: rplidar.DeviceInfo) -> bytes:
    return (
        f"RP LIDAR System.\r\nFirmware Ver {info.firmware_major}.{info.firmware_minor:02d}"
        f" - rc, HW Ver {info.hardware}\r\nModel: {info.model:02X}\r\n"
    ).encode("ascii")


class LidarEmulator:
    """The emulated LiDAR; the rig calls :meth:`on_step` after every physics step.

    ``caster`` gives the true ranges (:mod:`simbackend.lidarcast`: the world's pose, the scene).

        ``rng`` draws the range noise, dropouts and byte faults; ``link_dir`` is where the port's
        symlink lives (``name`` its file name); see :class:`simbackend.devices.serialpty.SerialPty`.
    """

    def __init__(
        self,
        caster: LidarCaster,
        params: LidarEmuParams | None = None,
        *,
        rng: np.random.Generator,
        link_dir: str | os.PathLike[str] | None = None,
        name: str = "lidar",
    ) -> None:
        self.params = params if params is not None else LidarEmuParams()
        self._caster = caster
        self._rng = rng
        self.profile = PROFILES[self.params.profile]
        self.info = _info(self.params)
        self._pty = SerialPty(name, link_dir, baud=self.profile.baud if self.params.paced else None)
        self.faults = FaultInjector(rng, self._unplug, self._replug)
        n = _MEMORY_BINS
        typical = self.profile.modes[self.profile.typical_mode]
        self._idle_mode = typical
        self._mode = typical
        self._beam_rate_hz = typical.sample_rate_hz
        self.unsupported_requests = 0
        #: What the device received (the newest 4096), for tests and tools.
        self.requests: deque[rplidar.Request] = deque(maxlen=4096)
        self.revolutions_started = 0
        self.beams_sent = 0
        self._now_s = 0.0
        self._prev_step_s = 0.0
        self._step_s = 0.0  # the last interval between on_step calls, s
        self._range_memory_m = np.full(n, np.inf)  # last true range per angle bin, m
        self._offset_memory_m = np.full(n, np.inf)  # the same, for the ultra compensation
        self._power_up(0.0)

    # -- public state ------------------------------------------------------------------------

    @property
    def port(self) -> str:
        """The serial port path the host opens."""
        return self._pty.port

    @property
    def writes(self) -> int:
        """Chunks written to the pty so far."""
        return self._pty.writes

    @property
    def lost_bytes(self) -> int:
        """Bytes written while no host had the port open, or that overran its buffer."""
        return self._pty.lost_bytes

    @property
    def overflow_bytes(self) -> int:
        """Bytes the paced line could not take in time (the device's TX buffer overran)."""
        return self._pty.overflow_bytes

    @property
    def mode(self) -> rplidar.ScanMode:
        """The scan mode of the current (or last) scan."""
        return self._mode

    @property
    def scanning(self) -> bool:
        return self._scanning

    @property
    def motor_pwm(self) -> int:
        return self._motor_pwm

    def set_health(self, status: rplidar.HealthStatus, error_code: int = 0) -> None:
        """What GET_HEALTH reports from now on; ERROR stops the scan and refuses SCAN."""
        self._health = rplidar.DeviceHealth(int(status), int(error_code) & 0xFFFF)
        if status == rplidar.HealthStatus.ERROR:
            self._scanning = False

    # -- power and plug ----------------------------------------------------------------------

    def _power_up(self, now_s: float) -> None:
        self._decoder = rplidar.RequestDecoder()
        # Steps of the scan whose beams are still to work out (see _measure): first beam,
        # end beam, the LiDAR's pose then (None where the caster casts at once).
        self._held: list[tuple[int, int, LidarPose | None]] = []
        # Beams measured but not yet written, in order: runs of a revolution's beams (its cw
        # angles, the slice of them, first is a start node), and per step either its pose and
        # beam count (cast when sent) or its ranges (cast at its step).
        self._runs: list[tuple[FloatArray, int, int, bool]] = []
        self._poses: list[LidarPose] = []
        self._counts: list[int] = []
        self._cast: list[FloatArray] = []
        # Their range noise (m) in measurement order, drawn in batches (see _draw_noise), the
        # count of held beams whose noise is still to draw, and with dropouts on, which
        # returns survive them.
        self._noise: list[FloatArray] = []
        self._undrawn = 0
        self._kept: list[npt.NDArray[np.bool_]] = []
        self._pending_has_start = False
        self._pending_since_s = now_s
        self._scanning = False
        # Capsule streams: the answer type of the scan (None: standard nodes), samples
        # measured but not yet in a sent capsule (cw angles, ranges m), and whether the next
        # capsule is the first of the scan (its sync bit set).
        self._capsule_fmt: int | None = None
        self._carry: tuple[FloatArray, FloatArray, FloatArray] = (
            np.empty(0),
            np.empty(0),
            np.empty(0),
        )
        self._capsule_first = False
        self._flush_until_s = -math.inf
        # Beams held per measuring step, and that step's time: a chunk goes onto a paced
        # line as the device produced it (each step's bytes at that step's time).
        self._marks: list[tuple[int, float]] = []
        self._busy_until_s = -math.inf
        self._banner_due = False
        self._health = rplidar.DeviceHealth(int(rplidar.HealthStatus.GOOD), 0)
        self._motor_pwm = 0
        self._mode = self._idle_mode
        if self._beam_rate_hz != self._idle_mode.sample_rate_hz:
            self._beam_rate_hz = self._idle_mode.sample_rate_hz
        # A DTR-driven motor runs whenever the adapter is powered (a pty carries no DTR).
        pwm = self.params.motor_pwm_default if self.profile.motor_pwm else 1023
        self._set_motor(pwm, now_s)

    def _set_motor(self, pwm: int, now_s: float) -> None:
        was_on = self._motor_pwm > 0
        self._motor_pwm = max(0, min(1023, pwm))
        if self._motor_pwm > 0 and not was_on:
            # The rotor (re)starts at the 0° mark; beam k is measured at origin + k / rate.
            self._origin_s = now_s
            self._next_beam = 0
            self._rev_first_beam = 0
            self._set_revolution(0.0, self._draw_step())

    def _unplug(self) -> None:
        self._pty.unplug()
        self._scanning = False
        self._catch_up()  # the rotor's draws, in order
        self._draw_noise()  # drawn at the beams' steps, lost with them
        self._runs = []  # the adapter's buffer dies with the power
        self._marks = []
        self._poses, self._counts, self._cast = [], [], []
        self._noise = []
        self._kept = []
        self._pending_has_start = False
        self._carry = (np.empty(0), np.empty(0), np.empty(0))

    def _replug(self) -> None:
        self._pty.replug()
        self._power_up(self._now_s)

    # -- the step ----------------------------------------------------------------------------

    def on_step(self, now_s: float) -> None:
        """Serve requests and measure the beams up to ``now_s`` (simulated s); write the nodes
        when a chunk is due (see the module docstring)."""
        if now_s > self._now_s:
            self._step_s = now_s - self._now_s
        self._now_s = now_s
        if not self.faults.plugged:
            return
        pieces = self._serve(now_s)
        if self._motor_pwm > 0:
            self._measure(now_s)
        self._hold_flush_window(now_s)
        if self._chunk_due(now_s):
            pieces += self._take_pending()
        if pieces or self.faults.active:
            data = b"".join(piece for _, piece in pieces)
            self._pty.write(self.faults.process(data, now_s), self._line_start(pieces, now_s))
        if self._pty.tx_pending:
            self._pty.pump(now_s)
        self._prev_step_s = now_s

    def _serve(self, now_s: float) -> list[tuple[float, bytes]]:
        """Answer the requests that arrived, after the nodes measured before them (they were
        on the wire before the device answered); the banner once a reset is over."""
        data = self._pty.read(now_s)
        requests = self._decoder.feed(data) if data else []
        pieces = self._take_pending() if requests else []
        out = bytearray()
        for request in requests:
            self._handle(request, now_s, out)
        if self._banner_due and now_s >= self._busy_until_s:
            self._banner_due = False
            out += _banner(self.info)
        if out:
            pieces.append((now_s, bytes(out)))
        return pieces

    def _hold_flush_window(self, now_s: float) -> None:
        """In a capsule stream, the host sees a revolution end once the capsule holding the
        start and the one after it (needed to decode it) are out: write every step until
        then. (The start was measured within the last step; a capsule boundary comes at most
        one capsule after it, the next capsule's end one more after that.)"""
        fmt = self._capsule_fmt
        if fmt is not None and self._pending_has_start:
            samples = 2 * caps.SAMPLES_PER_CAPSULE[fmt] + 2
            self._flush_until_s = now_s + samples / self._beam_rate_hz + self._step_s

    def _chunk_due(self, now_s: float) -> bool:
        """Whether the held beams go out now (the module docstring says when)."""
        if not (self._runs or self._held):
            return False
        return (
            self._pending_has_start
            or now_s <= self._flush_until_s
            or now_s >= self._pending_since_s + self.params.max_write_hold_s - 1e-9
            or self.faults.active
            or self._start_next_step(now_s)
            or not self._pty.host_open()  # lost now, as unheld bytes would be
        )

    def _line_start(self, pieces: list[tuple[float, bytes]], now_s: float) -> float:
        """When a chunk's bytes enter a paced line: as late as lets its last byte out by the
        time it was complete, no earlier than its first byte was, and no later than the last
        step (so the step's one pty write carries the chunk: several writes a step would let
        the host see part of them, as the kernel flushes each on its own)."""
        baud = self._pty.device_baud
        if baud is None or not pieces:
            return now_s
        size = sum(len(piece) for _, piece in pieces)
        start = max(pieces[0][0], pieces[-1][0] - size * 10.0 / baud)
        return min(start, self._prev_step_s)

    def _handle(self, request: rplidar.Request, now_s: float, out: bytearray) -> None:
        """One request: the commands that control the device (:data:`_CONTROL`) at any time,
        the queries only while it does not stream; an unknown one counts as unsupported."""
        if now_s < self._busy_until_s:
            return  # still rebooting after RESET
        self.requests.append(request)
        control = _CONTROL.get(request.command)
        if control is not None:
            control(self, request, now_s, out)
        elif not self._scanning:  # the device does not answer queries while it streams
            answer = self._answer(request)
            if answer is None:
                self.unsupported_requests += 1
            else:
                out += answer

    def _answer(self, request: rplidar.Request) -> bytes | None:
        """The answer to a query (empty where the device stays silent), None for a command
        this unit does not know."""
        cmd, prof = request.command, self.profile
        if cmd == rplidar.Command.GET_INFO:
            return rplidar.encode_response(self.info)
        if cmd == rplidar.Command.GET_HEALTH:
            return rplidar.encode_response(self._health)
        if cmd == rplidar.Command.GET_SAMPLERATE:
            return rplidar.encode_response(rplidar.SampleRate(*prof.samplerate_us))
        if cmd == rplidar.Command.GET_LIDAR_CONF and prof.lidar_conf:
            conf = self._lidar_conf(request.payload)
            return b"" if conf is None else rplidar.encode_response(conf)
        if cmd == rplidar.Command.GET_ACC_BOARD_FLAG and prof.motor_pwm:
            flags = rplidar.ACC_BOARD_MOTOR_CTRL
            return rplidar.encode_response(rplidar.AccBoardFlag(flags))
        return None

    def _on_motor_pwm(self, request: rplidar.Request, now_s: float, out: bytearray) -> None:
        if self.profile.motor_pwm and len(request.payload) == 2:
            self._set_motor(int.from_bytes(request.payload, "little"), now_s)

    def _on_stop(self, request: rplidar.Request, now_s: float, out: bytearray) -> None:
        self._scanning = False

    def _on_reset(self, request: rplidar.Request, now_s: float, out: bytearray) -> None:
        self._scanning = False
        self._busy_until_s = now_s + self.params.reset_time_s
        self._banner_due = True

    def _on_scan(self, request: rplidar.Request, now_s: float, out: bytearray) -> None:
        """SCAN and FORCE_SCAN: the standard scan (refused under a health ERROR)."""
        if self._health.status != rplidar.HealthStatus.ERROR:
            self._start_scan(self.profile.modes[0], now_s, out)

    def _on_express_scan(self, request: rplidar.Request, now_s: float, out: bytearray) -> None:
        mode = self._express_mode(request.payload)
        if mode is None:
            self.unsupported_requests += 1
        elif self._health.status != rplidar.HealthStatus.ERROR:
            self._start_scan(mode, now_s, out)

    def _express_mode(self, payload: bytes) -> rplidar.ScanMode | None:
        """The mode an EXPRESS_SCAN payload asks for, None if the unit has no such mode.
        Working mode 0 is the legacy express scan on every A-series unit; a unit without
        GET_LIDAR_CONF knows no other."""
        if len(payload) != 5:
            return None
        modes = self.profile.modes
        legacy = next((m for m in modes if m.answer_type == rplidar.DataType.EXPRESS_CAPSULE), None)
        mode_id = payload[0]
        if mode_id == 0:
            return legacy
        if not self.profile.lidar_conf or mode_id >= len(modes):
            return None
        return modes[mode_id]

    def _lidar_conf(self, payload: bytes) -> rplidar.LidarConf | None:
        """The answer to GET_LIDAR_CONF (None for a payload too short to hold the type). An
        entry the unit does not have, or a mode id it does not know, is answered with the
        type alone (the SDK reads that as invalid data)."""
        if len(payload) < 4:
            return None
        (conf_type,) = struct.unpack_from("<I", payload)
        prof = self.profile
        data = b""
        if conf_type == rplidar.ConfType.SCAN_MODE_COUNT:
            data = struct.pack("<H", len(prof.modes))
        elif conf_type == rplidar.ConfType.SCAN_MODE_TYPICAL:
            data = struct.pack("<H", prof.typical_mode)
        elif conf_type == rplidar.ConfType.DESIRED_ROT_FREQ:
            data = struct.pack("<HH", prof.desired_rpm, prof.pwm_ref)
        elif len(payload) >= 6:
            (mode_id,) = struct.unpack_from("<H", payload, 4)
            if mode_id < len(prof.modes):
                data = rplidar.scan_mode_conf(prof.modes[mode_id]).get(conf_type, b"")
        return rplidar.LidarConf(conf_type, data)

    def _start_scan(self, mode: rplidar.ScanMode, now_s: float, out: bytearray) -> None:
        """Answer a scan request with the mode's descriptor; the samples follow at its rate."""
        fmt = int(mode.answer_type)
        if fmt == rplidar.DataType.SCAN:
            out += rplidar.encode_descriptor(rplidar.SCAN_DESCRIPTOR)
            self._capsule_fmt = None
        else:
            descriptor = rplidar.Descriptor(
                caps.CAPSULE_LENGTH[fmt], rplidar.SendMode.MULTIPLE, fmt
            )
            out += rplidar.encode_descriptor(descriptor)
            self._capsule_fmt = fmt
        self._carry = (np.empty(0), np.empty(0), np.empty(0))
        self._capsule_first = True
        if mode.sample_rate_hz != self._beam_rate_hz and self._motor_pwm > 0:
            self._rebase(mode.sample_rate_hz, now_s)
        self._beam_rate_hz = mode.sample_rate_hz
        self._mode = mode
        self._scanning = True

    def _rebase(self, rate_hz: float, now_s: float) -> None:
        """The device samples at ``rate_hz`` from now on; the rotor keeps its angle and
        speed (the revolution in progress goes on with the new beam spacing)."""
        self._catch_up()
        done = self._next_beam - self._rev_first_beam
        angle = self._rev_offset_rad + done * self._rev_step_rad
        speed = self._rev_step_rad / self._nominal_step_rad()
        self._beam_rate_hz = rate_hz
        self._origin_s = now_s + 1.0 / rate_hz  # the next sample, one interval on
        self._next_beam = 0
        self._rev_first_beam = 0
        self._set_revolution(angle, self._nominal_step_rad() * speed)

    def _measure(self, now_s: float) -> None:
        """The beams measured in (last step, now_s]; held for the next chunk while scanning
        (the rotor turns regardless).

        While scanning, a step only notes its beam span and, if the caster ``casts_later``,
        the LiDAR's pose: the beams are worked out (:meth:`_catch_up`) when the chunk is
        sent, at a revolution's end or start, or at once if the caster casts only the beams
        of now. The held steps then lie within one revolution, so nothing the step decides
        (a start node measured, when the next one comes) needs them worked out, and the
        generator's draws (a revolution's speed, the noise, the dropouts) come in the same
        order as if every step had been worked out at once.
        """
        n = math.floor(self._beam_rate_hz / self.params.rotation_hz)
        end = math.floor((now_s - self._origin_s) * self._beam_rate_hz + 1e-9) + 1
        start = max(self._next_beam, end - n)  # never more than one turn per step
        self._next_beam = max(self._next_beam, end)
        if start >= end:
            return
        if not self._scanning:
            self._catch_up()  # steps held while it scanned (a health ERROR stops it) first
            self._measure_step(start, end, None, scanning=False)
            return
        if not self._runs and not self._held:
            self._pending_since_s = now_s
        later = self._caster.casts_later
        self._held.append((start, end, self._caster.pose() if later else None))
        self._marks.append((end - start, now_s))
        first = self._rev_first_beam
        if not later or end >= first + self._rev_beams or start <= first < end:
            self._catch_up()

    def _catch_up(self) -> None:
        """Work out the held steps' beams, in order."""
        held, self._held = self._held, []
        for start, end, pose in held:
            self._measure_step(start, end, pose, scanning=True)

    def _measure_step(
        self, start: int, end: int, pose: LidarPose | None, *, scanning: bool
    ) -> None:
        """Beams ``start`` to ``end`` (exclusive) of one step: the revolutions they span, and
        while ``scanning`` their runs, their pose or ranges and their draws."""
        k = start
        parts: list[FloatArray] = []
        while k < end:
            first = self._rev_first_beam
            rev_end = first + self._rev_beams
            if k >= rev_end:
                self._next_revolution(self._rev_beams)
                continue
            stop = min(end, rev_end)
            if scanning:
                angles = self._rev_angles_rad
                lo, hi = k - first, stop - first
                runs = self._runs
                last = runs[-1] if runs else None
                if k == first:
                    runs.append((angles, lo, hi, True))
                    self._pending_has_start = True
                elif last is not None and last[0] is angles and last[2] == lo:
                    runs[-1] = (angles, last[1], hi, last[3])  # the run goes on
                else:
                    runs.append((angles, lo, hi, False))
                if pose is None:
                    parts.append(angles[lo:hi])
            if stop == rev_end:
                self._next_revolution(self._rev_beams)
            k = stop
        if not scanning:
            return
        count = end - start
        if pose is not None:
            self._poses.append(pose)
            self._counts.append(count)
        else:
            self._cast.append(
                self._cast_now(parts[0] if len(parts) == 1 else np.concatenate(parts))
            )
        self._undrawn += count
        p = self.params
        if p.dropout_probability > 0.0:
            self._draw_noise()
            self._kept.append(self._rng.random(count) >= p.dropout_probability)

    def _start_next_step(self, now_s: float) -> bool:
        """Whether the next step (one step interval on) will measure a revolution's start.

        Writing the held nodes one step early keeps the chunk that holds the start node small,
        so the host reads it in one go, in the same loop iteration as with per-step writes.
        """
        if self._step_s <= 0.0:
            return False
        end = math.floor((now_s + self._step_s - self._origin_s) * self._beam_rate_hz + 1e-9) + 1
        next_start = self._rev_first_beam
        if self._next_beam > next_start:
            next_start += self._beams_in_revolution()
        return end > next_start

    def _take_pending(self) -> list[tuple[float, bytes]]:
        """The held beams as standard scan nodes or capsules, in measurement order, each
        step's bytes with the time they were complete; empties the hold."""
        self._catch_up()
        runs, self._runs = self._runs, []
        marks, self._marks = self._marks, []
        self._pending_has_start = False
        if not runs:
            return []
        self._draw_noise()
        noise, self._noise = self._noise, []
        kept_parts, self._kept = self._kept, []
        slices = [angles[lo:hi] for angles, lo, hi, _ in runs]
        angles = slices[0] if len(slices) == 1 else np.concatenate(slices)
        if self._poses:
            poses, counts = self._poses, self._counts
            max_m = self.params.range_max_m
            cast = self._cast_angles(angles)
            true_m = self._caster.cast_poses(-cast, poses, counts, max_m)

            def recast(cw: FloatArray, redo: npt.NDArray[np.bool_]) -> FloatArray:
                ends = np.cumsum(counts)
                sub = np.add.reduceat(redo.astype(np.intp), ends - np.asarray(counts))
                keep = [i for i, n in enumerate(sub.tolist()) if n]
                picked = [poses[i] for i in keep]
                return self._caster.cast_poses(-cw, picked, [int(sub[i]) for i in keep], max_m)

            cast, true_m = self._refine(angles, cast, true_m, recast)
            self._remember(cast, true_m)
            self._poses, self._counts = [], []
        else:
            true_m = self._cast[0] if len(self._cast) == 1 else np.concatenate(self._cast)
            self._cast = []
        noisy_m = true_m + (noise[0] if len(noise) == 1 else np.concatenate(noise))
        kept = np.concatenate(kept_parts) if kept_parts else None
        ranges, quality = self._finish_ranges(true_m, noisy_m, kept)
        if self._capsule_fmt is not None:
            self.revolutions_started += sum(run[3] for run in runs)
            self.beams_sent += angles.size
            per_step = np.array([c for c, _ in marks], dtype=np.intp)
            times = np.repeat(np.array([t for _, t in marks]), per_step)
            return self._capsules(angles, ranges, times)
        # One encode per run of runs that starts with a start node (at most two per chunk).
        out = bytearray()
        lo = 0
        group = [i for i, run in enumerate(runs) if run[3] and i > 0]
        for first_run, next_run in zip([0, *group], [*group, len(runs)], strict=True):
            hi = lo + sum(run[2] - run[1] for run in runs[first_run:next_run])
            first_is_start = runs[first_run][3]
            self.revolutions_started += int(first_is_start)
            out += rplidar.encode_scan_nodes(
                angles[lo:hi], ranges[lo:hi], quality[lo:hi], first_is_start=first_is_start
            )
            lo = hi
        self.beams_sent += angles.size
        wire = bytes(out)
        pieces, begin = [], 0
        for count, time_s in marks:
            end = begin + count * rplidar.NODE_LENGTH
            pieces.append((time_s, wire[begin:end]))
            begin = end
        return pieces

    def _capsules(
        self, angles_cw: FloatArray, ranges_m: FloatArray, times_s: FloatArray
    ) -> list[tuple[float, bytes]]:
        """The complete capsules of the samples measured so far (with those carried from the
        last chunk); a capsule goes out once the sample after it is measured (an ultra
        capsule's last cabin predicts from it). The rest is carried."""
        fmt = self._capsule_fmt
        assert fmt is not None
        carry_a, carry_r, carry_t = self._carry
        a = np.concatenate((carry_a, angles_cw)) if carry_a.size else angles_cw
        r = np.concatenate((carry_r, ranges_m)) if carry_r.size else ranges_m
        t = np.concatenate((carry_t, times_s)) if carry_t.size else times_s
        per = caps.SAMPLES_PER_CAPSULE[fmt]
        n = (a.size - 1) // per if a.size else 0
        if n <= 0:
            self._carry = (a, r, t)
            return []
        use = n * per
        with np.errstate(invalid="ignore"):
            mm = np.where(np.isfinite(r) & (r > 0.0), np.rint(r * 1000.0), 0.0).astype(np.int64)
        starts = np.rint(a[0:use:per] * (180.0 / math.pi * 64.0)).astype(np.int64)
        wire = caps.encode_capsules(
            fmt,
            starts,
            mm[:use].reshape(n, per),
            first_is_reset=self._capsule_first,
            next_first_mm=int(mm[use]),
        )
        self._capsule_first = False
        self._carry = (a[use:], r[use:], t[use:])
        # capsule j is complete when the sample after it is measured
        done_s = t[per : use + 1 : per]
        length = caps.CAPSULE_LENGTH[fmt]
        pieces: list[tuple[float, bytes]] = []
        for j, time_s in enumerate(done_s.tolist()):
            if pieces and pieces[-1][0] == time_s:
                pieces[-1] = (time_s, pieces[-1][1] + wire[j * length : (j + 1) * length])
            else:
                pieces.append((time_s, wire[j * length : (j + 1) * length]))
        return pieces

    def _cast_angles(self, angles_cw: FloatArray) -> FloatArray:
        """Where beams at these rotor angles look (cw, rad). In ultra capsules the host
        subtracts the SDK's distance-dependent angle compensation from the rotor angle, so a
        sample looks there: the compensation is taken from the range last seen at that
        angle (it changes by 0.014° per cm at 1 m, far less farther out)."""
        if self._capsule_fmt != caps.CapsuleFormat.ULTRA:
            return angles_cw
        bins = _memory_bins(angles_cw)
        mm = np.nan_to_num(self._offset_memory_m[bins] * 1000.0, nan=0.0, posinf=1e9)
        return angles_cw - caps.ultra_angle_offset_rad(mm)

    def _refine(
        self,
        rotor_cw: FloatArray,
        cast_cw: FloatArray,
        true_m: FloatArray,
        recast: Callable[[FloatArray, npt.NDArray[np.bool_]], FloatArray],
    ) -> tuple[FloatArray, FloatArray]:
        """Ultra capsules: where the compensation of the range just found differs from the
        one the beam was cast with (a range new at that angle: the first turn, an edge), cast
        those beams again where the host will place them (``recast(angles, which)``)."""
        if self._capsule_fmt != caps.CapsuleFormat.ULTRA:
            return cast_cw, true_m
        hit = np.isfinite(true_m)
        fixed = rotor_cw - caps.ultra_angle_offset_rad(np.where(hit, true_m * 1000.0, 0.0))
        redo = hit & (np.abs(fixed - cast_cw) > _RECAST_RAD)
        if not redo.any():
            return cast_cw, true_m
        true_m = true_m.copy()
        true_m[redo] = recast(fixed[redo], redo)
        return np.where(redo, fixed, cast_cw), true_m

    def _remember(self, cast_cw: FloatArray, true_m: FloatArray) -> None:
        if self._capsule_fmt == caps.CapsuleFormat.ULTRA:
            self._offset_memory_m[_memory_bins(cast_cw)] = true_m

    def _beams_in_revolution(self) -> int:
        """Beams of the current revolution: those whose angle stays below 360°."""
        return self._rev_beams

    def _set_revolution(self, offset_rad: float, step_rad: float) -> None:
        """A revolution starts at ``offset_rad`` with beams ``step_rad`` apart: its beam
        count and every beam's angle, computed once (each step takes a slice)."""
        self._rev_offset_rad = offset_rad
        self._rev_step_rad = step_rad
        left = (2.0 * math.pi - offset_rad) / step_rad
        self._rev_beams = max(1, math.floor(left - 1e-9) + 1)
        self._rev_angles_rad: FloatArray = (
            offset_rad + np.arange(self._rev_beams, dtype=np.float64) * step_rad
        )

    def _next_revolution(self, beams_in_rev: int) -> None:
        """The rotor passes 0°: the next revolution starts, at a (possibly) new speed."""
        overshoot = self._rev_offset_rad + beams_in_rev * self._rev_step_rad - 2.0 * math.pi
        self._rev_first_beam += beams_in_rev
        # Rounding residue (with no jitter N steps make 360° exactly) is snapped to 0°.
        offset = overshoot if 1e-9 < overshoot < self._rev_step_rad else 0.0
        self._set_revolution(offset, self._draw_step())

    def _draw_step(self) -> float:
        """Angle between beams (rad) for one revolution: 360°/N at the nominal speed."""
        jitter = self.params.rotation_jitter_fraction
        speed = 1.0
        if jitter > 0.0:
            self._draw_noise()  # the held beams' draws came first
            speed += float(np.clip(self._rng.normal(0.0, jitter), -3 * jitter, 3 * jitter))
        return self._nominal_step_rad() * speed

    def _nominal_step_rad(self) -> float:
        """Angle between samples at the nominal rotor speed, rad."""
        return 2.0 * math.pi * self.params.rotation_hz / self._beam_rate_hz

    def _cast_now(self, angles_cw_rad: FloatArray) -> FloatArray:
        """True ranges of beams cast from the pose of now (a caster that does not cast
        later); their noise is drawn with the chunk's (see :meth:`_draw_noise`)."""
        p = self.params
        hint = bins = None
        cast_cw = self._cast_angles(angles_cw_rad)
        if self._caster.uses_range_hints:
            # The last range seen at each angle (0.225° bins) tells the caster how far to
            # cast first; it changes the cost only, never which beams hit.
            bins = _memory_bins(cast_cw)
            hint = self._range_memory_m[bins]
        ranges = self._caster.cast(-cast_cw, p.range_max_m, range_hint_m=hint)
        if bins is not None:
            self._range_memory_m[bins] = ranges

        def recast(cw: FloatArray, redo: npt.NDArray[np.bool_]) -> FloatArray:
            return self._caster.cast(-cw, p.range_max_m)

        cast_cw, ranges = self._refine(angles_cw_rad, cast_cw, ranges, recast)
        self._remember(cast_cw, ranges)
        return ranges

    def _draw_noise(self) -> None:
        """Draw the range noise of the held beams that have none yet, in one call.

        The generator's normal draws are sequential, so one call for n + m beams gives the
        numbers of a call for n then one for m: drawing a chunk's noise when it is sent, or
        before the generator draws anything else, gives every beam the number it got when
        each step drew its own (the same bytes, at a fraction of the calls)."""
        if self._undrawn:
            self._noise.append(
                self._rng.normal(0.0, self.params.range_noise_std_m, size=self._undrawn)
            )
            self._undrawn = 0

    def _finish_ranges(
        self, true_m: FloatArray, noisy: FloatArray, kept: npt.NDArray[np.bool_] | None
    ) -> tuple[FloatArray, npt.NDArray[np.uint8]]:
        """Reported ranges (m, nan for no return) and qualities of sampled beams."""
        p = self.params
        range_max_m = min(p.range_max_m, self._mode.max_distance_m)
        valid = np.isfinite(true_m) & (true_m >= p.blind_zone_m) & (noisy < range_max_m)
        if kept is not None:
            valid &= kept
        span = max(range_max_m - p.blind_zone_m, 1e-9)
        frac = np.clip((np.where(valid, noisy, 0.0) - p.blind_zone_m) / span, 0.0, 1.0)
        quality = np.rint(p.quality_max + frac * (p.quality_min - p.quality_max))
        ranges = np.where(valid, np.maximum(noisy, 0.0), np.nan)
        return ranges, np.where(valid, quality, 0).astype(np.uint8)

    def close(self) -> None:
        """Remove the port for good. Idempotent."""
        self._pty.close()


_Control = Callable[[LidarEmulator, rplidar.Request, float, bytearray], None]
#: The commands that control the device, answered even while it streams.
_CONTROL: dict[int, _Control] = {
    rplidar.Command.SET_MOTOR_PWM: LidarEmulator._on_motor_pwm,
    rplidar.Command.STOP: LidarEmulator._on_stop,
    rplidar.Command.RESET: LidarEmulator._on_reset,
    rplidar.Command.SCAN: LidarEmulator._on_scan,
    rplidar.Command.FORCE_SCAN: LidarEmulator._on_scan,
    rplidar.Command.EXPRESS_SCAN: LidarEmulator._on_express_scan,
}

_MEMORY_BINS = 1600  # 0.225° angle bins of the range memories
# An ultra sample is cast again when its compensation moved by more than this (rad; 0.01°,
# 1 mm at 5 m).
_RECAST_RAD = 2e-4


def _memory_bins(angles_cw_rad: FloatArray) -> npt.NDArray[np.intp]:
    n = _MEMORY_BINS
    return np.rint(angles_cw_rad * (n / (2.0 * math.pi))).astype(np.intp) % n
