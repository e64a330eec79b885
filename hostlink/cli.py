"""``snake-host``: the host's command line for the robot.

::

    snake-host [--url URL] [--token-file FILE] [--config FILE] [--timeout S] COMMAND
      status                          one status report
      watch [--duration S]            live view: mode, pose, speed, cross-track, battery,
                                      faults, link (message rate, ping latency)
      goal X Y [--yaw DEG] [--wait]   send a goal; --wait prints progress until arrival
      explore [--no-home] [--wait]    explore on its own (back to the start unless
                                      --no-home); --wait prints each frontier until done
      follow | stop | estop | cancel | release | resume | release-estop
      gait [--amplitude-deg A] [--temporal-freq W] [--spatial-freq K]
      steering [--kp K] [--kd K] [--u-lim-deg U] [--r-los R] [--r-ac R]
      map save FILE.yaml              ROS map_server PGM + YAML (FILE.pgm beside it)
      map show FILE.png               map, path and pose drawn with matplotlib
      record FILE.mcap [--duration S]    telemetry as MCAP (Foxglove's schemas; docs/recording.md)
      record FILE.jsonl [--duration S]   every uplink message verbatim, one JSON object a line
      foxglove [--port 8765]          a Foxglove WebSocket server with the robot's channels

``--timeout S`` is the deadline of the whole command: every connection attempt and the reply
together (``watch``, ``record`` and ``goal --wait``: of the connection only, then of each ping
or reply). Numbers are checked before anything is sent: finite, within their range.

Every failure is one line on stderr and a non-zero exit code (1: the robot or the link,
2: usage); never a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import math
import sys
import time
from collections.abc import Awaitable, Callable, Sequence
from pathlib import Path
from typing import TextIO

from pydantic import BaseModel

from hostlink.client import CommandError, HostlinkError, RobotClient
from hostlink.config import HostConfigError, read_token, resolve
from hostlink.render import RenderUnavailable, render_png, save_map_files
from hostlink.watch import LinkMeter, format_status
from protocol.cliargs import OneLineParser, finite_float
from protocol.uplink import (
    CommandMode,
    Event,
    EventKind,
    PathMessage,
    Pose,
    Role,
    Status,
    TelemetryKind,
    encode_message,
)

_OPERATOR_COMMANDS = {"goal", "explore", "follow", "stop", "cancel", "release", "resume",
                      "release-estop", "gait", "steering"}  # fmt: skip
_GOAL_FAILURES = {
    EventKind.PLANNING_FAILED,
    EventKind.GOAL_CANCELLED,
    EventKind.ESTOP,
    EventKind.FAULT_RAISED,
    EventKind.STOPPED,
}


class CliError(Exception):
    """A failure to report as one line."""


#: The longest --timeout, --duration and --interval, seconds (a week).
_MAX_SECONDS = 7 * 86_400.0
_seconds = finite_float(0.0, _MAX_SECONDS, low_open=True, unit="s")
_number = finite_float()
_metres = finite_float(-1e6, 1e6, unit="m")
_degrees = finite_float(-360.0, 360.0, unit="deg")


def _parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="snake-host", description="Talk to the snake robot.")
    p.add_argument("--url", help="robot URL (default: $SNAKE_HOST_URL, config, ws://robot:8765/)")
    p.add_argument("--token-file", help="file holding the uplink token ($SNAKE_HOST_TOKEN_FILE)")
    p.add_argument("--config", help="TOML config file (default ~/.config/snake-host.toml)")
    p.add_argument(
        "--timeout", type=_seconds, default=10.0, help="deadline of the command, seconds"
    )
    sub = p.add_subparsers(dest="command", required=True)
    sub.add_parser("status", help="print one status report")
    w = sub.add_parser("watch", help="live view refreshing in place")
    w.add_argument("--duration", type=_seconds, default=None, help="stop after this many seconds")
    w.add_argument("--interval", type=_seconds, default=0.5, help="refresh period, seconds")
    g = sub.add_parser("goal", help="navigate to X Y (metres, world frame)")
    g.add_argument("x", type=_metres)
    g.add_argument("y", type=_metres)
    g.add_argument("--yaw", type=_degrees, default=None, help="final heading, degrees")
    g.add_argument("--wait", action="store_true", help="print progress until the robot arrives")
    ex = sub.add_parser("explore", help="explore on its own, frontier after frontier")
    ex.add_argument("--no-home", action="store_true", help="stay where it ends")
    ex.add_argument("--wait", action="store_true", help="print each frontier until done")
    for name in ("follow", "stop", "estop", "cancel", "release", "resume", "release-estop"):
        sub.add_parser(name)
    gait = sub.add_parser("gait", help="creeping gait parameters")
    gait.add_argument("--amplitude-deg", type=_number)
    gait.add_argument("--temporal-freq", type=_number, help="rad/s")
    gait.add_argument("--spatial-freq", type=_number, help="rad")
    st = sub.add_parser("steering", help="LOS guidance and PD steering parameters")
    st.add_argument("--kp", type=_number)
    st.add_argument("--kd", type=_number, help="seconds")
    st.add_argument("--u-lim-deg", type=_number)
    st.add_argument("--r-los", type=_number, help="metres")
    st.add_argument("--r-ac", type=_number, help="metres")
    m = sub.add_parser("map", help="save or show the robot's map")
    msub = m.add_subparsers(dest="map_command", required=True)
    msub.add_parser("save", help="write FILE.yaml + FILE.pgm").add_argument("file", type=Path)
    msub.add_parser("show", help="draw the map into FILE.png").add_argument("file", type=Path)
    r = sub.add_parser(
        "record", help="write telemetry to FILE.mcap (or append the raw messages to FILE.jsonl)"
    )
    r.add_argument("file", type=Path)
    r.add_argument("--duration", type=_seconds, default=None, help="stop after this many seconds")
    fox = sub.add_parser("foxglove", help="serve the robot live to Foxglove (WebSocket)")
    fox.add_argument("--host", default="127.0.0.1", help="address to listen on")
    fox.add_argument("--port", type=int, default=8765, help="port (0: any free one)")
    fox.add_argument("--duration", type=_seconds, default=None, help="stop after this many seconds")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; returns the exit code."""
    parser = _parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse printed its usage line
        return int(exc.code or 0) if exc.code in (0, None) else 2
    try:
        return asyncio.run(_run(args))
    except KeyboardInterrupt:
        return 130
    except (CliError, HostlinkError, HostConfigError, OSError, ValueError) as exc:
        print(f"snake-host: error: {_one_line(exc)}", file=sys.stderr)
        return 1


def _one_line(exc: BaseException) -> str:
    text = str(exc) or type(exc).__name__
    return " ".join(text.split())


async def _run(args: argparse.Namespace) -> int:
    config = resolve(args.url, args.token_file, args.config)
    token = read_token(config.token_file)
    role = Role.OPERATOR if args.command in _OPERATOR_COMMANDS else Role.OBSERVER
    streaming = args.command in ("watch", "record") or (args.command == "goal" and args.wait)
    client = RobotClient(
        config.url,
        token,
        role,
        open_timeout_s=args.timeout,
        command_timeout_s=args.timeout,
        reconnect=args.command in ("watch", "record", "foxglove"),
    )
    # One deadline for every connection attempt together (each attempt's own timeout alone
    # made --timeout 3 take 9.8 s over three attempts), and for the reply of a one-shot command.
    deadline = asyncio.get_running_loop().time() + args.timeout
    try:
        try:
            async with asyncio.timeout_at(deadline):
                await client.connect()
        except TimeoutError:
            raise CliError(
                f"cannot reach the robot at {config.url} within --timeout {args.timeout:g} s"
            ) from None
        if streaming:
            return await _COMMANDS[args.command](client, args, sys.stdout)
        try:
            async with asyncio.timeout_at(deadline):
                return await _COMMANDS[args.command](client, args, sys.stdout)
        except TimeoutError:
            raise CliError(
                f"{args.command}: no answer from the robot within --timeout {args.timeout:g} s"
            ) from None
    finally:
        await client.close()


async def _wait_for(client: RobotClient, kind: TelemetryKind, timeout_s: float) -> BaseModel:
    if kind in client.latest:
        return client.latest[kind]
    try:
        async with asyncio.timeout(timeout_s):
            async for msg in client.telemetry(kinds=[kind]):
                return msg
    except TimeoutError:
        pass
    raise CliError(f"no {kind.value} message from the robot within {timeout_s:g} s")


async def _status(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    status = await _wait_for(client, TelemetryKind.STATUS, args.timeout)
    assert isinstance(status, Status)
    pose = client.latest.get(TelemetryKind.POSE)
    welcome = client.welcome
    name = welcome.robot_name if welcome else "?"
    print(f"robot {name} at {client.url}", file=out)
    for line in format_status(status, pose if isinstance(pose, Pose) else None, None):
        print(line, file=out)
    return 0


async def _watch(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    meter = LinkMeter()
    loop = asyncio.get_running_loop()
    t_end = None if args.duration is None else loop.time() + args.duration
    tty = out.isatty()

    async def count() -> None:
        async for _ in client.telemetry():
            meter.message(loop.time())

    counter = asyncio.create_task(count())
    try:
        while t_end is None or loop.time() < t_end:
            with contextlib.suppress(HostlinkError, TimeoutError):
                async with asyncio.timeout(args.timeout):
                    meter.latency(await client.ping())
            status = client.latest.get(TelemetryKind.STATUS)
            pose = client.latest.get(TelemetryKind.POSE)
            lines = (
                format_status(
                    status, pose if isinstance(pose, Pose) else None, meter.summary(loop.time())
                )
                if isinstance(status, Status)
                else ["waiting for status ...", meter.summary(loop.time())]
            )
            if not client.connected:
                lines.insert(0, "LINK DOWN: reconnecting ...")
            if tty:
                out.write("\x1b[H\x1b[2J")
            out.write("\n".join(lines) + "\n")
            if not tty:
                out.write("\n")
            out.flush()
            await asyncio.sleep(args.interval)
    finally:
        counter.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await counter
    return 0


async def _goal(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    if not args.wait:
        result = await client.set_goal(args.x, args.y, args.yaw)
        print(f"goal ({args.x:g}, {args.y:g}) accepted{_result(result)}", file=out)
        return 0
    events = client.telemetry(kinds=[TelemetryKind.EVENT, TelemetryKind.POSE])
    result = await client.set_goal(args.x, args.y, args.yaw)
    print(f"goal ({args.x:g}, {args.y:g}) accepted{_result(result)}", file=out)
    last_print = -math.inf
    async for msg in events:
        if isinstance(msg, Pose) and msg.stamp_s - last_print >= 1.0:
            last_print = msg.stamp_s
            dist = math.hypot(args.x - msg.x_m, args.y - msg.y_m)
            print(f"  at ({msg.x_m:.2f}, {msg.y_m:.2f}) m, {dist:.2f} m to go", file=out)
        elif isinstance(msg, Event):
            print(f"  event {msg.kind.value}: {msg.message}", file=out)
            if msg.kind is EventKind.GOAL_REACHED:
                return 0
            if msg.kind in _GOAL_FAILURES:
                raise CliError(f"goal not reached: {msg.kind.value}: {msg.message}")
    raise CliError("the link to the robot closed before the goal was reached")


async def _explore(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    events = client.telemetry(kinds=[TelemetryKind.EVENT]) if args.wait else None
    result = await client.set_mode(CommandMode.EXPLORE, return_home=not args.no_home)
    print(f"exploring{_result(result)}", file=out)
    if events is None:
        return 0
    async for msg in events:
        if not isinstance(msg, Event):
            continue
        if msg.kind in (EventKind.FRONTIER_CHOSEN, EventKind.EXPLORATION_DONE, EventKind.MAP_SAVED):
            print(f"  {msg.kind.value}: {msg.message}", file=out)
        if msg.kind is EventKind.MAP_SAVED and "exploration" in msg.message:
            return 0
        if msg.kind in (EventKind.ESTOP, EventKind.FAULT_RAISED):
            raise CliError(f"exploration interrupted: {msg.kind.value}: {msg.message}")
    raise CliError("the link to the robot closed before the exploration was done")


def _result(result: object) -> str:
    return f": {json.dumps(result)}" if result else ""


def _simple(
    action: Callable[[RobotClient], Awaitable[object]], done: str
) -> Callable[[RobotClient, argparse.Namespace, TextIO], Awaitable[int]]:
    async def run(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
        result = await action(client)
        print(f"{done}{_result(result)}", file=out)
        return 0

    return run


async def _gait(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    values = (args.amplitude_deg, args.temporal_freq, args.spatial_freq)
    if all(v is None for v in values):
        raise CliError("gait needs --amplitude-deg, --temporal-freq or --spatial-freq")
    result = await client.set_gait(*values)
    print(f"gait set{_result(result)}", file=out)
    return 0


async def _steering(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    values = (args.kp, args.kd, args.u_lim_deg, args.r_los, args.r_ac)
    if all(v is None for v in values):
        raise CliError("steering needs at least one of --kp --kd --u-lim-deg --r-los --r-ac")
    result = await client.set_steering(*values)
    print(f"steering set{_result(result)}", file=out)
    return 0


async def _full_map(client: RobotClient, timeout_s: float) -> None:
    ack = await client.get_map()
    raw_version = ack.get("version") if ack else None
    version = raw_version if isinstance(raw_version, int) else 0
    loop = asyncio.get_running_loop()
    t_end = loop.time() + timeout_s
    while loop.time() < t_end:
        snap = client.map_snapshot()
        if client.map.complete and snap is not None and snap.version >= version:
            return
        await asyncio.sleep(0.05)
    raise CliError(f"the map did not arrive within {timeout_s:g} s")


async def _map(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    path: Path = args.file
    await _full_map(client, args.timeout)
    snap = client.map_snapshot()
    assert snap is not None
    if args.map_command == "save":
        if path.suffix != ".yaml":
            raise CliError(f"map save writes a .yaml file (and a .pgm beside it), not {path.name}")
        pgm = save_map_files(snap, path)
        print(f"map version {snap.version} ({snap.cells.shape[1]} x {snap.cells.shape[0]} cells) "
              f"saved to {path} and {pgm}", file=out)  # fmt: skip
        return 0
    with contextlib.suppress(CliError):
        await _wait_for(client, TelemetryKind.POSE, min(args.timeout, 1.0))
    path_msg = client.latest.get(TelemetryKind.PATH)
    pose = client.latest.get(TelemetryKind.POSE)
    try:
        render_png(snap, path, path_msg if isinstance(path_msg, PathMessage) else None,
                   pose if isinstance(pose, Pose) else None)  # fmt: skip
    except RenderUnavailable as exc:
        raise CliError(str(exc)) from None
    print(f"map version {snap.version} drawn to {path}", file=out)
    return 0


async def _record(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    if args.file.suffix != ".jsonl":
        return await _record_mcap(client, args, out)
    count = 0
    with args.file.open("a", encoding="utf-8") as f:
        try:
            async with asyncio.timeout(args.duration):
                async for msg in client.telemetry():
                    f.write(
                        f'{{"recv_unix_s": {time.time():.6f}, "message": {encode_message(msg)}}}\n'
                    )
                    count += 1
        except TimeoutError:
            pass
    print(f"recorded {count} messages to {args.file}", file=out)
    return 0


async def _record_mcap(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    from hostlink.channels import TelemetryChannels
    from hostlink.mcaprecord import McapTelemetryFile

    channels = TelemetryChannels(client.map_snapshot)
    with McapTelemetryFile(args.file) as f:
        try:
            async with asyncio.timeout(args.duration):
                async for msg in client.telemetry():
                    for topic, stamp, data in channels.convert(msg) + channels.map_update():
                        f.write(topic, stamp, data)
        except TimeoutError:
            pass
    print(f"recorded {f.count} messages to {args.file}", file=out)
    return 0


async def _foxglove(client: RobotClient, args: argparse.Namespace, out: TextIO) -> int:
    from hostlink.foxglove_bridge import FoxgloveBridge

    try:
        bridge = FoxgloveBridge(client, host=args.host, port=args.port)
    except ImportError:
        raise CliError("foxglove needs the host extra: pip install 'snake-onboard[host]'") from None
    print(f"Foxglove WebSocket on ws://{args.host}:{bridge.port}/", file=out, flush=True)
    try:
        async with asyncio.timeout(args.duration):
            await bridge.run()
    except TimeoutError:
        pass
    finally:
        bridge.stop()
    print(f"served {bridge.count} messages", file=out)
    return 0


_COMMANDS: dict[str, Callable[[RobotClient, argparse.Namespace, TextIO], Awaitable[int]]] = {
    "status": _status,
    "watch": _watch,
    "goal": _goal,
    "explore": _explore,
    "follow": _simple(lambda c: c.set_mode(CommandMode.FOLLOW), "following the target"),
    "stop": _simple(lambda c: c.stop(), "stopped"),
    "estop": _simple(lambda c: c.estop(), "E-STOP sent"),
    "cancel": _simple(lambda c: c.cancel(), "cancelled"),
    "release": _simple(lambda c: c.release(), "control released"),
    "resume": _simple(lambda c: c.resume(), "resumed"),
    "release-estop": _simple(lambda c: c.release_estop(), "e-stop released"),
    "gait": _gait,
    "steering": _steering,
    "map": _map,
    "record": _record,
    "foxglove": _foxglove,
}

__all__ = ["CommandError", "main"]


if __name__ == "__main__":
    sys.exit(main())
