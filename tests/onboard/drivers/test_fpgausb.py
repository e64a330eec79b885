"""The FPGA driver's USB half (onboard.drivers.fpgausb), called directly, no event loop."""

from __future__ import annotations

import pytest

from onboard.drivers.fpga import FpgaParams
from onboard.drivers.fpgausb import FpgaUsb, Unplugged
from protocol import fpga as link
from tests.onboard.drivers.fakefpga import KinematicFpga, make_backend


def test_an_exchange_returns_the_answer_with_its_sequence() -> None:
    fpga = KinematicFpga()
    usb_half = FpgaUsb(FpgaParams(), make_backend(fpga))
    dev = usb_half.open()
    try:
        assert usb_half.drain(dev) == 0
        got = usb_half.exchange(dev, link.encode(link.Ping(7)), 7, True)
        assert isinstance(got.reply, link.Info)
        assert got.reply.sequence == 7
        assert got.reply.joint_count == 16
        assert got.received and not got.others and not got.halted
        state = usb_half.exchange(dev, link.encode(link.ClearFault(8)), 8, False)
        assert isinstance(state.reply, link.JointState)
        assert state.reply.angles_rad == pytest.approx(fpga.angles, abs=1e-4)
    finally:
        usb_half.release(dev)


def test_a_stale_answer_is_kept_apart_and_the_drain_throws_it_away() -> None:
    fpga = KinematicFpga()
    usb_half = FpgaUsb(FpgaParams(), make_backend(fpga))
    dev = usb_half.open()
    try:
        fpga.stale.append(link.encode(link.Info(1, 0, 16, link.PROTOCOL_VERSION, sequence=3)))
        got = usb_half.exchange(dev, link.encode(link.Ping(4)), 4, True)
        assert isinstance(got.reply, link.Info) and got.reply.sequence == 4
        assert [f.sequence for f in got.others] == [3]
    finally:
        usb_half.release(dev)


def test_no_device_is_unplugged_and_no_handle_sends_nothing() -> None:
    fpga = KinematicFpga()
    backend = make_backend(fpga)
    backend.unplug()
    usb_half = FpgaUsb(FpgaParams(), backend)
    with pytest.raises(Unplugged, match="no USB device 1209:0001"):
        usb_half.open()
    assert usb_half.exchange(None, link.encode(link.Ping(1)), 1, True).reply is None
    assert usb_half.drain(None) == 0
    assert fpga.received == []


def test_the_system_libusb_is_the_fallback(monkeypatch: pytest.MonkeyPatch) -> None:
    import libusb_package
    import usb.backend.libusb1

    from onboard.drivers import fpgausb as usb_module

    system = object()
    monkeypatch.setattr(libusb_package, "get_libusb1_backend", lambda: None)
    monkeypatch.setattr(usb.backend.libusb1, "get_backend", lambda: system)
    assert usb_module.default_usb_backend() is system
    monkeypatch.setattr(usb.backend.libusb1, "get_backend", lambda: None)
    with pytest.raises(usb_module.NoUsbBackend, match=r"libusb-1\.0-0"):
        usb_module.default_usb_backend()
