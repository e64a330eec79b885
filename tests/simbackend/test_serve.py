"""snake-sim serve's configuration: the robot's name, listen address, TLS, the overrides."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest

from onboard.config import OnboardConfig
from onboard.errors import ConfigError
from simbackend.cli import main
from simbackend.scenes import load_scene
from simbackend.serve import ServeOptions, serve_config, urls


@dataclass(frozen=True)
class Addresses:
    lidar_port: str = "/dev/pts/91"
    imu_port: str = "/dev/pts/92"
    usb_ids: tuple[int, int] = (0x1234, 0x5678)


def _config(tmp_path: Path, opts: ServeOptions, env: dict[str, str] | None = None) -> OnboardConfig:
    scene = load_scene("rooms")
    return serve_config(scene, Addresses(), opts, tmp_path / "state", tmp_path / "token", env or {})


def test_the_robot_is_named_after_the_scene_and_listens_as_asked(tmp_path: Path) -> None:
    config = _config(tmp_path, ServeOptions(host="0.0.0.0", port=9001))
    assert config.robot_name == "sim-rooms"
    assert (config.uplink.host, config.uplink.port) == ("0.0.0.0", 9001)
    assert config.devices.lidar.port == "/dev/pts/91"
    assert config.uplink.ping_interval_s is None and config.uplink.open_timeout_s == 10.0
    assert config.uplink.tls_cert_file is None
    assert urls(config, 9001) == ("ws://127.0.0.1:9001/", "http://127.0.0.1:9001/")


def test_tls_files_turn_the_urls_secure(tmp_path: Path) -> None:
    opts = ServeOptions(tls_cert_file=tmp_path / "c.pem", tls_key_file=tmp_path / "k.pem")
    config = _config(tmp_path, opts)
    assert config.uplink.tls_cert_file == tmp_path / "c.pem"
    assert urls(config, 8765) == ("wss://127.0.0.1:8765/", "https://127.0.0.1:8765/")


def test_snake_onboard_overrides_apply_last(tmp_path: Path) -> None:
    env = {
        "SNAKE_ONBOARD__UPLINK__POSE_RATE_HZ": "5",
        "SNAKE_ONBOARD__SERVICE__LINK_LOSS_TIMEOUT_S": "3.5",
        "SNAKE_ONBOARD__UPLINK__PORT": "9100",
        "UNRELATED": "x",
    }
    config = _config(tmp_path, ServeOptions(port=9001), env)
    assert config.uplink.pose_rate_hz == 5.0
    assert config.service.link_loss_timeout_s == 3.5
    assert config.uplink.port == 9100
    with pytest.raises(ConfigError, match="pose_rate_hz"):
        _config(tmp_path, ServeOptions(), {"SNAKE_ONBOARD__UPLINK__POSE_RATE_HZ": "-1"})


def test_bad_arguments_are_one_line_errors(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["serve", "no-such-scene"]) == 2
    assert main(["serve", "open", "--tls-cert", "c.pem"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("snake-sim: ") for line in err)
