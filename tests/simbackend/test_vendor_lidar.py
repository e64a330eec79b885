"""Third-party RPLIDAR code against the emulated LiDAR, as a new user would point it at a real
unit: Slamtec's own SDK (through ``pyrplidarsdk``), ``pyrplidar`` and ``rplidar`` (PyPI).

These peers block in their own reads (the SDK in C++ threads that hold the GIL), so the
emulator runs in a child process stepped by the wall clock, on its paced pty, with a fixed
scene (a 6 m x 4 m room). Assertions are on what the peers decode, never on durations; the
timeouts only bound a broken run.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import multiprocessing.connection
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from tests.simbackend.test_devices_support import FloatArray

ROOM = (0.7, -0.4, 3.0, 2.0)  # the LiDAR at (0.7, -0.4) in a room of half-sizes 3 m x 2 m


def room(ccw: FloatArray, time_s: float = 0.0) -> FloatArray:
    """Range (m) to the room's walls at counter-clockwise angle ``ccw``."""
    del time_s
    x0, y0, hx, hy = ROOM
    c, s = np.cos(ccw), np.sin(ccw)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (hx - x0) / c, (-hx - x0) / c)
        ty = np.where(s > 0, (hy - y0) / s, (-hy - y0) / s)
    return np.asarray(np.minimum(np.abs(tx), np.abs(ty)))


def median_error_m(angles_cw_deg: FloatArray, ranges_m: FloatArray) -> float:
    """Median |range - room| of returns at clockwise device angles in degrees."""
    ok = np.isfinite(ranges_m) & (ranges_m > 0)
    expected = room(np.mod(-np.radians(angles_cw_deg[ok]), 2 * math.pi))
    return float(np.median(np.abs(ranges_m[ok] - expected)))


def _device(conn: multiprocessing.connection.Connection, stop: object, profile: str) -> None:
    from simbackend.devices.lidar import LidarEmulator, LidarEmuParams
    from tests.simbackend.test_devices_support import FakeLidarCaster

    emu = LidarEmulator(
        FakeLidarCaster(room), LidarEmuParams(profile=profile), rng=np.random.default_rng(1)
    )
    conn.send(emu.port)
    t0 = time.monotonic()
    while not stop.is_set():  # type: ignore[attr-defined]
        emu.on_step(time.monotonic() - t0)
        time.sleep(0.002)
    conn.send([(r.command, r.payload) for r in emu.requests])
    emu.close()


@dataclass
class Device:
    port: str
    _conn: multiprocessing.connection.Connection
    _stop: object
    _proc: mp.process.BaseProcess

    def requests(self) -> list[tuple[int, bytes]]:
        """Stop the device; the requests it received, in order."""
        self._stop.set()  # type: ignore[attr-defined]
        out: list[tuple[int, bytes]] = self._conn.recv()
        self._proc.join(timeout=10)
        return out


def _start(profile: str) -> Iterator[Device]:
    ctx = mp.get_context("fork")
    parent, child = ctx.Pipe()
    stop = ctx.Event()
    proc = ctx.Process(target=_device, args=(child, stop, profile), daemon=True)
    proc.start()
    try:
        if not parent.poll(30):
            raise RuntimeError("the emulated LiDAR did not start")
        yield Device(parent.recv(), parent, stop, proc)
    finally:
        stop.set()
        proc.join(timeout=10)
        if proc.is_alive():
            proc.kill()


@pytest.fixture
def a3() -> Iterator[Device]:
    yield from _start("A3")


@pytest.fixture
def a1() -> Iterator[Device]:
    yield from _start("A1")


def _sdk() -> object:
    return pytest.importorskip(
        "pyrplidarsdk", reason="pyrplidarsdk (Slamtec's SDK) has no wheel for this platform"
    )


def _sdk_scans(module: object, port: str, baud: int, count: int) -> list[tuple[FloatArray, ...]]:
    drv = module.RplidarDriver(port=port, baudrate=baud)  # type: ignore[attr-defined]
    assert drv.connect()
    info = drv.get_device_info()
    health = drv.get_health()
    assert info is not None and health is not None and health.error_code == 0
    assert drv.start_scan()
    scans: list[tuple[FloatArray, ...]] = []
    end = time.monotonic() + 30.0
    while len(scans) < count and time.monotonic() < end:
        data = drv.get_scan_data()
        if data:
            angles, ranges, quality = (np.asarray(x, dtype=np.float64) for x in data)
            scans.append((angles, ranges, quality))
    drv.stop_scan()
    drv.disconnect()
    return scans


def test_slamtec_sdk_starts_the_typical_mode_and_reads_the_room(a3: Device) -> None:
    """The SDK's startScan(typical): it asks the typical mode and that mode's entries (µs per
    sample, max distance, answer type, name), the reference PWM, sets it and starts
    EXPRESS_SCAN 3 (Sensitivity); 10+ revolutions of ~1587 beams match the room."""
    sdk = _sdk()
    scans = _sdk_scans(sdk, a3.port, 256000, 12)
    requests = a3.requests()
    assert len(scans) >= 10
    for angles_rad, ranges_m, quality in scans[1:]:
        assert 1550 <= angles_rad.size <= 1620
        assert np.all(quality == 188)  # the SDK's quality of an ultra-capsule return
        # the SDK's angles are the device's (clockwise), in radians
        assert median_error_m(np.degrees(angles_rad), ranges_m) < 0.01
    conf = [payload for cmd, payload in requests if cmd == 0x84]
    assert struct.pack("<I", 0x7C) in conf  # typical mode
    for entry in (0x71, 0x74, 0x75, 0x7F):  # the typical mode's entries
        assert struct.pack("<IH", entry, 3) in conf
    assert (0xFF, bytes(4)) in requests  # GET_ACC_BOARD_FLAG at connect
    assert (0xF0, struct.pack("<H", 660)) in requests  # the device's reference PWM
    assert (0x82, bytes((3, 0, 0, 0, 0))) in requests


def test_slamtec_sdk_on_the_older_unit_uses_its_legacy_path(a1: Device) -> None:
    """Firmware 1.20: the SDK reads no mode table; its typical mode is legacy express."""
    sdk = _sdk()
    scans = _sdk_scans(sdk, a1.port, 115200, 6)
    requests = a1.requests()
    assert len(scans) >= 5
    for angles_rad, ranges_m, _ in scans[1:]:
        assert 380 <= angles_rad.size <= 420
        assert median_error_m(np.degrees(angles_rad), ranges_m) < 0.01
    # no mode table, no adapter flag (an A1 is not asked); only the SDK's motor start asks
    # the reference PWM, which the unit ignores (the SDK then uses its default)
    assert [payload for cmd, payload in requests if cmd == 0x84] == [struct.pack("<I", 0x01)]
    assert all(cmd != 0xFF for cmd, _ in requests)
    assert (0x82, bytes(5)) in requests


def _revolutions_from(
    measurements: Iterator[tuple[bool, float, float]], count: int
) -> list[tuple[FloatArray, FloatArray]]:
    """Group (start flag, angle °, distance mm) into ``count`` complete revolutions."""
    revs: list[tuple[FloatArray, FloatArray]] = []
    current: list[tuple[float, float]] | None = None
    for start, angle, distance in measurements:
        if start:
            if current:
                a, d = np.array(current).T
                revs.append((a, d / 1000.0))
                if len(revs) == count:
                    break
            current = []
        if current is not None:
            current.append((angle, distance))
    return revs


def test_pyrplidar_lists_the_modes_and_reads_each_scan_type(a3: Device) -> None:
    pyrplidar = pytest.importorskip("pyrplidar", reason="pyrplidar is not installed")
    lidar = pyrplidar.PyRPlidar()
    lidar.connect(port=a3.port, baudrate=256000, timeout=3)
    try:
        info = lidar.get_info()
        assert (info.model, info.firmware_major, info.firmware_minor) == (0x31, 1, 29)
        assert lidar.get_health().status == 0
        assert lidar.get_scan_mode_typical() == 3
        modes = lidar.get_scan_modes()
        assert [(m.name, m.us_per_sample / 256, m.ans_type) for m in modes] == [
            ("Standard", 250.0, 0x81),
            ("Express", 126.0, 0x82),
            ("Boost", 63.0, 0x84),
            ("Sensitivity", 63.0, 0x84),
            ("Stability", 100.0, 0x84),
        ]
        assert all(m.max_distance / 256 == 25.0 for m in modes)
        # (its set_motor_pwm first clears DTR, which a pty refuses: send the command alone)
        lidar.send_command(pyrplidar.RPLIDAR_CMD_SET_MOTOR_PWM, struct.pack("<H", 660))
        results = {}
        for mode, beams in ((3, 1587), (1, 794), (None, 400)):
            lidar.stop()
            time.sleep(0.05)
            lidar.lidar_serial._serial.reset_input_buffer()
            scan = lidar.start_scan() if mode is None else lidar.start_scan_express(mode)
            revs = _revolutions_from(((m.start_flag, m.angle, m.distance) for m in scan()), count=4)
            results[mode] = revs
            for angles, ranges in revs[1:]:
                assert abs(angles.size - beams) <= 0.02 * beams
                assert median_error_m(angles, ranges) < 0.01
        lidar.stop()
    finally:
        lidar.disconnect()
    assert len(results) == 3


def test_rplidar_reads_standard_scans(a3: Device) -> None:
    rplidar_pkg = pytest.importorskip("rplidar", reason="rplidar is not installed")

    class PtyRPLidar(rplidar_pkg.RPLidar):  # type: ignore[misc,name-defined]
        """rplidar's own motor control, minus the DTR line a pty does not have (its
        start_motor sets DTR for an A1, then sends SET_MOTOR_PWM for an A2/A3)."""

        def start_motor(self) -> None:
            self.set_pwm(660)
            self.motor_running = True

        def stop_motor(self) -> None:
            self.set_pwm(0)
            self.motor_running = False

    lidar = PtyRPLidar(a3.port, baudrate=256000, timeout=3)
    try:
        info = lidar.get_info()
        assert info["model"] == 0x31 and info["firmware"] == (1, 29)
        assert lidar.get_health() == ("Good", 0)
        scans = []
        for scan in lidar.iter_scans(max_buf_meas=0):
            scans.append(np.array(scan, dtype=np.float64))
            if len(scans) == 4:
                break
        lidar.stop()
    finally:
        lidar.disconnect()
    for scan in scans[1:]:
        quality, angles, distances = scan.T
        assert np.all(quality > 0)
        assert 380 <= angles.size <= 410
        assert median_error_m(angles, distances / 1000.0) < 0.01
