"""A pyusb backend exposing one emulated USB device with two bulk endpoints (DESIGN §3).

``usb.core.find(idVendor=..., idProduct=..., backend=be)``, ``set_configuration``,
``claim_interface``, ``write`` and ``read`` run unchanged against :class:`SimUsbBackend`, and
fail the way pyusb's libusb1 backend fails (``usb.core.USBError`` with libusb's message,
error code and errno):

=====================================  =============================================  =======
situation                              exception                                      errno
=====================================  =============================================  =======
read with nothing to send              ``USBTimeoutError`` "Operation timed out"       110
                                       after the read's timeout of simulated time
                                       (see "Time" below)
any call on a handle of an unplugged   ``USBError`` "No such device (it may have       19
or replugged device; open while gone   been disconnected)"
transfer on a halted endpoint          ``USBError`` "Pipe error"                       32
read buffer smaller than the transfer  ``USBError`` "Overflow" (the transfer is lost)  75
claim of an interface another handle   ``USBError`` "Resource busy"                    16
holds
unknown configuration / interface /    ``USBError`` "Entity not found"                 2
endpoint; detach_kernel_driver
=====================================  =============================================  =======

The device: one configuration (value 1), one interface (0, vendor class 0xFF) with bulk OUT
``out_endpoint`` and bulk IN ``in_endpoint`` (64-byte packets, full speed). Each IN transfer
is one unit the function hands over (one frame for the FPGA). String descriptors
(manufacturer, product, serial number) are served through GET_DESCRIPTOR control requests,
so ``dev.serial_number`` works. Unplug makes the device vanish from ``find`` and every open
handle fail with ENODEV; replug enumerates it again with a new address (the host must call
``find`` again, as with real hardware).

Time: the host calls pyusb from an executor job (``run_in_executor``); on a
``SimEventLoop`` simulated time stands still while a job runs, and the job's clock
(``simloop.job_clock()``) lets a call take simulated time. A read that finds nothing to send
waits its whole timeout there, as libusb blocks, and then raises the timeout: the exchange
that contains it returns that much later in simulated time while the simulation runs on (the
device's IN data only appears at physics steps, which cannot run inside a job, so the wait
cannot end early). A read with timeout 0 (libusb: no limit) and nothing to send would wait
forever and raises ``ValueError``. Outside a simulated-loop job (a test calling pyusb
directly) a timed-out read returns at once; with the rig in a process of its own,
``simbackend.remote``'s server waits the read out on the wall clock, to which that rig is
paced. :func:`transfer_time_s` gives a function the simulated instant of the transfer it is
serving.

The backend records what the host did: ``configurations_set`` (``set_configuration`` calls)
and ``reads_timed_out``.

All methods are thread-safe: the driver calls them from its USB thread.
"""

from __future__ import annotations

import array
import errno
import threading
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any, Protocol

import usb.backend
import usb.core

from simbackend import simloop

__all__ = ["BulkFunction", "SimUsbBackend", "UsbIdentity", "transfer_time_s"]

# libusb error codes (libusb.h) and pyusb's libusb1 messages for them.
_LIBUSB_ERRORS: dict[str, tuple[int, str, int | None]] = {
    "INVALID_PARAM": (-2, "Invalid parameter", errno.EINVAL),
    "NO_DEVICE": (-4, "No such device (it may have been disconnected)", errno.ENODEV),
    "NOT_FOUND": (-5, "Entity not found", errno.ENOENT),
    "BUSY": (-6, "Resource busy", errno.EBUSY),
    "TIMEOUT": (-7, "Operation timed out", errno.ETIMEDOUT),
    "OVERFLOW": (-8, "Overflow", errno.EOVERFLOW),
    "PIPE": (-9, "Pipe error", errno.EPIPE),
}

_DT_DEVICE, _DT_CONFIG, _DT_STRING = 1, 2, 3
_REQ_GET_STATUS, _REQ_CLEAR_FEATURE, _REQ_GET_DESCRIPTOR = 0, 1, 6
_FEATURE_ENDPOINT_HALT = 0
_LANGID_EN_US = 0x0409
_SPEED_FULL = 2  # LIBUSB_SPEED_FULL
_MAX_PACKET = 64


def transfer_time_s() -> float | None:
    """The simulated instant (s) of the transfer being served, when the host calls from an
    executor job of a ``SimEventLoop`` (its start plus what it waited); else None."""
    clock = simloop.job_clock()
    return None if clock is None else clock.now_s()


def _error(name: str) -> usb.core.USBError:
    code, message, err = _LIBUSB_ERRORS[name]
    if name == "TIMEOUT":
        return usb.core.USBTimeoutError(message, code, err)
    return usb.core.USBError(message, code, err)


class BulkFunction(Protocol):
    """The device's function behind the two bulk endpoints."""

    def receive(self, data: bytes) -> None:
        """One OUT transfer from the host."""

    def transmit(self) -> bytes | None:
        """The next IN transfer, or None if the device has nothing to send."""

    def usb_reset(self) -> None:
        """The host reset or (re)configured the device, or it re-enumerated: drop pending IN
        transfers and partial input."""


@dataclass(frozen=True, slots=True)
class UsbIdentity:
    """Ids and strings of the emulated device."""

    vendor_id: int
    product_id: int
    manufacturer: str = "snake-onboard"
    product: str = "Snake joint controller (simulated)"
    serial_number: str = "SIM-0001"
    bcd_device: int = 0x0100
    out_endpoint: int = 0x01
    in_endpoint: int = 0x81


@dataclass(slots=True)
class _Descriptor:
    """A descriptor as pyusb reads it: plain attributes."""

    fields: dict[str, Any]

    def __getattr__(self, name: str) -> Any:
        try:
            return self.fields[name]
        except KeyError:
            raise AttributeError(name) from None


@dataclass(eq=False, slots=True)
class _DeviceId:
    """What ``enumerate_devices`` yields: one enumeration (plug session) of the device."""

    generation: int
    address: int


@dataclass(eq=False, slots=True)
class _Handle:
    generation: int
    open: bool = True
    claimed: set[int] = field(default_factory=set)


class SimUsbBackend(usb.backend.IBackend):  # type: ignore[misc]
    """A pyusb backend with one device driven by ``function`` (see the module docstring)."""

    def __init__(self, function: BulkFunction, identity: UsbIdentity) -> None:
        super().__init__()
        self._function = function
        self.identity = identity
        self._lock = threading.RLock()
        self._generation = 1
        self._plugged = True
        self._device = _DeviceId(1, 5)
        self._configuration = 0
        self._halted: set[int] = set()
        self._claims: dict[int, _Handle] = {}
        self.overflows = 0
        self.configurations_set = 0
        self.reads_timed_out = 0

    # -- plug (driven by the fault injector) --------------------------------------------------

    @property
    def plugged(self) -> bool:
        return self._plugged

    def unplug(self) -> None:
        """The device disappears: handles fail with ENODEV, ``find`` no longer sees it."""
        with self._lock:
            self._plugged = False
            self._claims.clear()

    def replug(self) -> None:
        """The device enumerates again (new address, unconfigured); old handles stay dead."""
        with self._lock:
            if self._plugged:
                return
            self._plugged = True
            self._generation += 1
            self._device = _DeviceId(self._generation, self._device.address % 127 + 1)
            self._configuration = 0
            self._halted.clear()
            self._function.usb_reset()

    def halt_endpoint(self, endpoint: int) -> None:
        """Fault injection: the endpoint STALLs (transfers fail with EPIPE) until clear_halt."""
        with self._lock:
            if endpoint not in (self.identity.out_endpoint, self.identity.in_endpoint):
                raise ValueError(f"no endpoint 0x{endpoint:02x}")
            self._halted.add(endpoint)

    # -- enumeration and descriptors ----------------------------------------------------------

    def enumerate_devices(self) -> Iterator[_DeviceId]:
        with self._lock:
            devices = [self._device] if self._plugged else []
        yield from devices

    def get_parent(self, dev: _DeviceId) -> None:
        del dev

    def get_device_descriptor(self, dev: _DeviceId) -> _Descriptor:
        ident = self.identity
        return _Descriptor(
            {
                "bLength": 18,
                "bDescriptorType": _DT_DEVICE,
                "bcdUSB": 0x0200,
                "bDeviceClass": 0,
                "bDeviceSubClass": 0,
                "bDeviceProtocol": 0,
                "bMaxPacketSize0": 64,
                "idVendor": ident.vendor_id,
                "idProduct": ident.product_id,
                "bcdDevice": ident.bcd_device,
                "iManufacturer": 1,
                "iProduct": 2,
                "iSerialNumber": 3,
                "bNumConfigurations": 1,
                "address": dev.address,
                "bus": 1,
                "port_number": 1,
                "port_numbers": (1,),
                "speed": _SPEED_FULL,
            }
        )

    def get_configuration_descriptor(self, dev: _DeviceId, config: int) -> _Descriptor:
        del dev
        if config != 0:
            raise IndexError("configuration index out of range")
        return _Descriptor(
            {
                "bLength": 9,
                "bDescriptorType": _DT_CONFIG,
                "wTotalLength": 9 + 9 + 7 + 7,
                "bNumInterfaces": 1,
                "bConfigurationValue": 1,
                "iConfiguration": 0,
                "bmAttributes": 0x80,  # bus powered
                "bMaxPower": 50,  # 100 mA
                "extra_descriptors": [],
            }
        )

    def get_interface_descriptor(
        self, dev: _DeviceId, intf: int, alt: int, config: int
    ) -> _Descriptor:
        del dev
        if config != 0 or intf != 0 or alt != 0:
            raise IndexError("interface index out of range")
        return _Descriptor(
            {
                "bLength": 9,
                "bDescriptorType": 4,
                "bInterfaceNumber": 0,
                "bAlternateSetting": 0,
                "bNumEndpoints": 2,
                "bInterfaceClass": 0xFF,
                "bInterfaceSubClass": 0,
                "bInterfaceProtocol": 0,
                "iInterface": 0,
                "extra_descriptors": [],
            }
        )

    def get_endpoint_descriptor(
        self, dev: _DeviceId, ep: int, intf: int, alt: int, config: int
    ) -> _Descriptor:
        del dev
        if config != 0 or intf != 0 or alt != 0 or ep not in (0, 1):
            raise IndexError("endpoint index out of range")
        address = self.identity.out_endpoint if ep == 0 else self.identity.in_endpoint
        return _Descriptor(
            {
                "bLength": 7,
                "bDescriptorType": 5,
                "bEndpointAddress": address,
                "bmAttributes": 0x02,  # bulk
                "wMaxPacketSize": _MAX_PACKET,
                "bInterval": 0,
                "bRefresh": 0,
                "bSynchAddress": 0,
                "extra_descriptors": [],
            }
        )

    # -- handles ------------------------------------------------------------------------------

    def _check(self, handle: _Handle) -> None:
        if not handle.open:
            raise _error("INVALID_PARAM")
        if not self._plugged or handle.generation != self._generation:
            raise _error("NO_DEVICE")

    def open_device(self, dev: _DeviceId) -> _Handle:
        with self._lock:
            if not self._plugged or dev.generation != self._generation:
                raise _error("NO_DEVICE")
            return _Handle(dev.generation)

    def close_device(self, dev_handle: _Handle) -> None:
        with self._lock:
            dev_handle.open = False
            for intf in dev_handle.claimed:
                if self._claims.get(intf) is dev_handle:
                    del self._claims[intf]
            dev_handle.claimed.clear()

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        with self._lock:
            self._check(dev_handle)
            if config_value not in (0, 1, -1):
                raise _error("NOT_FOUND")
            if self._claims and config_value != self._configuration:
                raise _error("BUSY")
            self._configuration = max(config_value, 0)
            self.configurations_set += 1
            self._halted.clear()
            self._function.usb_reset()  # (re)configuration resets the endpoints

    def get_configuration(self, dev_handle: _Handle) -> int:
        with self._lock:
            self._check(dev_handle)
            return self._configuration

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        with self._lock:
            self._check(dev_handle)
            if intf not in dev_handle.claimed or altsetting != 0:
                raise _error("NOT_FOUND")

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        with self._lock:
            self._check(dev_handle)
            if intf != 0 or self._configuration == 0:
                raise _error("NOT_FOUND")
            holder = self._claims.get(intf)
            if holder is not None and holder is not dev_handle:
                raise _error("BUSY")
            self._claims[intf] = dev_handle
            dev_handle.claimed.add(intf)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        with self._lock:
            self._check(dev_handle)
            if intf not in dev_handle.claimed:
                raise _error("NOT_FOUND")
            dev_handle.claimed.discard(intf)
            if self._claims.get(intf) is dev_handle:
                del self._claims[intf]

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        with self._lock:
            self._check(dev_handle)
            del intf
            return False

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        with self._lock:
            self._check(dev_handle)
            del intf
            raise _error("NOT_FOUND")

    def attach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        self.detach_kernel_driver(dev_handle, intf)

    # -- transfers ----------------------------------------------------------------------------

    def _check_transfer(self, dev_handle: _Handle, ep: int, intf: int, expected_ep: int) -> None:
        self._check(dev_handle)
        if ep != expected_ep or intf != 0 or self._configuration == 0:
            raise _error("NOT_FOUND")
        if intf not in dev_handle.claimed:
            raise _error("NOT_FOUND")
        if ep in self._halted:
            raise _error("PIPE")

    def bulk_write(
        self, dev_handle: _Handle, ep: int, intf: int, data: array.array[int], timeout: int
    ) -> int:
        del timeout
        with self._lock:
            self._check_transfer(dev_handle, ep, intf, self.identity.out_endpoint)
            payload = bytes(data)
            self._function.receive(payload)
            return len(payload)

    def bulk_read(
        self, dev_handle: _Handle, ep: int, intf: int, buff: array.array[int], timeout: int
    ) -> int:
        with self._lock:
            self._check_transfer(dev_handle, ep, intf, self.identity.in_endpoint)
            data = self._function.transmit()
            if data is None:
                if timeout <= 0:
                    raise ValueError("the emulated device cannot wait without a read timeout")
                clock = simloop.job_clock()
                if clock is not None:
                    clock.wait(timeout / 1000.0)
                self.reads_timed_out += 1
                raise _error("TIMEOUT")
            if len(data) > len(buff) * buff.itemsize:
                self.overflows += 1
                raise _error("OVERFLOW")
            view = memoryview(buff).cast("B")
            view[: len(data)] = data
            return len(data)

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        with self._lock:
            self._check(dev_handle)
            self._halted.discard(ep)

    def reset_device(self, dev_handle: _Handle) -> None:
        with self._lock:
            self._check(dev_handle)
            self._halted.clear()
            self._function.usb_reset()

    def ctrl_transfer(
        self,
        dev_handle: _Handle,
        bmRequestType: int,
        bRequest: int,
        wValue: int,
        wIndex: int,
        data: array.array[int],
        timeout: int,
    ) -> int:
        """Standard requests: GET_DESCRIPTOR (device, string), GET_STATUS, CLEAR_FEATURE
        (endpoint halt); anything else STALLs (EPIPE), as a device without it does."""
        del timeout
        with self._lock:
            self._check(dev_handle)
            device_to_host = bool(bmRequestType & 0x80)
            recipient = bmRequestType & 0x1F
            kind = (bmRequestType >> 5) & 0x3
            if kind != 0:
                raise _error("PIPE")
            if device_to_host and bRequest == _REQ_GET_DESCRIPTOR:
                reply = self._descriptor_bytes(wValue >> 8, wValue & 0xFF, wIndex)
            elif device_to_host and bRequest == _REQ_GET_STATUS:
                reply = bytes(2)
            elif (
                not device_to_host
                and bRequest == _REQ_CLEAR_FEATURE
                and recipient == 2
                and wValue == _FEATURE_ENDPOINT_HALT
            ):
                self._halted.discard(wIndex & 0xFF)
                return 0
            else:
                raise _error("PIPE")
            size = min(len(reply), len(data) * data.itemsize)
            memoryview(data).cast("B")[:size] = reply[:size]
            return size

    def _descriptor_bytes(self, kind: int, index: int, langid: int) -> bytes:
        ident = self.identity
        if kind == _DT_DEVICE:
            return (
                bytes((18, _DT_DEVICE, 0x00, 0x02, 0, 0, 0, 64))
                + ident.vendor_id.to_bytes(2, "little")
                + ident.product_id.to_bytes(2, "little")
                + ident.bcd_device.to_bytes(2, "little")
                + bytes((1, 2, 3, 1))  # iManufacturer, iProduct, iSerialNumber, configurations
            )
        if kind != _DT_STRING:
            raise _error("PIPE")
        if index == 0:
            return bytes((4, _DT_STRING)) + _LANGID_EN_US.to_bytes(2, "little")
        strings = {1: ident.manufacturer, 2: ident.product, 3: ident.serial_number}
        if index not in strings or langid != _LANGID_EN_US:
            raise _error("PIPE")
        text = strings[index].encode("utf-16-le")[:252]
        return bytes((2 + len(text), _DT_STRING)) + text
