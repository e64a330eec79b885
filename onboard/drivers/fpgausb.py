"""The FPGA driver's USB half: the blocking pyusb calls, each run on the driver's USB thread.

:class:`FpgaUsb` finds, configures and claims the device, drains its IN endpoint, makes one
exchange (write a host frame, read until its answer) and releases it; the asyncio half
(:class:`onboard.drivers.fpga.FpgaDriver`) calls each through its single-thread executor,
owns the device handle, every timeout and the retry loop. Endpoints and the connect sequence:
docs/protocol-fpga.md and the driver's module docstring.

Errors: :class:`Unplugged` (no such device, or ENODEV while configuring), :class:`Refused`
(no libusb to drive it with); a halted endpoint (EPIPE) is cleared and the exchange marked
``halted``; other ``usb.core.USBError`` s pass to the caller.
"""

from __future__ import annotations

import contextlib
import errno
from dataclasses import dataclass, field
from typing import Any, Protocol

import usb.backend.libusb1
import usb.core
import usb.util

from protocol import fpga as link

_READ_SIZE_BYTES = 512  # one high-speed bulk packet: every frame for 16 joints fits
_CONFIGURATION = 1  # docs/protocol-fpga.md §1


class UsbSettings(Protocol):
    """The driver's parameters the USB half uses (``FpgaParams`` has them)."""

    @property
    def vendor_id(self) -> int: ...
    @property
    def product_id(self) -> int: ...
    @property
    def interface(self) -> int: ...
    @property
    def write_timeout_ms(self) -> int: ...
    @property
    def read_timeout_ms(self) -> int: ...
    @property
    def drain_timeout_ms(self) -> int: ...
    @property
    def max_drain_reads(self) -> int: ...
    @property
    def max_reads_per_exchange(self) -> int: ...


class Unplugged(Exception):
    """The device is not there (not found, or gone while configuring)."""


class Refused(Exception):
    """The device answers but must not be driven (version or joint count mismatch, or no
    libusb to drive it with)."""


class NoUsbBackend(RuntimeError):
    """Neither libusb-package's libusb nor the system's libusb-1.0 could be loaded."""


def default_usb_backend() -> Any:
    """pyusb's libusb1 backend on the libusb that the libusb-package wheel ships, else on the
    system's libusb-1.0 (for a platform without a wheel); raises NoUsbBackend if neither
    loads."""
    try:
        import libusb_package
    except ImportError:
        backend = None
    else:
        backend = libusb_package.get_libusb1_backend()
    if backend is None:
        backend = usb.backend.libusb1.get_backend()
    if backend is None:
        raise NoUsbBackend(
            "no libusb-1.0: neither libusb-package's nor the system's (install libusb-1.0-0)"
        )
    return backend


@dataclass(slots=True)
class Exchange:
    """What one USB exchange (run on the USB thread) brought back."""

    reply: link.Frame | None = None
    others: list[link.Frame] = field(default_factory=list)
    halted: bool = False
    received: list[bytes] = field(default_factory=list)  # the bytes read, for raw_tap


def is_enodev(exc: BaseException) -> bool:
    return isinstance(exc, usb.core.USBError) and getattr(exc, "errno", None) == errno.ENODEV


def _active_configuration(dev: Any) -> int | None:
    """The device's active configuration value, or None while it is unconfigured."""
    try:
        value: int = dev.get_active_configuration().bConfigurationValue
    except usb.core.USBError as exc:  # "Configuration not set" (errno None)
        if is_enodev(exc):
            raise
        return None
    return value


class FpgaUsb:
    """The blocking USB calls of one FPGA driver (call them on one thread only).

    ``backend`` is a pyusb IBackend (None: :func:`default_usb_backend`, loaded at the first
    ``open``); ``decoder`` keeps the byte stream's state between exchanges.
    """

    def __init__(self, params: UsbSettings, backend: Any | None = None) -> None:
        self.params = params
        self._backend = backend
        self.decoder = link.FrameDecoder()

    def open(self) -> Any:
        """Find the device, detach a kernel driver, configure it (only if not already in
        configuration 1) and claim the interface; the pyusb device."""
        p = self.params
        backend = self._backend
        if backend is None:
            try:
                backend = self._backend = default_usb_backend()
            except NoUsbBackend as exc:
                raise Refused(str(exc)) from exc
        dev = usb.core.find(idVendor=p.vendor_id, idProduct=p.product_id, backend=backend)
        if dev is None:
            raise Unplugged(f"no USB device {p.vendor_id:04x}:{p.product_id:04x}")
        try:
            with contextlib.suppress(NotImplementedError, usb.core.USBError):
                if dev.is_kernel_driver_active(p.interface):
                    dev.detach_kernel_driver(p.interface)
            if _active_configuration(dev) != _CONFIGURATION:
                dev.set_configuration(_CONFIGURATION)
            usb.util.claim_interface(dev, p.interface)
        except usb.core.USBError as exc:
            with contextlib.suppress(Exception):
                usb.util.dispose_resources(dev)
            if is_enodev(exc):
                raise Unplugged(f"USB device gone while configuring: {exc}") from exc
            raise
        return dev

    def drain(self, dev: Any) -> int:
        """Read the IN endpoint until a read times out; the number of bytes thrown away."""
        p = self.params
        drained = 0
        if dev is None:
            return drained
        for _ in range(p.max_drain_reads):
            try:
                chunk = dev.read(link.ENDPOINT_IN, _READ_SIZE_BYTES, timeout=p.drain_timeout_ms)
            except usb.core.USBTimeoutError:
                break
            except usb.core.USBError as exc:
                if exc.errno != errno.EPIPE:
                    raise
                _clear_halt(dev, link.ENDPOINT_IN)
                continue
            drained += len(chunk)
        return drained

    def release(self, dev: Any) -> None:
        """Release the interface and pyusb's resources; never raises."""
        if dev is None:
            return
        with contextlib.suppress(Exception):
            usb.util.release_interface(dev, self.params.interface)
        with contextlib.suppress(Exception):
            usb.util.dispose_resources(dev)

    def exchange(self, dev: Any, data: bytes, sequence: int, expect_info: bool) -> Exchange:
        """Write one host frame, then read until its answer (an Info for a Ping, else a
        JointState, with ``sequence``) or ``max_reads_per_exchange`` empty reads."""
        p = self.params
        result = Exchange()
        if dev is None:
            return result
        try:
            dev.write(link.ENDPOINT_OUT, data, timeout=p.write_timeout_ms)
        except usb.core.USBTimeoutError:
            return result
        except usb.core.USBError as exc:
            if exc.errno != errno.EPIPE:
                raise
            _clear_halt(dev, link.ENDPOINT_OUT)
            result.halted = True
            return result
        empty_reads = 0
        while result.reply is None and empty_reads < p.max_reads_per_exchange:
            try:
                chunk = dev.read(link.ENDPOINT_IN, _READ_SIZE_BYTES, timeout=p.read_timeout_ms)
            except usb.core.USBTimeoutError:
                empty_reads += 1
                continue
            except usb.core.USBError as exc:
                if exc.errno != errno.EPIPE:
                    raise
                _clear_halt(dev, link.ENDPOINT_IN)
                result.halted = True
                empty_reads += 1
                continue
            received = bytes(chunk)
            result.received.append(received)
            for frame in self.decoder.feed(received):
                if result.reply is None and _answers(frame, sequence, expect_info):
                    result.reply = frame
                else:
                    result.others.append(frame)
        return result


def _answers(frame: link.Frame, sequence: int, expect_info: bool) -> bool:
    kind = link.Info if expect_info else link.JointState
    return isinstance(frame, kind) and frame.sequence == sequence


def _clear_halt(dev: Any, endpoint: int) -> None:
    with contextlib.suppress(usb.core.USBError):
        dev.clear_halt(endpoint)
