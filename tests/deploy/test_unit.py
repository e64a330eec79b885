"""deploy/snake-onboard.service: what DESIGN §10 asks of it, and `systemd-analyze verify` clean."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from onboard.cli import EXIT_CONFIG
from onboard.config import DEFAULT_CONFIG_PATH, STATE_DIRECTORY_ENV, ServiceConfig, load_config

UNIT = Path(__file__).resolve().parents[2] / "deploy" / "snake-onboard.service"


def directives() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for raw in UNIT.read_text(encoding="utf-8").splitlines():
        line = raw.strip()
        if not line or line.startswith(("#", "[")):
            continue
        key, _, value = line.partition("=")
        out.setdefault(key, []).append(value)
    return out


def test_the_unit_is_a_notify_service_with_a_watchdog() -> None:
    d = directives()
    assert d["Type"] == ["notify"]
    assert d["WatchdogSec"] and d["NotifyAccess"] == ["main"]
    assert d["ExecStart"][0].endswith(f"snake-onboard run --config {DEFAULT_CONFIG_PATH}")
    assert d["Restart"] == ["on-failure"]
    # a refused configuration is not restarted in a loop
    assert d["RestartPreventExitStatus"] == [str(EXIT_CONFIG)]


def test_hardening_still_allows_serial_and_usb() -> None:
    d = directives()
    assert "PrivateDevices" not in d, "PrivateDevices=yes hides the serial ports"
    assert d["DevicePolicy"] == ["closed"]
    assert {"char-ttyUSB rw", "char-ttyACM rw", "char-usb_device rw"} <= set(d["DeviceAllow"])
    assert set(d["SupplementaryGroups"][0].split()) >= {"dialout", "plugdev"}
    assert d["ProtectSystem"] == ["strict"]


def test_the_unit_lets_the_deployed_config_take_its_realtime_priority() -> None:
    """An unprivileged user may take SCHED_FIFO up to RLIMIT_RTPRIO (onboard.scheduling)."""
    d = directives()
    example = load_config(UNIT.parent / "config.example.toml", env={})
    priority = example.service.realtime_priority
    assert priority is not None, "the deployed config runs the control loop at SCHED_FIFO"
    assert d["RestrictRealtime"] == ["no"]
    assert int(d["LimitRTPRIO"][0]) >= priority
    assert "CPUSchedulingPolicy" not in d, "a unit-wide policy would raise the workers too"


def test_the_state_directory_matches_the_configuration() -> None:
    d = directives()
    assert d["StateDirectory"] == ["snake-onboard"]
    env = dict(e.split("=", 1) for e in d["Environment"])
    assert env[STATE_DIRECTORY_ENV] == "/var/lib/snake-onboard"
    assert str(ServiceConfig().state_directory) == "/var/lib/snake-onboard"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_analyze_verify_is_clean(tmp_path: Path) -> None:
    # The unit names the robot's install path; point it at this checkout's entry point so
    # verify can check the command too (nothing else is changed).
    exe = Path(sys.executable).with_name("snake-onboard")
    if not exe.exists():
        pytest.skip("snake-onboard entry point not installed in this environment")
    text = UNIT.read_text(encoding="utf-8").replace(
        "/opt/snake-onboard/venv/bin/snake-onboard", str(exe)
    )
    unit = tmp_path / UNIT.name
    unit.write_text(text, encoding="utf-8")
    proc = subprocess.run(
        ["systemd-analyze", "verify", str(unit)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    complaints = [line for line in (proc.stdout + proc.stderr).splitlines() if UNIT.name in line]
    assert proc.returncode == 0 and not complaints, proc.stdout + proc.stderr


#: The exposure the unit must not exceed (issue 26); deploy/README.md gives the current figure.
MAX_EXPOSURE = 2.0


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_the_unit_exposure_score_is_at_most_two() -> None:
    proc = subprocess.run(
        ["systemd-analyze", "security", "--offline=true", "--no-pager", str(UNIT)],
        capture_output=True,
        text=True,
        timeout=60,
        check=False,
    )
    match = re.search(r"Overall exposure level for \S+: (\d+(?:\.\d+)?)", proc.stdout)
    assert match, proc.stdout + proc.stderr
    assert float(match.group(1)) <= MAX_EXPOSURE, proc.stdout


def test_the_system_call_filter_keeps_the_realtime_control_loop() -> None:
    """onboard.scheduling calls sched_setscheduler (SCHED_FIFO for the loop, SCHED_OTHER for
    the workers): the filter drops @resources but allows that call back, after the deny line."""
    d = directives()
    filters = d["SystemCallFilter"]
    assert filters[0] == "@system-service"
    deny = next(i for i, f in enumerate(filters) if f.startswith("~"))
    assert "@resources" in filters[deny].split()
    assert any("sched_setscheduler" in f.split() for f in filters[deny + 1 :])
    assert d["SystemCallErrorNumber"] == ["EPERM"], "a refused call must not kill the service"
    assert "PrivateUsers" not in d, "PrivateUsers hides the dialout and plugdev groups"
    assert d["UMask"] == ["0077"]
