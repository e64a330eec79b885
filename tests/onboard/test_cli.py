"""snake-onboard's check-config and default-config (onboard/cli.py)."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from onboard.cli import EXIT_CONFIG, config_to_toml, main
from onboard.config import OnboardConfig, load_config


def test_default_config_prints_a_file_that_loads_as_the_defaults(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["default-config"]) == 0
    text = capsys.readouterr().out
    path = tmp_path / "defaults.toml"
    path.write_text(text, encoding="utf-8")
    assert load_config(path, env={}) == OnboardConfig()
    assert "[service]" in text and "[devices.lidar]" in text
    tomllib.loads(text)


def test_check_config_accepts_a_good_file(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    token = tmp_path / "token"
    token.write_text("t" * 32 + "\n", encoding="utf-8")
    token.chmod(0o600)
    path = tmp_path / "ok.toml"
    text = config_to_toml(OnboardConfig()).replace(
        'token_file = "/etc/snake-onboard/uplink.token"', f'token_file = "{token}"'
    )
    assert str(token) in text
    path.write_text(text, encoding="utf-8")
    assert main(["check-config", str(path)]) == 0
    assert capsys.readouterr().out.strip() == f"{path}: OK"


def test_check_config_prints_every_error_with_its_key_path_and_fails(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    for key in list(os.environ):
        if key.upper().startswith("SNAKE_ONBOARD"):
            monkeypatch.delenv(key)
    path = tmp_path / "bad.toml"
    path.write_text(
        '[service]\nbattery_cutoff_v = -2\nlink_loss_action = "panic"\n'
        "[planner]\nbogus = 1\n[devices.fpga]\nvendor_id = 70000\n",
        encoding="utf-8",
    )
    assert main(["check-config", str(path)]) == 1
    captured = capsys.readouterr()
    assert captured.out == ""
    lines = captured.err.strip().splitlines()
    assert len(lines) == 4, lines
    for key in (
        "service.battery_cutoff_v",
        "service.link_loss_action",
        "planner.bogus",
        "devices.fpga.vendor_id",
    ):
        assert any(line.startswith(f"{path}: {key}: ") for line in lines), (key, lines)
    assert "Traceback" not in captured.err


def test_check_config_on_a_missing_file_fails_in_one_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["check-config", str(tmp_path / "nope.toml")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "cannot read" in err[0]


def test_run_refuses_a_bad_configuration_before_starting(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[uplink]\nport = -1\n", encoding="utf-8")
    assert main(["run", "--config", str(path)]) == EXIT_CONFIG
    assert "uplink.port" in capsys.readouterr().err


@pytest.mark.parametrize("problem", ["token readable by others", "port taken"])
def test_run_fails_in_one_line_when_the_uplink_cannot_start(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], problem: str
) -> None:
    """Errors found once the service runs (inside its TaskGroup) read like a bad config."""
    import socket

    token = tmp_path / "token"
    token.write_text("t" * 32 + "\n", encoding="utf-8")
    token.chmod(0o644 if problem == "token readable by others" else 0o600)
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1] if problem == "port taken" else 0
        path = tmp_path / "config.toml"
        path.write_text(
            f'[service]\nstate_directory = "{tmp_path / "state"}"\n'
            f'[uplink]\nhost = "127.0.0.1"\nport = {port}\ntoken_file = "{token}"\n',
            encoding="utf-8",
        )
        expected_code = EXIT_CONFIG if problem == "token readable by others" else 1
        assert main(["run", "--config", str(path)]) == expected_code
    err = capsys.readouterr().err
    assert "Traceback" not in err
    if problem == "token readable by others":
        # refused at the configuration stage, before the service starts (check_files)
        lines = err.splitlines()
        assert lines == [line for line in lines if line.startswith(f"{path}: uplink.token_file")]
        assert len(lines) == 1 and "chmod 600" in lines[0], err
        return
    lines = [line for line in err.splitlines() if line.startswith("snake-onboard: ")]
    assert len(lines) == 1 and "address already in use" in lines[0].lower(), err


def test_the_installed_entry_point_exits_non_zero(tmp_path: Path) -> None:
    path = tmp_path / "bad.toml"
    path.write_text("[service]\ncontrol_rate_hz = 0\n", encoding="utf-8")
    proc = subprocess.run(
        [sys.executable, "-m", "onboard.cli", "check-config", str(path)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    assert proc.returncode == 1
    assert f"{path}: service.control_rate_hz: " in proc.stderr
