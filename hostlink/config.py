"""Where ``snake-host`` finds the robot: command-line options, then the environment
(``SNAKE_HOST_URL``, ``SNAKE_HOST_TOKEN_FILE``), then a TOML file (``~/.config/snake-host.toml``
with keys ``url`` and ``token_file``), then the default URL ``ws://robot:8765/``.

Both files are read within the limits of :mod:`protocol.userfiles`; the token file is held to
the robot's rules: a regular file readable by its owner only (mode 0600), tokens of at least
``MIN_TOKEN_BYTES`` (16) printable characters."""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

from protocol.userfiles import (
    MAX_TOKEN_FILE_BYTES,
    InputFileError,
    load_toml,
    parse_tokens,
    read_limited,
    secret_mode_problem,
)

DEFAULT_URL = "ws://robot:8765/"
DEFAULT_CONFIG = Path("~/.config/snake-host.toml")
#: The largest host configuration file read.
MAX_CONFIG_BYTES = 64 * 1024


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
            with path.open("rb") as fp:
                file_values = load_toml(fp, f"config file {path}", max_bytes=MAX_CONFIG_BYTES)
        except OSError as exc:
            raise HostConfigError(f"config file {path}: {exc.strerror or exc}") from None
        except InputFileError as exc:
            raise HostConfigError(str(exc)) from None
        except ValueError as exc:  # a path the OS cannot take (an embedded NUL)
            raise HostConfigError(f"config file {str(path)!r}: {exc}") from None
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
    source = f"token file {path}"
    try:
        # stat before open: opening a FIFO would wait for a writer
        problem = secret_mode_problem(path.stat().st_mode, str(path))
        if problem is not None:
            raise HostConfigError(f"{source}: {problem}")
        with path.open("rb") as fp:
            return parse_tokens(read_limited(fp, source, MAX_TOKEN_FILE_BYTES), source)[0]
    except OSError as exc:
        raise HostConfigError(f"{source}: {exc.strerror or exc}") from None
    except InputFileError as exc:
        raise HostConfigError(str(exc)) from None
    except ValueError as exc:  # a path the OS cannot take (an embedded NUL)
        raise HostConfigError(f"token file {str(path)!r}: {exc}") from None
