"""A kinematic FPGA behind the simulated pyusb backend, following docs/protocol-fpga.md §4.

Measured angles jump to the targets at once (no physics); faults are injected by tests:
``corrupt_replies`` (flip a byte of the next N answers), ``silent`` (answer nothing),
``latch(fault)`` and the backend's unplug/replug; ``stale`` (bytes queued ahead of the next
answer, as a previous run's late reply), ``slow_reads`` (the next N reads that would find
data find nothing, so the host's read waits its timeout), ``set_delays(delays_us)`` (added
in turn to the device clock of each JointState: a varying host -> FPGA delay). The device
clock is the simulated instant of the transfer (µs), ``protocol_version`` what Info reports.
"""

from __future__ import annotations

import itertools
import threading

from protocol import fpga as link
from simbackend.devices.usbbackend import SimUsbBackend, UsbIdentity, transfer_time_s


class KinematicFpga:
    def __init__(self, joint_count: int = 16, angles: tuple[float, ...] | None = None) -> None:
        self.joint_count = joint_count
        self.angles = angles if angles is not None else tuple(0.01 * i for i in range(joint_count))
        self.status = link.StatusFlags.HOLDING
        self.faults = link.FaultFlags(0)
        self.received: list[link.Frame] = []
        self.corrupt_replies = 0
        self.silent = False
        self.stale: list[bytes] = []
        self.slow_reads = 0
        self._delays = itertools.cycle([0])
        self.protocol_version = link.PROTOCOL_VERSION
        self._now_us = 0
        self._decoder = link.FrameDecoder()
        self._out: list[bytes] = []
        self._lock = threading.Lock()

    # -- BulkFunction ----------------------------------------------------------------------
    def receive(self, data: bytes) -> None:
        with self._lock:
            at = transfer_time_s()
            self._now_us = 0 if at is None else round(at * 1e6)
            for frame in self._decoder.feed(data):
                self.received.append(frame)
                if not self.silent:
                    self._out.extend(self.stale)
                    self.stale.clear()
                    self._answer(frame)

    def set_delays(self, delays_us: list[int]) -> None:
        with self._lock:
            self._delays = itertools.cycle(delays_us)

    def transmit(self) -> bytes | None:
        with self._lock:
            if self.slow_reads > 0 and self._out:
                self.slow_reads -= 1
                return None
            return self._out.pop(0) if self._out else None

    def usb_reset(self) -> None:
        with self._lock:
            self._out.clear()

    # -- test controls ---------------------------------------------------------------------
    def latch(self, fault: link.FaultFlags) -> None:
        with self._lock:
            self.faults |= fault
            self.status |= link.StatusFlags.FAULT_LATCHED | link.StatusFlags.HOLDING
            self._send(link.Fault(0, fault, 0))

    def host_frames(self, kind: type) -> list[link.Frame]:
        return [f for f in self.received if isinstance(f, kind)]

    # -- device behaviour ------------------------------------------------------------------
    def _send(self, frame: link.Frame) -> None:
        data = bytearray(link.encode(frame))
        if self.corrupt_replies > 0:
            self.corrupt_replies -= 1
            data[len(data) // 2] ^= 0xFF
        self._out.append(bytes(data))

    def _state(self, sequence: int, rejected: bool = False) -> link.JointState:
        status = self.status | (link.StatusFlags.COMMAND_REJECTED if rejected else 0)
        stamp = (self._now_us + next(self._delays)) % link.DEVICE_TIME_MODULUS_US
        return link.JointState(sequence, self.angles, status, self.faults, 7.4, stamp)

    def _answer(self, frame: link.Frame) -> None:
        if isinstance(frame, link.Ping):
            self._send(link.Info(1, 2, self.joint_count, self.protocol_version, frame.sequence))
        elif isinstance(frame, link.JointTargets):
            blocked = self.faults or self.status & link.StatusFlags.ESTOP
            if blocked or len(frame.angles_rad) != self.joint_count:
                self._send(self._state(frame.sequence, rejected=True))
                return
            self.angles = frame.angles_rad
            self.status &= ~link.StatusFlags.HOLDING
            self._send(self._state(frame.sequence))
        elif isinstance(frame, link.EStop):
            self.status |= link.StatusFlags.ESTOP | link.StatusFlags.HOLDING
            self._send(self._state(frame.sequence))
        elif isinstance(frame, link.ClearFault):
            self.faults = link.FaultFlags(0)
            self.status = link.StatusFlags.HOLDING
            self._send(self._state(frame.sequence))
        elif isinstance(frame, link.SetGains):
            self._send(self._state(frame.sequence))


def make_backend(fpga: KinematicFpga) -> SimUsbBackend:
    return SimUsbBackend(fpga, UsbIdentity(link.USB_VENDOR_ID, link.USB_PRODUCT_ID))
