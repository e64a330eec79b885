"""``snake-sim serve``: a simulated robot that anyone can drive, as the real one.

The rig (pybullet world, emulated LiDAR, IMU and FPGA) runs in a child process paced to the
wall clock (:class:`simbackend.remote.RigProcess`), as the devices are other hardware on the
robot; the real :class:`onboard.service.OnboardService` runs on the ordinary asyncio event loop
of this process, reaching the devices through their ptys and a pyusb backend. Nothing drives
it: no operator is connected and the scene's goals are not sent; the operator gives goals from
the dashboard (served on the uplink's port), ``snake-host`` or any client of the protocol.
E-stop, release and link loss behave as on the robot. SIGINT (Ctrl-C) or SIGTERM ends it with
the service's own shutdown sequence.

The configuration is the mission runner's (``simbackend.mission.build_config``: the devices,
the scene's start pose, a private state directory) with the robot named after the scene, the
uplink at the given host and port, TLS when both files are given, and then the
``SNAKE_ONBOARD__*`` environment overrides of docs/configuration.md on top.
"""

from __future__ import annotations

import asyncio
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from onboard.config import OnboardConfig, config_from_mapping
from onboard.errors import ConfigError
from onboard.service import OnboardService, new_event_loop
from simbackend.mission import DeviceAddresses, MissionOptions, _make_token_file, build_config
from simbackend.scenes import Scene


@dataclass(frozen=True, slots=True)
class ServeOptions:
    """Where and how ``serve`` listens (everything but the scene)."""

    seed: int = 1
    host: str = "127.0.0.1"
    port: int = 8765
    token_file: Path | None = None
    tls_cert_file: Path | None = None
    tls_key_file: Path | None = None


def serve_config(
    scene: Scene,
    rig: DeviceAddresses,
    opts: ServeOptions,
    state_dir: Path,
    token_file: Path,
    env: Mapping[str, str],
) -> OnboardConfig:
    """The service's configuration for ``serve``: ``build_config`` plus the robot's name,
    listen address, TLS, keepalive as on the robot, and the environment's overrides last."""
    base = build_config(scene, rig, MissionOptions(port=opts.port), state_dir, token_file)
    data: dict[str, Any] = base.model_dump(mode="json", exclude_unset=True)
    uplink = data.setdefault("uplink", {})
    uplink.update(host=opts.host, port=opts.port)
    for key in ("ping_interval_s", "open_timeout_s", "close_timeout_s"):
        uplink.pop(key, None)  # wall-clock time: the robot's defaults
    if opts.tls_cert_file is not None or opts.tls_key_file is not None:
        uplink["tls_cert_file"] = None if opts.tls_cert_file is None else str(opts.tls_cert_file)
        uplink["tls_key_file"] = None if opts.tls_key_file is None else str(opts.tls_key_file)
    return config_from_mapping(data, source=f"snake-sim serve {scene.name}", env=env)


def urls(config: OnboardConfig, port: int) -> tuple[str, str]:
    """(uplink URL, dashboard URL) for a service listening on ``port``."""
    tls = config.uplink.tls_cert_file is not None
    host = config.uplink.host
    shown = "127.0.0.1" if host in ("0.0.0.0", "") else ("[::1]" if host == "::" else host)
    if ":" in shown and not shown.startswith("["):
        shown = f"[{shown}]"
    return (
        f"{'wss' if tls else 'ws'}://{shown}:{port}/",
        f"{'https' if tls else 'http'}://{shown}:{port}/",
    )


async def _run(service: OnboardService, say: Callable[[str], None], token: str) -> None:
    def started(port: int) -> None:
        ws_url, http_url = urls(service.config, port)
        say(f"uplink     {ws_url}")
        say(f"dashboard  {http_url}#token={quote(token, safe='')}")
        say(f"token file {service.config.uplink.token_file}")
        say("Ctrl-C ends it")

    service.set_on_started(started)
    service.install_signals()
    try:
        await service.run()
    except BaseExceptionGroup as group:
        # the service's TaskGroup wraps the one error that ended it: raise that one
        first = group.exceptions[0] if len(group.exceptions) == 1 else None
        if isinstance(first, ConfigError | OSError):
            raise first from None
        raise


def serve(
    scene: Scene,
    opts: ServeOptions,
    *,
    say: Callable[[str], None] = print,
    env: Mapping[str, str] | None = None,
) -> None:
    """Run the simulated robot until SIGINT / SIGTERM. Raises ``onboard.errors.ConfigError``
    for a bad configuration (token file, TLS files, an override), ``RuntimeError`` when the rig
    cannot start, ``OSError`` when the port cannot be bound."""
    from simbackend.remote import RigProcess

    environ = os.environ if env is None else env
    with tempfile.TemporaryDirectory(prefix="snake-sim-serve-") as tmp:
        workdir = Path(tmp)
        token_file, token = _make_token_file(opts.token_file, workdir)
        with RigProcess(scene, seed=opts.seed) as rig:
            config = serve_config(scene, rig, opts, workdir / "state", token_file, environ)
            service = OnboardService(config, usb_backend=rig.usb_backend)
            say(f"snake-sim serve: scene {scene.name}, seed {opts.seed}, robot {config.robot_name}")
            selector = config.service.event_loop_selector
            with asyncio.Runner(loop_factory=lambda: new_event_loop(selector)) as runner:
                runner.run(_run(service, say, token))
