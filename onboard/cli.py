"""``snake-onboard``: run the service, check a configuration, replay a LiDAR log.

::

    snake-onboard run [--config FILE]        the service (systemd runs this)
    snake-onboard check-config FILE          every problem with its key path; exit 1 if any
                                             (also the token and map files it names,
                                             unless --no-files)
    snake-onboard default-config             the complete configuration with its defaults (TOML)
    snake-onboard slam-replay LOG ...        the SLAM over a recorded log (see --help)
    snake-onboard replay FILE.mcap ...       the SLAM over a flight recording (see --help)
    snake-onboard probe [--config FILE]      open each device and say what it is; exit 1
                                             with one line per device that does not answer

Errors are one line on stderr and a non-zero exit status, never a traceback. ``run`` exits
with :data:`EXIT_CONFIG` (78, sysexits' EX_CONFIG) when the configuration or a file it names is
refused, so that systemd does not restart it in a loop (``RestartPreventExitStatus=78`` in the
unit); with 1 for anything else that stops it.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from onboard.config import DEFAULT_CONFIG_PATH, OnboardConfig, check_files, load_config
from onboard.errors import ConfigError
from protocol.cliargs import OneLineParser

#: ``run``'s exit status for a refused configuration (sysexits.h EX_CONFIG).
EXIT_CONFIG = 78


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if value is None:
        raise ValueError("None has no TOML form")
    text = str(value).replace("\\", "\\\\").replace('"', '\\"')
    return f'"{text}"'


def config_to_toml(config: BaseModel) -> str:
    """The configuration as TOML; keys whose value is None are written as comments."""
    lines: list[str] = []

    def section(model: BaseModel, prefix: str) -> None:
        scalars: list[str] = []
        subs: list[tuple[str, BaseModel]] = []
        for name in type(model).model_fields:
            value = getattr(model, name)
            if isinstance(value, BaseModel):
                subs.append((name, value))
                continue
            dumped = model.model_dump(mode="json", include={name})[name]
            if dumped is None:
                scalars.append(f"# {name} =  (not set)")
            else:
                scalars.append(f"{name} = {_toml_value(dumped)}")
        if scalars:
            if prefix:
                lines.append(f"\n[{prefix}]")
            lines.extend(scalars)
        for name, sub in subs:
            section(sub, f"{prefix}.{name}" if prefix else name)

    section(config, "")
    return "\n".join(lines).lstrip("\n") + "\n"


def _cmd_check_config(args: argparse.Namespace) -> int:
    try:
        config = load_config(args.file)
        if not args.no_files:
            check_files(config, str(args.file))
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 1
    print(f"{args.file}: OK")
    return 0


def _cmd_default_config(_: argparse.Namespace) -> int:
    sys.stdout.write(config_to_toml(OnboardConfig()))
    return 0


def _cmd_run(args: argparse.Namespace) -> int:
    from onboard.service import OnboardService, new_event_loop

    path = args.config
    if path is None and DEFAULT_CONFIG_PATH.exists():
        path = DEFAULT_CONFIG_PATH
    try:
        config = load_config(path)
        check_files(config, str(path) if path is not None else "<defaults>")
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return EXIT_CONFIG
    from onboard.journal import configure_logging

    configure_logging(args.verbose)  # the journal's priorities and fields, rate-limited

    async def main() -> None:
        service = OnboardService(config)
        service.install_signals()
        await service.run()

    def loop_factory() -> asyncio.AbstractEventLoop:
        return new_event_loop(config.service.event_loop_selector)

    try:
        with asyncio.Runner(loop_factory=loop_factory) as runner:
            runner.run(main())
    except KeyboardInterrupt:
        return 130
    except (ConfigError, OSError) as exc:
        print(f"snake-onboard: {exc}", file=sys.stderr)
        return 1
    except BaseExceptionGroup as group:
        # The service's TaskGroup wraps what a task raised: a token file that is not secret
        # (ConfigError) or a port already taken (OSError) is a one-line error, as above;
        # anything else is a bug and keeps its traceback.
        startup, rest = group.split((ConfigError, OSError))
        if startup is None or rest is not None:
            raise
        for leaf in _leaves(startup):
            print(f"snake-onboard: {leaf}", file=sys.stderr)
        return 1
    return 0


def _leaves(group: BaseExceptionGroup[BaseException]) -> list[BaseException]:
    out: list[BaseException] = []
    for exc in group.exceptions:
        out.extend(_leaves(exc) if isinstance(exc, BaseExceptionGroup) else [exc])
    return out


def _cmd_slam_replay(argv: Sequence[str]) -> int:
    from onboard.tools.slam_replay import main as replay_main

    return replay_main(list(argv))


def _cmd_replay(argv: Sequence[str]) -> int:
    from onboard.recorder.replay import main as recording_replay_main

    return recording_replay_main(list(argv))


def _cmd_probe(args: argparse.Namespace) -> int:
    from onboard.probe import format_report, probe_devices
    from onboard.service import new_event_loop

    path = args.config
    if path is None and DEFAULT_CONFIG_PATH.exists():
        path = DEFAULT_CONFIG_PATH
    try:
        config = load_config(path)
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 1
    if not args.timeout > 0.0:
        print(
            f"snake-onboard probe: --timeout must be positive, got {args.timeout}", file=sys.stderr
        )
        return 2
    try:
        with asyncio.Runner(
            loop_factory=lambda: new_event_loop(config.service.event_loop_selector)
        ) as runner:
            reports = runner.run(probe_devices(config.devices, args.timeout))
    except KeyboardInterrupt:
        return 130
    for report in reports:
        text = format_report(report)
        if report.ok:
            sys.stdout.write(text)
        else:
            sys.stderr.write(f"snake-onboard probe: {text}")
    return 0 if all(r.ok for r in reports) else 1


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog="snake-onboard", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the onboard service")
    run.add_argument("--config", type=Path, default=None, help=f"default {DEFAULT_CONFIG_PATH}")
    run.add_argument("--verbose", "-v", action="store_true")
    run.set_defaults(func=_cmd_run)
    check = sub.add_parser("check-config", help="validate a configuration file")
    check.add_argument("file", type=Path)
    check.add_argument(
        "--no-files",
        action="store_true",
        help="check the configuration only, not the token and map files it names",
    )
    check.set_defaults(func=_cmd_check_config)
    default = sub.add_parser("default-config", help="print the defaults as TOML")
    default.set_defaults(func=_cmd_default_config)
    sub.add_parser("slam-replay", help="run the SLAM over a recorded LiDAR log", add_help=False)
    sub.add_parser("replay", help="run the SLAM over a flight recording (MCAP)", add_help=False)
    probe = sub.add_parser("probe", help="open each device and say what it is")
    probe.add_argument("--config", type=Path, default=None, help=f"default {DEFAULT_CONFIG_PATH}")
    probe.add_argument(
        "--timeout", type=float, default=10.0, help="seconds each device has to answer"
    )
    probe.set_defaults(func=_cmd_probe)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list and args_list[0] == "slam-replay":
        return _cmd_slam_replay(args_list[1:])
    if args_list and args_list[0] == "replay":
        return _cmd_replay(args_list[1:])
    parser = build_parser()
    args = parser.parse_args(args_list)
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    sys.exit(main())
