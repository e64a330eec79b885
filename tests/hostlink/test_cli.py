"""snake-host main([...]) against a real UplinkServer running in a background thread."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from hostlink.cli import main
from onboard.datatypes import OccupancyView
from protocol import uplink as u
from protocol.mapfile import decode_map, decode_yaml
from tests.hostlink.robotfake import FakeRobot, Running, running_server, write_token


class ThreadedServer:
    """The server on its own event loop in a thread, publishing a little telemetry."""

    def __init__(self, token_file: Path) -> None:
        self.robot = FakeRobot()
        self._token_file = token_file
        self._ready = threading.Event()
        self._loop = asyncio.new_event_loop()
        self._stop: asyncio.Event | None = None
        self.run: Running | None = None
        self._thread = threading.Thread(target=self._main, daemon=True)
        self._thread.start()
        assert self._ready.wait(10.0)

    def _main(self) -> None:
        self._loop.run_until_complete(self._serve())

    async def _serve(self) -> None:
        self._stop = asyncio.Event()
        async with running_server(self._token_file, self.robot, map_rate_hz=10.0) as run:
            self.run = run
            cells = np.full((30, 40), -1, dtype=np.int8)
            cells[5:25, 5:35] = 0
            cells[10, 10:20] = 100
            run.server.publish_map(OccupancyView(cells=cells, resolution_m=0.05, origin_x_m=-1.0))
            run.server.publish(u.PathMessage(stamp_s=0.0, waypoints=[(0, 0), (0.5, 0.3)],
                                             curve=[(0, 0), (0.25, 0.2), (0.5, 0.3)]))  # fmt: skip
            self._ready.set()
            loop = asyncio.get_running_loop()
            while not self._stop.is_set():
                now = loop.time()
                status = u.Status(stamp_s=now, mode=u.RobotMode.TRACKING, battery_v=11.9,
                                  speed_mps=0.03, cross_track_m=0.02)  # fmt: skip
                run.server.publish(status)
                run.server.publish(u.Pose(stamp_s=now, x_m=0.5, y_m=0.3, yaw_rad=0.2))
                await asyncio.sleep(0.05)

    def call(self, fn: Callable[[], None]) -> None:
        self._loop.call_soon_threadsafe(fn)

    def close(self) -> None:
        assert self._stop is not None
        self._loop.call_soon_threadsafe(self._stop.set)
        self._thread.join(10.0)
        self._loop.close()

    @property
    def url(self) -> str:
        assert self.run is not None
        return self.run.url


@pytest.fixture
def token_file(tmp_path: Path) -> Path:
    return write_token(tmp_path)


@pytest.fixture
def robot(token_file: Path) -> Iterator[ThreadedServer]:
    server = ThreadedServer(token_file)
    yield server
    server.close()


def _cli(robot: ThreadedServer, token_file: Path, *args: str) -> list[str]:
    return ["--url", robot.url, "--token-file", str(token_file), "--timeout", "5", *args]


def test_status(
    robot: ThreadedServer, token_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_cli(robot, token_file, "status")) == 0
    out = capsys.readouterr().out
    assert "mode      tracking" in out
    assert "battery   11.90 V" in out
    assert "xtrack    2.0 cm" in out


def test_commands(
    robot: ThreadedServer, token_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_cli(robot, token_file, "goal", "1", "2", "--yaw", "90")) == 0
    assert main(_cli(robot, token_file, "follow")) == 0
    assert main(_cli(robot, token_file, "stop")) == 0
    assert main(_cli(robot, token_file, "estop")) == 0
    assert main(_cli(robot, token_file, "gait", "--amplitude-deg", "30", "--temporal-freq", "2",
                     "--spatial-freq", "0.785")) == 0  # fmt: skip
    assert main(_cli(robot, token_file, "steering", "--kp", "0.1", "--kd", "0.02")) == 0
    assert main(_cli(robot, token_file, "release")) == 0
    out = capsys.readouterr().out
    assert "goal (1, 2) accepted" in out and "E-STOP sent" in out
    names = [name for name, _ in robot.robot.commands]
    assert names == ["set_goal", "set_mode", "stop", "estop", "set_gait", "set_steering"]


def test_refusal_is_one_line(
    robot: ThreadedServer, token_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_cli(robot, token_file, "gait", "--amplitude-deg", "50")) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("snake-host: error: invalid_parameter") and "\n" not in err
    assert main(_cli(robot, token_file, "gait", "--amplitude-deg", "70")) == 1
    assert "amplitude_deg" in capsys.readouterr().err


def test_goal_wait_until_arrival(
    robot: ThreadedServer, token_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def arrive() -> None:
        assert robot.run is not None
        robot.run.server.publish(
            u.Event(stamp_s=1.0, kind=u.EventKind.GOAL_REACHED, message="at goal")
        )

    timer = threading.Timer(0.5, lambda: robot.call(arrive))
    timer.start()
    assert main(_cli(robot, token_file, "goal", "0.5", "0.3", "--wait")) == 0
    out = capsys.readouterr().out
    assert "goal_reached" in out and "m to go" in out


def test_map_save_and_show(
    robot: ThreadedServer, token_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    yaml_path = tmp_path / "lab.yaml"
    assert main(_cli(robot, token_file, "map", "save", str(yaml_path))) == 0
    meta = decode_yaml(yaml_path.read_text())
    assert meta.image == "lab.pgm" and meta.resolution_m == 0.05 and meta.free_thresh == 0.196
    cells = decode_map((tmp_path / "lab.pgm").read_bytes(), meta)
    assert cells.shape == (30, 40)
    assert cells[10, 15] == 100 and cells[20, 20] == 0 and cells[0, 0] == -1
    png = tmp_path / "lab.png"
    assert main(_cli(robot, token_file, "map", "show", str(png))) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_watch_and_record(
    robot: ThreadedServer, token_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(_cli(robot, token_file, "watch", "--duration", "0.6", "--interval", "0.2")) == 0
    out = capsys.readouterr().out
    assert "mode      tracking" in out and "msg/s" in out and "ping" in out
    log = tmp_path / "run.jsonl"
    assert main(_cli(robot, token_file, "record", str(log), "--duration", "0.5")) == 0
    lines = [json.loads(line) for line in log.read_text().splitlines()]
    assert len(lines) >= 3
    assert {line["message"]["type"] for line in lines} >= {"status", "pose"}


def test_unreachable_robot_is_one_line(
    token_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    code = main(
        [
            "--url",
            f"ws://127.0.0.1:{port}/",
            "--token-file",
            str(token_file),
            "--timeout",
            "1",
            "status",
        ]
    )
    assert code == 1
    err = capsys.readouterr().err
    assert err.startswith("snake-host: error: cannot reach the robot") and err.count("\n") == 1


def test_configuration_sources(
    robot: ThreadedServer,
    token_file: Path,
    tmp_path: Path,
    monkeypatch: pytest.MonkeyPatch,
    capsys: pytest.CaptureFixture[str],
) -> None:
    config = tmp_path / "host.toml"
    config.write_text(f'url = "{robot.url}"\ntoken_file = "{token_file}"\n')
    assert main(["--config", str(config), "status"]) == 0
    monkeypatch.setenv("SNAKE_HOST_URL", robot.url)
    monkeypatch.setenv("SNAKE_HOST_TOKEN_FILE", str(token_file))
    assert main(["status"]) == 0
    capsys.readouterr()
    assert main(["--config", str(tmp_path / "missing.toml"), "status"]) == 1
    assert "missing.toml" in capsys.readouterr().err
    bad_token = write_token(
        tmp_path / "sub" if (tmp_path / "sub").mkdir() is None else tmp_path,
        token="wrong-but-long-enough",
    )
    assert main(["--token-file", str(bad_token), "status"]) == 1
    assert "auth_failed" in capsys.readouterr().err


def test_usage_error_exit_code(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["goal", "x"]) == 2


def test_timeout_is_the_deadline_of_every_attempt_together(
    token_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A robot that accepts TCP but never answers the websocket handshake: with a per-attempt
    timeout the client made three attempts of --timeout each; with one deadline the first
    attempt uses it all and no second connection is made (counted, not timed)."""
    accepted: list[socket.socket] = []
    with socket.socket() as listener:
        listener.bind(("127.0.0.1", 0))
        listener.listen(16)
        listener.settimeout(0.05)
        port = listener.getsockname()[1]
        done = threading.Event()

        def accept() -> None:
            while not done.is_set():
                try:
                    accepted.append(listener.accept()[0])
                except TimeoutError:
                    continue

        thread = threading.Thread(target=accept)
        thread.start()
        try:
            url = f"ws://127.0.0.1:{port}/"
            code = main(["--url", url, "--token-file", str(token_file), "--timeout", "0.5",
                         "status"])  # fmt: skip
        finally:
            done.set()
            thread.join()
            for conn in accepted:
                conn.close()
    assert code == 1
    err = capsys.readouterr().err
    assert (
        err.strip() == f"snake-host: error: cannot reach the robot at {url} within --timeout 0.5 s"
    )
    assert len(accepted) == 1


@pytest.mark.parametrize(
    ("content", "mode", "text"),
    [
        ("abc\n", 0o600, "minimum is 16"),
        ("correct-horse-battery-staple\n", 0o644, "chmod 600"),
        ("# nothing\n", 0o600, "holds no token"),
    ],
)
def test_the_host_holds_its_token_file_to_the_robots_rules(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, mode: int, text: str
) -> None:
    token = tmp_path / "token"
    token.write_text(content, encoding="utf-8")
    token.chmod(mode)
    assert main(["--url", "ws://127.0.0.1:9/", "--token-file", str(token), "status"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and text in err and str(token) in err, err


@pytest.mark.parametrize(
    "argv",
    [
        ["--timeout", "inf", "status"],
        ["--timeout", "0", "status"],
        ["goal", "nan", "1"],
        ["goal", "1", "2", "--yaw", "1e400"],
        ["watch", "--interval", "-1"],
        ["steering", "--kp", "inf"],
    ],
)
def test_bad_numbers_are_one_usage_line(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("snake-host") and ": error: " in err, err
