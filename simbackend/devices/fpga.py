"""The emulated joint FPGA: protocol v2 (docs/protocol-fpga.md) behind a pyusb backend.

The host finds it with ``usb.core.find(idVendor=0x1209, idProduct=0x0001,
backend=fpga.usb_backend)`` and exchanges ``protocol.fpga`` frames on bulk OUT 0x01 / IN 0x81
(see :mod:`simbackend.devices.usbbackend` for the USB side and its errors). The behaviour is
the document's §4:

* every valid host frame is answered by one frame with its sequence (JointState after the
  command; Info for Ping), queued at once on the IN endpoint (one transfer per frame, split
  into 64-byte packets); invalid frames are not answered and do not feed the watchdog; the
  frozen Ping (frame version 1) is answered by the frozen Info, so a host of any version
  learns that this device speaks version 2;
* JointState carries the device clock (µs, u32, wrapping): the simulated instant the host's
  frame arrived (the USB transfer's time, :func:`usbbackend.transfer_time_s`, else the last
  physics step) scaled by ``1 + clock_drift_ppm · 1e-6`` plus ``clock_offset_us``;
* JointTargets move each joint's setpoint linearly from the current setpoint to the target
  (clamped to ``joint_limit_rad``) over the interpolation time; every physics step the
  setpoints go to ``world.set_joint_targets``; rejected (COMMAND_REJECTED) under e-stop or a
  latched fault, or with a wrong joint count;
* EStop, a latched fault, and power-up hold every joint at its measured angle (PD loops on);
  ClearFault clears ESTOP and the faults whose cause is gone (UNDERVOLTAGE stays while the
  battery is low), and the joints keep holding until the next accepted JointTargets;
* watchdog: armed by the first valid frame after power-up or USB (re)configuration; no valid
  frame for ``watchdog_timeout_s`` of *simulated* time latches WATCHDOG (with a Fault frame);
* JOINT_LIMIT latches when a measured angle leaves ±``joint_fault_limit_rad``; UNDERVOLTAGE
  when the battery falls below ``undervoltage_v_per_cell`` per cell;
* SetGains values are clamped and stored (``gains``); the physics keeps the body's own drive
  gains (the world has no gain interface).

Battery: a LiPo pack of ``battery_cells`` cells and ``battery_capacity_ah``. It draws
``idle_current_a + current_per_torque_a_per_nm · Σ|τ_i|`` (τ the joint torques, N·m); the
state of charge falls by I·dt / capacity, the open-circuit voltage follows a typical LiPo
discharge curve, and the reported voltage is ``cells · OCV(SoC) − I · R_internal`` plus ADC
noise. Voltages in volts, currents in amperes, times in simulated seconds.

Monitor: the FPGA polls its servos (torques, angles) and the battery at ``monitor_rate_hz``
(100 Hz, a servo bus's rate), at the first physics step and then at the first one at or after
each k / rate: the battery integrates the current over the time since the last poll and the
joint-limit check sees that poll's angles. The watchdog is checked every physics step;
JointState frames read the angles of the step they answer.

Unplug (``faults.unplug()``) is a USB link loss: the FPGA runs on from the battery (its
watchdog trips); replug re-enumerates (pending IN data is lost, the watchdog disarmed until
the host's next frame). Byte faults apply to the IN data (FPGA -> host). The rig calls
:meth:`before_step` before each physics step and :meth:`after_step` after it; the host's USB
calls come from its own thread, so every entry point takes one lock.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections import deque
from collections.abc import Sequence
from typing import Protocol

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from protocol import fpga as proto
from simbackend.devices.faults import FaultInjector
from simbackend.devices.usbbackend import SimUsbBackend, UsbIdentity, transfer_time_s

__all__ = ["FpgaEmuParams", "FpgaEmulator", "FpgaWorld", "lipo_ocv_per_cell_v"]

FloatArray = npt.NDArray[np.float64]

_PACKET = 64  # full-speed bulk packet (docs/protocol-fpga.md §1)

# Typical LiPo open-circuit voltage per cell (V) against state of charge.
_SOC = np.array([0.0, 0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0])
_OCV_V = np.array([3.27, 3.61, 3.69, 3.73, 3.77, 3.79, 3.82, 3.87, 3.92, 3.98, 4.06, 4.20])
_SOC_POINTS: tuple[float, ...] = tuple(_SOC.tolist())
_OCV_POINTS: tuple[float, ...] = tuple(_OCV_V.tolist())


def lipo_ocv_per_cell_v(state_of_charge: float) -> float:
    """Open-circuit voltage of one LiPo cell (V) at a state of charge in [0, 1]."""
    # np.interp's arithmetic in plain Python (it runs every physics step: no array overhead).
    x = min(max(state_of_charge, 0.0), 1.0)
    j = bisect.bisect_right(_SOC_POINTS, x) - 1
    if j >= len(_SOC_POINTS) - 1:
        return _OCV_POINTS[-1]
    slope = (_OCV_POINTS[j + 1] - _OCV_POINTS[j]) / (_SOC_POINTS[j + 1] - _SOC_POINTS[j])
    return slope * (x - _SOC_POINTS[j]) + _OCV_POINTS[j]


class FpgaWorld(Protocol):
    """What the FPGA needs from the world (``SimWorld`` provides it)."""

    def set_joint_targets(self, angles_rad: Sequence[float]) -> None: ...

    def joint_angles(self) -> FloatArray: ...

    def joint_torques(self) -> FloatArray: ...


class FpgaEmuParams(BaseModel):
    """Parameters of the emulated FPGA and its battery; units in the names."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    vendor_id: int = Field(default=proto.USB_VENDOR_ID, ge=0, le=0xFFFF)
    product_id: int = Field(default=proto.USB_PRODUCT_ID, ge=0, le=0xFFFF)
    serial_number: str = Field(default="SIM-0001", min_length=1, max_length=64)
    firmware_major: int = Field(default=1, ge=0, le=255)
    firmware_minor: int = Field(default=0, ge=0, le=255)
    joint_count: int = Field(default=16, ge=1, le=255)
    watchdog_timeout_s: float = Field(default=proto.WATCHDOG_TIMEOUT_S, gt=0.0, le=10.0)
    joint_limit_rad: float = Field(default=math.pi / 2.0, gt=0.0, le=math.pi)
    joint_fault_limit_rad: float = Field(default=math.radians(100.0), gt=0.0, le=math.pi)
    in_queue_packets: int = Field(default=64, ge=1, le=4096)
    kp_max: float = Field(default=100.0, gt=0.0)
    kd_max: float = Field(default=10.0, gt=0.0)
    torque_limit_max_nm: float = Field(default=20.0, gt=0.0)
    battery_cells: int = Field(default=2, ge=1, le=12)
    battery_capacity_ah: float = Field(default=3.0, gt=0.0, le=100.0)
    battery_initial_soc: float = Field(default=1.0, ge=0.0, le=1.0)
    battery_internal_resistance_ohm: float = Field(default=0.04, ge=0.0, le=5.0)
    battery_noise_std_v: float = Field(default=0.005, ge=0.0, le=1.0)
    idle_current_a: float = Field(default=0.4, ge=0.0, le=50.0)
    current_per_torque_a_per_nm: float = Field(default=0.1, ge=0.0, le=10.0)
    undervoltage_v_per_cell: float = Field(default=3.3, ge=2.5, le=4.2)
    undervoltage_hysteresis_v_per_cell: float = Field(default=0.1, ge=0.0, le=1.0)
    monitor_rate_hz: float = Field(default=100.0, gt=0.0, le=10000.0)
    clock_offset_us: int = Field(default=0, ge=0, lt=proto.DEVICE_TIME_MODULUS_US)
    clock_drift_ppm: float = Field(default=0.0, ge=-1000.0, le=1000.0)


class FpgaEmulator:
    """The emulated FPGA; the host talks to it through :attr:`usb_backend`."""

    def __init__(
        self, world: FpgaWorld, params: FpgaEmuParams | None = None, *, rng: np.random.Generator
    ) -> None:
        self.params = p = params if params is not None else FpgaEmuParams()
        self._world = world
        self._rng = rng
        self._lock = threading.RLock()
        self._backend = SimUsbBackend(
            self, UsbIdentity(p.vendor_id, p.product_id, serial_number=p.serial_number)
        )
        self.faults = FaultInjector(rng, self._backend.unplug, self._replug)
        self._decoder = proto.FrameDecoder()
        self._in: deque[bytes] = deque()
        self.in_overflow_packets = 0
        self._now_s = 0.0
        self._soc = p.battery_initial_soc
        self._current_a = p.idle_current_a
        self._estop = False
        self._faults = proto.FaultFlags(0)
        self._last_sequence = 0
        self._last_rx_s: float | None = None  # None: watchdog disarmed
        self._monitor_period_s = 1.0 / p.monitor_rate_hz
        self._monitor_s = 0.0  # the last monitor poll (simulated s)
        self._monitor_index = 0  # the next poll is due at index * period (the first step)
        self.gains: tuple[float, float, float] | None = None  # kp, kd, torque limit
        held: list[float] = self._measured().tolist()
        # Setpoints as Python floats: interpolated every physics step, where numpy's
        # per-call overhead on 16 values costs more than the arithmetic (same results).
        self._start = held
        self._target = held
        self._t_start_s = 0.0
        self._duration_s = 0.0
        self._holding = True

    # -- public state ------------------------------------------------------------------------

    @property
    def usb_backend(self) -> SimUsbBackend:
        """The pyusb backend to pass to ``usb.core.find(..., backend=...)``."""
        return self._backend

    @property
    def usb_ids(self) -> tuple[int, int]:
        """(vendor id, product id)."""
        return self.params.vendor_id, self.params.product_id

    @property
    def estop(self) -> bool:
        return self._estop

    @property
    def latched_faults(self) -> proto.FaultFlags:
        return self._faults

    @property
    def holding(self) -> bool:
        return self._holding or self._estop or bool(self._faults)

    @property
    def battery_v(self) -> float:
        """Noiseless terminal voltage of the pack now, V."""
        return self._terminal_v()

    @property
    def state_of_charge(self) -> float:
        return self._soc

    def setpoints_rad(self, now_s: float | None = None) -> FloatArray:
        """The joint setpoints (rad, joint 1 first) at ``now_s`` (default: the last step)."""
        with self._lock:
            return np.array(self._setpoint(self._now_s if now_s is None else now_s))

    # -- the physics step -------------------------------------------------------------------

    def before_step(self, now_s: float) -> None:
        """Drive the world's joint targets with the setpoints for the step ending at ``now_s``."""
        with self._lock:
            self._world.set_joint_targets(self._setpoint(now_s))

    def after_step(self, now_s: float) -> None:
        """Watchdog, battery and joint checks after the physics step that ended at ``now_s``."""
        with self._lock:
            self._now_s = now_s
            p = self.params
            if (
                self._last_rx_s is not None
                and now_s - self._last_rx_s > p.watchdog_timeout_s
                and not self._faults & proto.FaultFlags.WATCHDOG
            ):
                self._latch(proto.FaultFlags.WATCHDOG, 0)
            if now_s >= self._monitor_index * self._monitor_period_s - 1e-9:
                self._monitor(now_s)
            released = self.faults.process(b"", now_s)
            if released:
                self._queue_raw(released)

    def _monitor(self, now_s: float) -> None:
        """One poll of the servos and the battery (see the module docstring)."""
        p = self.params
        period = self._monitor_period_s
        self._monitor_index = max(self._monitor_index + 1, math.floor(now_s / period + 1e-9) + 1)
        dt = max(now_s - self._monitor_s, 0.0)
        self._monitor_s = now_s
        # The current drawn since the last poll is taken to be this poll's (a zero-order hold).
        # Plain Python on 16 values: cheaper than numpy's per-call overhead.
        torques: list[float] = np.asarray(self._world.joint_torques(), np.float64).tolist()
        self._current_a = p.idle_current_a + p.current_per_torque_a_per_nm * sum(map(abs, torques))
        self._soc = max(0.0, self._soc - self._current_a * dt / (p.battery_capacity_ah * 3600))
        volts = self._terminal_v()
        if volts < p.undervoltage_v_per_cell * p.battery_cells and not (
            self._faults & proto.FaultFlags.UNDERVOLTAGE
        ):
            self._latch(proto.FaultFlags.UNDERVOLTAGE, min(round(volts * 1000), 0xFFFF))
        # (A zero flag set tests false without the enum's slower &.)
        if not self._faults or not self._faults & proto.FaultFlags.JOINT_LIMIT:
            limit = p.joint_fault_limit_rad
            angles: list[float] = self._measured().tolist()
            if max(map(abs, angles)) > limit:
                beyond = next(i for i, a in enumerate(angles) if abs(a) > limit)
                self._latch(proto.FaultFlags.JOINT_LIMIT, beyond + 1)

    # -- the USB function (called by the backend, under its lock) ------------------------------

    def receive(self, data: bytes) -> None:
        """One OUT transfer: decode, act on and answer every valid host frame in it."""
        with self._lock:
            at = transfer_time_s()
            now = self._now_s if at is None else max(at, self._now_s)
            for frame in self._decoder.feed(data):
                self._last_rx_s = now
                self._last_sequence = frame.sequence
                answer = self._handle(frame, now)
                if answer is not None:
                    self._send(answer)

    def transmit(self) -> bytes | None:
        """The next IN transfer (at most one 64-byte packet), or None."""
        with self._lock:
            return self._in.popleft() if self._in else None

    def usb_reset(self) -> None:
        """USB reset, (re)configuration or re-enumeration: IN data and partial input lost,
        watchdog disarmed until the next valid frame."""
        with self._lock:
            self._in.clear()
            self._decoder = proto.FrameDecoder()
            self._last_rx_s = None

    def _replug(self) -> None:
        self._backend.replug()

    # -- protocol ---------------------------------------------------------------------------

    def device_time_us(self, now_s: float) -> int:
        """The FPGA's clock (µs, wrapping u32) at simulated time ``now_s``."""
        p = self.params
        ticks = round(now_s * 1e6 * (1.0 + p.clock_drift_ppm * 1e-6)) + p.clock_offset_us
        return ticks % proto.DEVICE_TIME_MODULUS_US

    def _handle(self, frame: proto.Frame, now_s: float) -> proto.Frame | None:
        if isinstance(frame, proto.Ping):
            p = self.params
            return proto.Info(
                p.firmware_major,
                p.firmware_minor,
                p.joint_count,
                proto.PROTOCOL_VERSION,
                frame.sequence,
            )
        rejected = False
        if isinstance(frame, proto.JointTargets):
            rejected = self._accept_targets(frame)
        elif isinstance(frame, proto.EStop):
            if not self._estop:
                self._estop = True
                self._hold_measured()
        elif isinstance(frame, proto.ClearFault):
            self._clear()
        elif isinstance(frame, proto.SetGains):
            p = self.params
            self.gains = (
                min(frame.kp, p.kp_max),
                min(frame.kd, p.kd_max),
                min(frame.torque_limit_nm, p.torque_limit_max_nm),
            )
        else:
            return None  # an FPGA -> host frame sent to the FPGA: valid but meaningless
        return self._state(frame.sequence, rejected, now_s)

    def _accept_targets(self, frame: proto.JointTargets) -> bool:
        """Start interpolating to the targets; True if rejected."""
        if self._estop or self._faults or len(frame.angles_rad) != self.params.joint_count:
            return True
        limit = self.params.joint_limit_rad
        now = self._now_s
        self._start = self._setpoint(now)
        # (plain floats: np.clip's per-call overhead costs more on 16 values; nan stays nan)
        self._target = [
            limit if a > limit else -limit if a < -limit else a for a in frame.angles_rad
        ]
        self._t_start_s = now
        self._duration_s = frame.interpolation_s
        self._holding = False
        return False

    def _clear(self) -> None:
        self._estop = False
        p = self.params
        still = proto.FaultFlags(0)
        clear_v = (p.undervoltage_v_per_cell + p.undervoltage_hysteresis_v_per_cell) * (
            p.battery_cells
        )
        if self._faults & proto.FaultFlags.UNDERVOLTAGE and self._terminal_v() < clear_v:
            still |= proto.FaultFlags.UNDERVOLTAGE
        if self._faults & proto.FaultFlags.JOINT_LIMIT and np.any(
            np.abs(self._measured()) > p.joint_fault_limit_rad
        ):
            still |= proto.FaultFlags.JOINT_LIMIT
        self._faults = still
        self._hold_setpoint()

    def _latch(self, code: proto.FaultFlags, detail: int) -> None:
        self._faults |= code
        self._hold_measured()
        self._send(proto.Fault(self._last_sequence, code, detail))

    def _state(self, sequence: int, rejected: bool, now_s: float) -> proto.JointState:
        status = proto.StatusFlags(0)
        if self._estop:
            status |= proto.StatusFlags.ESTOP
        if self._faults:
            status |= proto.StatusFlags.FAULT_LATCHED
        if self.holding:
            status |= proto.StatusFlags.HOLDING
        elif self._now_s < self._t_start_s + self._duration_s:
            status |= proto.StatusFlags.INTERPOLATING
        if rejected:
            status |= proto.StatusFlags.COMMAND_REJECTED
        volts = self._terminal_v() + float(self._rng.normal(0.0, self.params.battery_noise_std_v))
        return proto.JointState(
            sequence,
            tuple(self._measured().tolist()),
            status,
            self._faults,
            max(volts, 0.0),
            self.device_time_us(now_s),
        )

    # -- setpoints --------------------------------------------------------------------------

    def _setpoint(self, now_s: float) -> list[float]:
        if self._duration_s <= 0.0:
            return list(self._target)
        frac = min(max((now_s - self._t_start_s) / self._duration_s, 0.0), 1.0)
        return [s + (t - s) * frac for s, t in zip(self._start, self._target, strict=True)]

    def _hold_at(self, angles: list[float]) -> None:
        self._start = list(angles)
        self._target = list(angles)
        self._duration_s = 0.0
        self._holding = True

    def _hold_measured(self) -> None:
        self._hold_at(self._measured().tolist())

    def _hold_setpoint(self) -> None:
        self._hold_at(self._setpoint(self._now_s))

    def _measured(self) -> FloatArray:
        angles = np.asarray(self._world.joint_angles(), np.float64)
        count = self.params.joint_count
        if angles.shape != (count,):
            raise ValueError(f"the world has {angles.shape} joint angles, expected ({count},)")
        return angles

    def _terminal_v(self) -> float:
        p = self.params
        ocv = p.battery_cells * lipo_ocv_per_cell_v(self._soc)
        return ocv - self._current_a * p.battery_internal_resistance_ohm

    # -- IN endpoint ------------------------------------------------------------------------

    def _send(self, frame: proto.Frame) -> None:
        data = self.faults.process(proto.encode(frame), self._now_s)
        if data:
            self._queue_raw(data)

    def _queue_raw(self, data: bytes) -> None:
        for lo in range(0, len(data), _PACKET):
            if len(self._in) >= self.params.in_queue_packets:
                self.in_overflow_packets += 1  # FIFO full: newest data lost
                continue
            self._in.append(data[lo : lo + _PACKET])
