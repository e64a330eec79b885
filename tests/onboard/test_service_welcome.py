"""What the service's uplink announces in ``welcome``: the robot's name and its link loss."""

from __future__ import annotations

from pathlib import Path

from onboard.config import config_from_mapping
from onboard.service import OnboardService


def _service(tmp_path: Path, **sections: object) -> OnboardService:
    data = {"service": {"state_directory": str(tmp_path)}, **sections}
    return OnboardService(config_from_mapping(data, env={}))


def test_welcome_names_the_robot_from_its_config(tmp_path: Path) -> None:
    assert _service(tmp_path).uplink.params.robot_name == "snake"
    assert _service(tmp_path, robot_name="sim-rooms").uplink.params.robot_name == "sim-rooms"
    named = _service(tmp_path, robot_name="a", uplink={"robot_name": "b"})
    assert named.uplink.params.robot_name == "b"  # the uplink's own setting wins


def test_welcome_announces_the_link_loss_timeout_only_when_the_robot_stops(
    tmp_path: Path,
) -> None:
    svc = _service(tmp_path)
    assert svc.uplink.link_loss_timeout_s == 10.0
    svc = _service(
        tmp_path,
        service={
            "state_directory": str(tmp_path),
            "link_loss_timeout_s": 4.0,
            "link_loss_action": "continue",
        },
    )
    assert svc.uplink.link_loss_timeout_s is None
