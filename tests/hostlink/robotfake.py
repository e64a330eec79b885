"""Test doubles for the uplink: a fake RobotPort and a running real UplinkServer on port 0."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator, Awaitable
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import JsonValue

from onboard.errors import GoalRejected, InvalidParameter, InvalidState
from onboard.uplink import ClientInfo, UplinkParams, UplinkServer
from onboard.uplink.server import CommandResult
from protocol.uplink import Command, Estop, ReleaseEstop, SaveMap, SetGait, SetGoal

TOKEN = "correct-horse-battery-staple"


@dataclass
class FakeRobot:
    """Records commands; refuses goals with x_m < 0 and gaits over 45°; e-stop sets a flag."""

    commands: list[tuple[str, ClientInfo]] = field(default_factory=list)
    operator_changes: list[bool] = field(default_factory=list)
    estopped: bool = False

    def handle_command(
        self, command: Command, *, client: ClientInfo
    ) -> CommandResult | Awaitable[CommandResult]:
        self.commands.append((command.type, client))
        if isinstance(command, SetGoal) and command.x_m < 0:
            raise GoalRejected("goal lies outside the map")
        if isinstance(command, SetGait) and (command.amplitude_deg or 0) > 45:
            raise InvalidParameter("amplitude above the robot's limit of 45°")
        if isinstance(command, Estop):
            self.estopped = True
        if isinstance(command, ReleaseEstop):
            if not self.estopped:
                raise InvalidState("not e-stopped")
            self.estopped = False
        if isinstance(command, SaveMap):
            return self._save(command.name or "map")
        if isinstance(command, SetGoal):
            return {"goal": [command.x_m, command.y_m]}
        return None

    async def _save(self, name: str) -> dict[str, JsonValue] | None:
        await asyncio.sleep(0.01)
        return {"path": f"/var/lib/snake-onboard/maps/{name}.yaml"}

    def on_operator_change(self, present: bool) -> None:
        self.operator_changes.append(present)


def write_token(directory: Path, token: str = TOKEN, mode: int = 0o600) -> Path:
    path = directory / "uplink.token"
    path.write_text(f"# uplink token\n{token}\n")
    path.chmod(mode)
    return path


@dataclass
class Running:
    server: UplinkServer
    robot: FakeRobot
    port: int

    @property
    def url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/"


@contextlib.asynccontextmanager
async def running_server(
    token_file: Path, robot: FakeRobot | None = None, **overrides: object
) -> AsyncIterator[Running]:
    """A real UplinkServer on 127.0.0.1 (port 0 unless given), cancelled on exit."""
    params = UplinkParams.model_validate(
        {"host": "127.0.0.1", "port": 0, "token_file": token_file, **overrides}
    )
    robot = robot or FakeRobot()
    server = UplinkServer(params, robot)
    bound: asyncio.Future[int] = asyncio.get_running_loop().create_future()
    task = asyncio.create_task(server.serve(bound.set_result))
    done, _ = await asyncio.wait({task, bound}, timeout=5.0, return_when=asyncio.FIRST_COMPLETED)
    if task in done:
        task.result()  # raises the server's error
    try:
        yield Running(server, robot, bound.result())
    finally:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task
