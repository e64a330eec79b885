"""onboard/config.py: the TOML file, environment overrides, and errors that name their key."""

from __future__ import annotations

from pathlib import Path

import pytest

from onboard.config import (
    ENV_PREFIX,
    STATE_DIRECTORY_ENV,
    OnboardConfig,
    config_from_mapping,
    load_config,
)
from onboard.errors import ConfigError


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "config.toml"
    path.write_text(text, encoding="utf-8")
    return path


def test_no_file_gives_the_defaults() -> None:
    assert load_config(None, env={}) == OnboardConfig()


def test_a_file_sets_only_what_it_names(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        '[service]\nlidar_stale_s = 0.8\n\n[devices.lidar]\nport = "/dev/ttyUSB3"\n'
        "[navigator]\nstart_yaw_deg = 90.0\n",
    )
    config = load_config(path, env={})
    assert config.service.lidar_stale_s == 0.8
    assert config.devices.lidar.port == "/dev/ttyUSB3"
    assert config.navigator.start_yaw_deg == 90.0
    assert config.service.imu_stale_s == OnboardConfig().service.imu_stale_s
    assert config.slam == OnboardConfig().slam


def test_environment_overrides_parse_toml_values_and_beat_the_file(tmp_path: Path) -> None:
    path = write(tmp_path, "[uplink]\nport = 9000\n")
    env = {
        f"{ENV_PREFIX}UPLINK__PORT": "9100",
        "snake_onboard__service__save_map_on_exit": "false",  # case-insensitive
        f"{ENV_PREFIX}SLAM__MAP_SIZE_M": "[20.0, 30.0]",
        f"{ENV_PREFIX}DEVICES__IMU__PORT": "/dev/ttyACM0",  # not TOML: taken as a string
        "UNRELATED": "1",
    }
    config = load_config(path, env=env)
    assert config.uplink.port == 9100
    assert config.service.save_map_on_exit is False
    assert tuple(config.slam.map_size_m) == (20.0, 30.0)
    assert config.devices.imu.port == "/dev/ttyACM0"


def test_the_systemd_state_directory_applies_unless_the_file_sets_one(tmp_path: Path) -> None:
    env = {STATE_DIRECTORY_ENV: "/var/lib/elsewhere"}
    assert load_config(None, env=env).service.state_directory == Path("/var/lib/elsewhere")
    path = write(tmp_path, '[service]\nstate_directory = "/srv/snake"\n')
    assert load_config(path, env=env).service.state_directory == Path("/srv/snake")


def test_every_problem_is_reported_with_its_key_path(tmp_path: Path) -> None:
    path = write(
        tmp_path,
        "[service]\ncontrol_rate_hz = 5000.0\nlidar_stale_s = -1\nspeed = 3\n"
        '[uplink]\nport = "eighty"\n[gait]\namplitude_deg = 95.0\n',
    )
    with pytest.raises(ConfigError) as err:
        load_config(path, env={})
    lines = str(err.value).splitlines()
    assert all(line.startswith(f"{path}: ") for line in lines)
    text = str(err.value)
    for key in ("service.control_rate_hz", "service.lidar_stale_s", "uplink.port", "gait"):
        assert f": {key}" in text, (key, text)
    assert f"{path}: service.speed: unknown key" in lines
    assert len(lines) >= 5


def test_an_environment_override_error_names_the_key() -> None:
    with pytest.raises(ConfigError, match=r"<env>: service.imu_stale_s: "):
        config_from_mapping({}, source="<env>", env={f"{ENV_PREFIX}SERVICE__IMU_STALE_S": "0"})


def test_unreadable_and_malformed_files_are_one_line_errors(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="cannot read"):
        load_config(tmp_path / "missing.toml", env={})
    bad = write(tmp_path, "[service\nlidar_stale_s = 1\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(bad, env={})


def test_the_configuration_is_frozen() -> None:
    config = OnboardConfig()
    with pytest.raises(ValueError):
        config.service.lidar_stale_s = 2.0  # type: ignore[misc]
