"""hostlink.watch.format_status: what `snake-host status` and `watch` print."""

from __future__ import annotations

from hostlink.watch import format_status
from protocol.uplink import Pose, RobotMode, Status


def test_status_lines_show_devices_and_a_tracked_target() -> None:
    status = Status(
        stamp_s=1.0,
        mode=RobotMode.FOLLOWING,
        devices={"lidar": "running", "imu": "stalled", "fpga": "running"},
        target=(2.5, -1.25),
    )
    lines = format_status(status, Pose(stamp_s=1.0, x_m=0.0, y_m=0.0, yaw_rad=0.0), None)
    assert "devices   lidar running, imu stalled, fpga running" in lines
    assert "target    (2.50, -1.25) m" in lines
    plain = format_status(Status(stamp_s=1.0, mode=RobotMode.IDLE), None, None)
    assert "devices   -" in plain
    assert not any(line.startswith("target") for line in plain)
