"""The systemd notify protocol (onboard/sdnotify.py) against real AF_UNIX datagram sockets."""

from __future__ import annotations

import os
import socket
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from onboard.sdnotify import SENT_KEPT, Notifier, watchdog_interval_s


@pytest.fixture
def notify_socket(tmp_path: Path) -> Iterator[tuple[socket.socket, str]]:
    path = tmp_path / "notify"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind(str(path))
        sock.settimeout(1.0)
        yield sock, str(path)


def test_every_message_is_one_datagram_of_newline_separated_fields(
    notify_socket: tuple[socket.socket, str],
) -> None:
    sock, address = notify_socket
    n = Notifier(address)
    assert n.enabled
    assert n.ready("lidar running, imu running, fpga unplugged")
    assert sock.recv(4096) == b"READY=1\nSTATUS=lidar running, imu running, fpga unplugged"
    assert n.watchdog()
    assert sock.recv(4096) == b"WATCHDOG=1"
    assert n.status("fpga running")
    assert sock.recv(4096) == b"STATUS=fpga running"
    assert n.stopping()
    assert sock.recv(4096) == b"STOPPING=1\nSTATUS=stopping"
    assert list(n.sent) == [
        "READY=1\nSTATUS=lidar running, imu running, fpga unplugged",
        "WATCHDOG=1",
        "STATUS=fpga running",
        "STOPPING=1\nSTATUS=stopping",
    ]
    assert n.errors == 0


def test_a_service_running_for_days_keeps_only_the_last_messages(
    notify_socket: tuple[socket.socket, str],
) -> None:
    """One WATCHDOG=1 a second for as long as the robot runs: the record is bounded."""
    sock, address = notify_socket
    n = Notifier(address)
    for k in range(SENT_KEPT * 3):
        assert n.status(f"tick {k}")
        sock.recv(64)
    assert n.count == SENT_KEPT * 3
    assert list(n.sent) == [f"STATUS=tick {k}" for k in range(SENT_KEPT * 2, SENT_KEPT * 3)]


def test_an_abstract_address_starts_with_at() -> None:
    name = f"snake-test-{uuid.uuid4().hex}"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as sock:
        sock.bind("\0" + name)
        sock.settimeout(1.0)
        assert Notifier("@" + name).watchdog()
        assert sock.recv(64) == b"WATCHDOG=1"


def test_the_address_comes_from_notify_socket(
    notify_socket: tuple[socket.socket, str], monkeypatch: pytest.MonkeyPatch
) -> None:
    sock, address = notify_socket
    monkeypatch.setenv("NOTIFY_SOCKET", address)
    assert Notifier().ready("ok")
    assert sock.recv(64) == b"READY=1\nSTATUS=ok"


def test_without_notify_socket_every_call_is_a_no_op(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("NOTIFY_SOCKET", raising=False)
    n = Notifier()
    assert not n.enabled
    assert not n.ready("x") and not n.watchdog() and not n.stopping()
    assert not n.sent and n.count == 0 and n.errors == 0


def test_a_vanished_socket_is_counted_never_raised(tmp_path: Path) -> None:
    n = Notifier(str(tmp_path / "nobody-listens"))
    assert not n.watchdog()
    assert not n.ready("x")
    assert n.errors == 2 and not n.sent and n.count == 0


def test_watchdog_interval_is_half_of_watchdog_usec(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "2000000")
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    assert watchdog_interval_s() == pytest.approx(1.0)
    monkeypatch.delenv("WATCHDOG_PID")
    assert watchdog_interval_s() == pytest.approx(1.0)  # no PID: meant for us
    monkeypatch.setenv("WATCHDOG_USEC", "100")
    assert watchdog_interval_s() == pytest.approx(0.01)  # floored at 10 ms


@pytest.mark.parametrize(
    ("usec", "pid"), [(None, None), ("", None), ("soon", None), ("2000000", str(os.getpid() + 1))]
)
def test_no_watchdog_when_not_asked_or_asked_of_another_process(
    monkeypatch: pytest.MonkeyPatch, usec: str | None, pid: str | None
) -> None:
    for key, value in (("WATCHDOG_USEC", usec), ("WATCHDOG_PID", pid)):
        if value is None:
            monkeypatch.delenv(key, raising=False)
        else:
            monkeypatch.setenv(key, value)
    assert watchdog_interval_s() is None
