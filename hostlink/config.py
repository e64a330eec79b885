"""Where ``snake-host`` finds the robot: command-line options, then the environment
(``SNAKE_HOST_URL``, ``SNAKE_HOST_TOKEN_FILE``), then a TOML file (``~/.config/snake-host.toml``
with keys ``url`` and ``token_file``), then the default URL ``ws://robot:8765/``."""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

DEFAULT_URL = "ws://robot:8765/"
DEFAULT_CONFIG = Path("~/.config/snake-host.toml")


class HostConfigError(Exception):
    """The host configuration or the token file is unusable; the message says which and why."""


@dataclass(frozen=True, slots=True)
class HostConfig:
    url: str
    token_file: Path | None


def resolve(
    url: str | None,
    token_file: str | None,
    config_file: str | None,
    environ: Mapping[str, str] | None = None,
) -> HostConfig:
    """Merge the sources in priority order; a config file given explicitly must exist."""
    env = os.environ if environ is None else environ
    file_values: dict[str, object] = {}
    path = Path(config_file).expanduser() if config_file else DEFAULT_CONFIG.expanduser()
    if config_file or path.exists():
        try:
            file_values = tomllib.loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise HostConfigError(f"config file {path}: {exc.strerror or exc}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise HostConfigError(f"config file {path} is not valid TOML: {exc}") from None
        unknown = set(file_values) - {"url", "token_file"}
        if unknown:
            raise HostConfigError(f"config file {path}: unknown keys {sorted(unknown)}")
    chosen_url = url or env.get("SNAKE_HOST_URL") or file_values.get("url") or DEFAULT_URL
    chosen_token = token_file or env.get("SNAKE_HOST_TOKEN_FILE") or file_values.get("token_file")
    if not isinstance(chosen_url, str) or not isinstance(chosen_token, str | None):
        raise HostConfigError(f"config file {path}: url and token_file must be strings")
    return HostConfig(
        url=chosen_url, token_file=Path(chosen_token).expanduser() if chosen_token else None
    )


def read_token(path: Path | None) -> str:
    """The first token line of the token file (``#`` comments and blank lines skipped)."""
    if path is None:
        raise HostConfigError(
            "no token file: give --token-file, set SNAKE_HOST_TOKEN_FILE, or put token_file in "
            "~/.config/snake-host.toml"
        )
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise HostConfigError(f"token file {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise HostConfigError(f"token file {path} is not UTF-8 text") from None
    for line in text.splitlines():
        if line.strip() and not line.strip().startswith("#"):
            return line.strip()
    raise HostConfigError(f"token file {path} holds no token")
