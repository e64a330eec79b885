"""``snake-onboard``: run the service, check a configuration, replay a LiDAR log.

::

    snake-onboard run [--config FILE]        the service (systemd runs this)
    snake-onboard check-config FILE          every problem with its key path; exit 1 if any
    snake-onboard default-config             the complete configuration with its defaults (TOML)
    snake-onboard slam-replay LOG ...        the SLAM over a recorded log (see --help)

Errors are one line on stderr and a non-zero exit status, never a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from onboard.config import DEFAULT_CONFIG_PATH, OnboardConfig, load_config
from onboard.errors import ConfigError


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
        load_config(args.file)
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
    except ConfigError as exc:
        print(str(exc), file=sys.stderr)
        return 1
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
    from onboard.slam_replay import main as replay_main

    return replay_main(list(argv))


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="snake-onboard", description=__doc__.split("\n")[0])
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the onboard service")
    run.add_argument("--config", type=Path, default=None, help=f"default {DEFAULT_CONFIG_PATH}")
    run.add_argument("--verbose", "-v", action="store_true")
    run.set_defaults(func=_cmd_run)
    check = sub.add_parser("check-config", help="validate a configuration file")
    check.add_argument("file", type=Path)
    check.set_defaults(func=_cmd_check_config)
    default = sub.add_parser("default-config", help="print the defaults as TOML")
    default.set_defaults(func=_cmd_default_config)
    sub.add_parser("slam-replay", help="run the SLAM over a recorded LiDAR log", add_help=False)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    if args_list and args_list[0] == "slam-replay":
        return _cmd_slam_replay(args_list[1:])
    parser = build_parser()
    args = parser.parse_args(args_list)
    result: int = args.func(args)
    return result


if __name__ == "__main__":
    sys.exit(main())
