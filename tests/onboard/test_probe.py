"""``snake-onboard probe`` against the emulated devices: each device's report, and the one-line
reason of each device that does not answer (missing port, no answer, wrong device)."""

from __future__ import annotations

import asyncio
import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from onboard import cli
from onboard.config import DevicesConfig
from onboard.drivers import FpgaParams, ImuParams, LidarParams
from onboard.probe import DeviceReport, format_report, probe_devices
from simbackend.remote import RigProcess
from simbackend.rig import SimRig

TIMEOUT_S = 5.0  # simulated seconds (every device answers well within it)


@pytest.fixture
def rig() -> Iterator[SimRig]:
    with SimRig("open", seed=5) as r:
        yield r


def _devices(rig: SimRig | RigProcess, **changes: object) -> DevicesConfig:
    vid, pid = rig.usb_ids
    lidar = LidarParams(port=str(rig.lidar_port), reset_settle_s=0.3)
    imu = ImuParams(port=str(rig.imu_port))
    fpga = FpgaParams(vendor_id=vid, product_id=pid)
    base = DevicesConfig(lidar=lidar, imu=imu, fpga=fpga)
    return base.model_copy(update=changes)


def _probe(rig: SimRig, devices: DevicesConfig) -> list[DeviceReport]:
    reports = rig.run(probe_devices(devices, TIMEOUT_S, usb_backend=rig.usb_backend))
    print("".join(format_report(r) for r in reports))  # what the lab sees (pytest -s)
    return reports


def test_probe_reports_every_emulated_device(rig: SimRig) -> None:
    lidar, imu, fpga = _probe(rig, _devices(rig))
    assert all(r.ok for r in (lidar, imu, fpga)), (lidar, imu, fpga)
    assert lidar.lines[0].startswith("RPLIDAR A3 (model 0x31), firmware 1.29, hardware 6")
    assert lidar.lines[1] == "health GOOD (code 0x0000)"
    beams = int(lidar.lines[2].split(": ")[1].split()[0])
    # the A3's typical mode: 15.87 kHz, 1587 beams at 10 Hz (the rotor jitters by 0.5 %)
    assert lidar.lines[2].startswith("Sensitivity scan (15.9 kHz): ")
    assert 1560 <= beams <= 1615 and lidar.lines[2].endswith(" Hz")
    rate_hz = float(lidar.lines[2].rsplit(", ", 1)[1].split()[0])
    assert rate_hz == pytest.approx(10.0, abs=0.2)  # one revolution's rotor speed, 0.5 % sigma
    assert lidar.lines[3] == (
        "scan modes: 0 Standard 4.0 kHz 25 m, 1 Express 7.9 kHz 25 m, 2 Boost 15.9 kHz 25 m, "
        "3 Sensitivity 15.9 kHz 25 m (typical), 4 Stability 10.0 kHz 25 m; motor by pwm"
    )
    baud, rate, content = imu.lines[0].split(", ")[:3]
    assert baud == "115200 baud" and 195 <= int(rate.split()[0]) <= 205  # 200 Hz, 240 Hz steps
    # the rig's unit starts factory-fresh: the probe's frames include the driver's search at
    # 10 Hz and 0x51-0x54 before the configuration, so they are a few more than 3 a sample
    assert 3.0 <= float(content.split()[0]) < 4.0
    assert imu.lines[1] == "set to 200 Hz, frames acc+gyro+angle, firmware version 0x2E0C"
    assert len(imu.lines) == 2 + 3 and all("roll" in line for line in imu.lines[2:])
    assert fpga.lines[0] == "firmware 1.0, protocol version 2, 16 joints"
    assert fpga.lines[1].startswith("faults none set, status none set, battery 8.")
    # The probe leaves the robot as the service does: the FPGA holds its posture.
    assert rig.fpga.holding and not rig.fpga.estop


def test_a_missing_serial_port_is_one_line(rig: SimRig, tmp_path: Path) -> None:
    gone = str(tmp_path / "snake-lidar")
    lidar, imu, fpga = _probe(rig, _devices(rig, lidar=LidarParams(port=gone)))
    assert not lidar.ok and imu.ok and fpga.ok
    assert format_report(lidar) == (
        f"lidar {gone}: no such port {gone} (plugged in? udev rule installed?)\n"
    )


def test_a_missing_usb_device_is_one_line(rig: SimRig) -> None:
    lidar, imu, fpga = _probe(rig, _devices(rig, fpga=FpgaParams(product_id=0x0002)))
    assert lidar.ok and imu.ok and not fpga.ok
    assert format_report(fpga) == "fpga USB 1209:0002: unplugged: no USB device 1209:0002\n"


def test_devices_that_do_not_answer(rig: SimRig) -> None:
    """Unplugged after opening, the IMU goes silent; a LiDAR that never answers stalls."""
    rig.faults.imu.drop_bytes(probability=1.0)
    rig.faults.lidar.drop_bytes(probability=1.0)
    lidar, imu, fpga = _probe(rig, _devices(rig))
    assert fpga.ok
    assert lidar.reason == "stalled: no answer to GET_HEALTH within 1.0 s"
    assert imu.reason is not None and imu.reason.startswith("stalled")
    for report in (lidar, imu):
        assert format_report(report).count("\n") == 1


def test_wrong_devices_on_swapped_ports(rig: SimRig) -> None:
    """The LiDAR's port holds the IMU and the other way round; the FPGA has 12 joints."""
    devices = _devices(
        rig,
        lidar=LidarParams(port=str(rig.imu_port), reset_settle_s=0.3),
        imu=ImuParams(port=str(rig.lidar_port)),
        fpga=FpgaParams(vendor_id=rig.usb_ids[0], product_id=rig.usb_ids[1], joint_count=12),
    )
    lidar, imu, fpga = _probe(rig, devices)
    assert not (lidar.ok or imu.ok or fpga.ok)
    assert lidar.reason == "stalled: no answer to GET_HEALTH within 1.0 s"
    assert imu.reason is not None and imu.reason.startswith("stalled")
    assert fpga.reason == (
        "device_error: FPGA reports 16 joints, the robot has 12: refusing to drive it"
    )


def test_the_command_exits_1_with_one_line_per_missing_device(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """On the ordinary asyncio loop, with the robot's own libusb: nothing is wired."""
    config = tmp_path / "config.toml"
    config.write_text(
        "[devices.lidar]\n"
        f'port = "{tmp_path / "lidar"}"\n'
        "[devices.imu]\n"
        f'port = "{tmp_path / "imu"}"\n'
        "[devices.fpga]\n"
        "product_id = 0x7ff0\n"  # no such device on a CI machine
    )
    assert cli.main(["probe", "--config", str(config), "--timeout", "5"]) == 1
    out, err = capsys.readouterr()
    assert out == ""
    lines = err.splitlines()
    assert len(lines) == 3, err
    assert lines[0] == (
        f"snake-onboard probe: lidar {tmp_path / 'lidar'}: no such port {tmp_path / 'lidar'} "
        "(plugged in? udev rule installed?)"
    )
    assert lines[1].startswith(f"snake-onboard probe: imu {tmp_path / 'imu'}: no such port")
    assert lines[2].startswith("snake-onboard probe: fpga USB 1209:7ff0: ")


def test_the_command_rejects_a_bad_config(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    config = tmp_path / "config.toml"
    config.write_text("[devices.fpga]\njoint_count = 0\n")
    assert cli.main(["probe", "--config", str(config)]) == 1
    assert "joint_count" in capsys.readouterr().err


@pytest.mark.skipif(not os.path.exists("/dev/ptmx"), reason="needs ptys")
def test_probe_on_a_wall_clock_loop_against_the_rig_in_its_own_process() -> None:
    """The probe needs no simulated loop: asyncio's own, the rig paced to the wall clock."""
    with RigProcess("open", seed=2) as rig:
        devices = _devices(rig)
        reports = asyncio.run(probe_devices(devices, 20.0, usb_backend=rig.usb_backend))
    assert [r.ok for r in reports] == [True, True, True], reports
    assert reports[2].lines[0] == "firmware 1.0, protocol version 2, 16 joints"
