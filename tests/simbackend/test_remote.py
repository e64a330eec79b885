"""The rig in another process: the pyusb backend over a socket, and RigProcess end to end."""

from __future__ import annotations

import asyncio
import errno
import math
import multiprocessing.connection as mpc
import os
import signal
import threading
import time
from collections import deque
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import serial
import usb.core
import usb.util

from onboard.service import OnboardService
from protocol import fpga as proto
from protocol import rplidar
from simbackend.devices.usbbackend import SimUsbBackend, UsbIdentity
from simbackend.mission import MissionOptions, build_config
from simbackend.remote import RemoteUsbBackend, RigProcess, UsbBackendServer

VID, PID = 0x1209, 0x0042
KEY = b"test-key"


class Echo:
    """A bulk function that answers every OUT transfer with its bytes reversed."""

    def __init__(self) -> None:
        self.pending: deque[bytes] = deque()
        self.resets = 0

    def receive(self, data: bytes) -> None:
        self.pending.append(data[::-1])

    def transmit(self) -> bytes | None:
        return self.pending.popleft() if self.pending else None

    def usb_reset(self) -> None:
        self.pending.clear()
        self.resets += 1


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[SimUsbBackend, UsbBackendServer, RemoteUsbBackend]]:
    local = SimUsbBackend(Echo(), UsbIdentity(VID, PID, serial_number="REMOTE-7"))
    address = str(tmp_path / "usb.sock")
    server = UsbBackendServer(local, mpc.Listener(address, family="AF_UNIX"), KEY)
    server.start()
    remote = RemoteUsbBackend(address, KEY, call_timeout_s=5.0)
    try:
        yield local, server, remote
    finally:
        remote.close()
        server.close()
        server.join(timeout=5.0)
        assert not server.is_alive()  # close() wakes a server blocked in accept or recv


def _open(backend: RemoteUsbBackend) -> usb.core.Device:
    dev = usb.core.find(idVendor=VID, idProduct=PID, backend=backend)
    assert dev is not None
    dev.set_configuration()
    usb.util.claim_interface(dev, 0)
    return dev


def test_pyusb_runs_unchanged_over_the_socket(
    served: tuple[SimUsbBackend, UsbBackendServer, RemoteUsbBackend],
) -> None:
    _, server, remote = served
    assert usb.core.find(idVendor=VID, idProduct=PID + 1, backend=remote) is None
    dev = _open(remote)
    assert dev.serial_number == "REMOTE-7"
    assert dev.idVendor == VID and dev.bcdDevice == 0x0100
    assert [ep.bEndpointAddress for ep in dev.get_active_configuration()[(0, 0)]] == [0x01, 0x81]
    assert dev.write(0x01, b"\x01\x02\x03", timeout=100) == 3
    assert bytes(dev.read(0x81, 64, timeout=100)) == b"\x03\x02\x01"
    assert server.requests > 0


def test_a_served_read_waits_for_data_until_its_timeout(
    served: tuple[SimUsbBackend, UsbBackendServer, RemoteUsbBackend],
) -> None:
    """As libusb: a read that finds nothing blocks until data comes or its timeout passes
    (here on the wall clock, to which the rig in its own process is paced)."""
    local, _, remote = served
    dev = _open(remote)
    start = time.monotonic()
    with pytest.raises(usb.core.USBTimeoutError):
        dev.read(0x81, 64, timeout=150)
    assert time.monotonic() - start >= 0.15
    # Data that arrives while the read waits is returned by it.
    later = threading.Timer(0.05, lambda: local.bulk_write(*_claimed(local), b"abc", 100))
    later.start()
    try:
        assert bytes(dev.read(0x81, 64, timeout=3000)) == b"cba"
    finally:
        later.join()


def _claimed(local: SimUsbBackend) -> tuple[object, int, int]:
    """The handle that claimed interface 0 (the remote client's), OUT endpoint, interface."""
    handle = local._claims[0]  # the device's own bookkeeping: who holds interface 0
    return handle, 0x01, 0


def test_device_errors_cross_as_the_same_usb_errors(
    served: tuple[SimUsbBackend, UsbBackendServer, RemoteUsbBackend],
) -> None:
    local, _, remote = served
    dev = _open(remote)
    with pytest.raises(usb.core.USBTimeoutError) as timeout:
        dev.read(0x81, 64, timeout=100)
    assert timeout.value.errno == errno.ETIMEDOUT and timeout.value.backend_error_code == -7
    dev.write(0x01, bytes(range(40)), timeout=100)
    with pytest.raises(usb.core.USBError) as overflow:
        dev.read(0x81, 8, timeout=100)
    assert overflow.value.errno == errno.EOVERFLOW
    local.halt_endpoint(0x81)
    with pytest.raises(usb.core.USBError) as pipe:
        dev.read(0x81, 64, timeout=100)
    assert pipe.value.errno == errno.EPIPE
    dev.clear_halt(0x81)
    with pytest.raises(IndexError):  # the backend's own exception type comes through
        remote.get_configuration_descriptor(next(remote.enumerate_devices()), 1)
    local.unplug()
    with pytest.raises(usb.core.USBError) as gone:
        dev.write(0x01, b"x", timeout=100)
    assert gone.value.errno == errno.ENODEV
    assert usb.core.find(idVendor=VID, idProduct=PID, backend=remote) is None
    local.replug()
    again = _open(remote)
    again.write(0x01, b"ab", timeout=100)
    assert bytes(again.read(0x81, 64, timeout=100)) == b"ba"


def test_a_lost_server_is_an_unplugged_device_not_a_hang(
    served: tuple[SimUsbBackend, UsbBackendServer, RemoteUsbBackend],
) -> None:
    _, server, remote = served
    dev = _open(remote)
    server.close()  # ends the session of the connection the client holds
    server.join(timeout=5.0)
    assert not server.is_alive()
    Path(remote.address).unlink(missing_ok=True)
    with pytest.raises(usb.core.USBError) as gone:
        dev.write(0x01, b"x", timeout=100)
    assert gone.value.errno == errno.ENODEV
    assert usb.core.find(idVendor=VID, idProduct=PID, backend=remote) is None
    usb.util.dispose_resources(dev)  # closing a gone device's handle succeeds, as in libusb


def test_a_server_that_never_answers_times_out_as_enodev(tmp_path: Path) -> None:
    address = str(tmp_path / "mute.sock")
    listener = mpc.Listener(address, family="AF_UNIX")
    remote = RemoteUsbBackend(address, KEY, call_timeout_s=0.2)
    accepted: list[mpc.Connection] = []
    thread = threading.Thread(target=lambda: accepted.append(listener.accept()), daemon=True)
    thread.start()
    try:
        assert list(remote.enumerate_devices()) == []
    finally:
        thread.join(timeout=5.0)
        for conn in accepted:
            conn.close()
        listener.close()
    wrong = RemoteUsbBackend(
        remote_address := str(tmp_path / "w.sock"), b"wrong", call_timeout_s=5.0
    )
    local = SimUsbBackend(Echo(), UsbIdentity(VID, PID))
    server = UsbBackendServer(local, mpc.Listener(remote_address, family="AF_UNIX"), KEY)
    server.start()
    try:
        assert list(wrong.enumerate_devices()) == []  # a wrong key is refused
        assert server.requests == 0
    finally:
        server.close()
        server.join(timeout=5.0)
    with pytest.raises(ValueError, match="call_timeout_s"):
        RemoteUsbBackend(address, KEY, call_timeout_s=0.0)


def _revolution(port: str, deadline_s: float) -> rplidar.Revolution:
    decoder = rplidar.ResponseDecoder()
    with serial.Serial(port, 256000, timeout=0.2) as ser:
        ser.write(rplidar.encode_express_scan(3))  # the A3's typical mode
        end = time.monotonic() + deadline_s
        while time.monotonic() < end:
            for event in decoder.feed(ser.read(4096)):
                if isinstance(event, rplidar.Revolution) and event.angles_rad.size > 1000:
                    return event
    raise AssertionError(f"no full revolution from {port} in {deadline_s} s")


def test_rig_process_serves_the_real_transports_and_reports() -> None:
    with RigProcess("open", seed=3) as rig:
        assert rig.is_alive() and rig.pid != os.getpid()
        rev = _revolution(rig.lidar_port, 30.0)
        finite = rev.distances_m[np.isfinite(rev.distances_m)]
        assert finite.size > 1000 and finite.min() >= 0.2 and finite.max() <= 25.0
        dev = usb.core.find(
            idVendor=rig.usb_ids[0], idProduct=rig.usb_ids[1], backend=rig.usb_backend
        )
        assert dev is not None
        dev.set_configuration()
        usb.util.claim_interface(dev, 0)
        decoder = proto.FrameDecoder()
        dev.write(proto.ENDPOINT_OUT, proto.encode(proto.Ping(5)), timeout=100)
        frames = decoder.feed(bytes(dev.read(proto.ENDPOINT_IN, 512, timeout=100)))
        assert [type(f) for f in frames] == [proto.Info] and frames[0].sequence == 5
        usb.util.dispose_resources(dev)
    stats = rig.close()  # idempotent: the stats of the first close
    assert stats is not None and stats is rig.stats
    assert stats.sim_time_s > 0.0 and stats.usb_requests > 0 and math.isfinite(stats.max_behind_s)
    assert not rig.is_alive()


def test_a_killed_rig_process_looks_unplugged() -> None:
    with RigProcess("open", seed=1) as rig:
        vid, pid = rig.usb_ids
        assert usb.core.find(idVendor=vid, idProduct=pid, backend=rig.usb_backend) is not None
        os.kill(rig.pid, signal.SIGKILL)
        end = time.monotonic() + 10.0
        while rig.is_alive() and time.monotonic() < end:
            time.sleep(0.05)
        assert usb.core.find(idVendor=vid, idProduct=pid, backend=rig.usb_backend) is None
    assert rig.stats is None  # it could not report


def test_rig_process_start_failures_are_clear() -> None:
    with pytest.raises(RuntimeError, match="truth_rate_hz must be positive"):
        RigProcess("open", seed=1, truth_rate_hz=-1.0)
    with pytest.raises(TypeError, match="real time"):
        RigProcess("open", seed=1, realtime=False)


def test_only_pyusb_backend_calls_are_served(
    served: tuple[SimUsbBackend, UsbBackendServer, RemoteUsbBackend],
) -> None:
    local, _, remote = served
    with pytest.raises(NotImplementedError, match="not a pyusb backend call"):
        remote._request("unplug", ())
    assert local.plugged


def test_the_real_service_runs_against_a_rig_in_another_process(tmp_path: Path) -> None:
    """bench/service.py's arrangement: the production service, on an ordinary event loop,
    reaches the child's devices (ptys, USB over the socket), maps and gets joint states."""
    token_file = tmp_path / "token"
    token_file.write_text("t" * 32 + "\n", encoding="utf-8")
    token_file.chmod(0o600)
    with RigProcess("open", seed=2) as rig:
        config = build_config(rig.scene, rig, MissionOptions(), tmp_path / "state", token_file)
        service = OnboardService(config, usb_backend=rig.usb_backend)

        async def main() -> None:
            task = asyncio.create_task(service.run())
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not (
                service.slam_updates >= 5 and service.fpga.latest is not None
            ):
                assert not task.done(), task
                await asyncio.sleep(0.1)
            service.request_shutdown()
            await asyncio.wait_for(task, 30.0)

        asyncio.run(main())
    assert service.slam_updates >= 5
    assert service.fpga.latest is not None and len(service.fpga.latest.angles_rad) == 16
    assert service.fpga.health().counters["exchanges"] > 0
    assert rig.stats is not None and rig.stats.usb_requests > 0
