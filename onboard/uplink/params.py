"""The uplink server's parameters and its token file.

Rates are Hz, times seconds on the service's clock (the event loop's), sizes bytes.
"""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Self

from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.errors import ConfigError
from protocol.uplink import MAX_MESSAGE_BYTES


class UplinkParams(BaseModel):
    """Where the websocket server listens, how it authenticates, its limits and telemetry rates.

    ``token_file`` holds the accepted tokens, one a line (``#`` comments and blank lines
    ignored); it must not be accessible by group or others. TLS is on when both
    ``tls_cert_file`` and ``tls_key_file`` are set (PEM files). ``max_message_bytes`` is the
    largest client message that is parsed (a larger one is answered with a ``too_large``
    error); ``max_frame_bytes`` the hard frame limit above which the connection is closed with
    1009. ``command_rate_limit_hz`` and ``command_burst`` form a per-connection token bucket
    (an ``estop`` is never rate limited). ``queue_depth`` is the per-client telemetry queue;
    when it is full the oldest telemetry is dropped. ``ping_interval_s`` None turns websocket
    keepalive off (needed in simulated time, DESIGN §4). ``dashboard`` serves the operator's
    dashboard (docs/dashboard.md) over plain HTTP on the same port.

    Limits against hostile or broken peers (``onboard.uplink.guard``): ``max_connections``
    TCP connections at once and ``max_unauthenticated`` of them before ``hello`` (the oldest
    is dropped for a new one), lowered to keep ``fd_reserve`` descriptors of the open-file
    limit free; ``hello_timeout_s`` counts from the accept; each socket read takes at most
    ``read_chunk_bytes``. ``receive_rate_hz`` and ``receive_burst`` bound how many messages
    of one client are handled a second (beyond it the client waits, its bytes stay in its
    socket): a flood costs the loop at most that many replies, whatever the client sends.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = "0.0.0.0"
    port: int = Field(default=8765, ge=0, le=65535)
    token_file: Path = Path("/etc/snake-onboard/uplink.token")
    tls_cert_file: Path | None = None
    tls_key_file: Path | None = None
    robot_name: str = Field(default="snake", min_length=1, max_length=64)
    joint_count: int = Field(default=16, ge=1, le=64)
    hello_timeout_s: float = Field(default=3.0, gt=0.0)
    command_timeout_s: float = Field(default=5.0, gt=0.0)
    max_message_bytes: int = Field(default=MAX_MESSAGE_BYTES, ge=256)
    max_frame_bytes: int = Field(default=1024 * 1024, ge=256)
    command_rate_limit_hz: float = Field(default=20.0, gt=0.0)
    command_burst: int = Field(default=40, ge=1)
    queue_depth: int = Field(default=64, ge=4)
    status_rate_hz: float = Field(default=2.0, gt=0.0, le=1000.0)
    pose_rate_hz: float = Field(default=20.0, gt=0.0, le=1000.0)
    joints_rate_hz: float = Field(default=10.0, gt=0.0, le=1000.0)
    scan_rate_hz: float = Field(default=5.0, gt=0.0, le=1000.0)
    map_rate_hz: float = Field(default=1.0, gt=0.0, le=1000.0)
    map_tile_cells: int = Field(default=64, ge=8, le=1024)
    scan_max_beams: int = Field(default=360, ge=8, le=4096)
    ping_interval_s: float | None = Field(default=None, gt=0.0)
    ping_timeout_s: float | None = Field(default=20.0, gt=0.0)
    open_timeout_s: float = Field(default=10.0, gt=0.0)
    close_timeout_s: float = Field(default=5.0, gt=0.0)
    permessage_deflate: bool = False
    max_connections: int = Field(default=64, ge=1, le=100_000)
    max_unauthenticated: int = Field(default=16, ge=1, le=100_000)
    fd_reserve: int = Field(default=160, ge=16)
    read_chunk_bytes: int = Field(default=4096, ge=512, le=1024 * 1024)
    receive_rate_hz: float = Field(default=200.0, gt=0.0)
    receive_burst: int = Field(default=100, ge=1)
    dashboard: bool = True

    @model_validator(mode="after")
    def _tls_pair(self) -> Self:
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("tls_cert_file and tls_key_file must be given together")
        if self.max_frame_bytes < self.max_message_bytes:
            raise ValueError("max_frame_bytes must be at least max_message_bytes")
        return self


def load_tokens(path: Path) -> tuple[bytes, ...]:
    """The tokens in ``path`` (one a line), as UTF-8 bytes; raises ``ConfigError`` if the file
    is missing, empty, or accessible by group or others."""
    try:
        info = path.stat()
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"uplink token file {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"uplink token file {path} is not UTF-8 text") from None
    mode = stat.S_IMODE(info.st_mode)
    if mode & 0o077:
        raise ConfigError(
            f"uplink token file {path} is accessible by group or others (mode {mode:04o}); "
            f"a token must be secret: run `chmod 600 {path}`"
        )
    tokens = tuple(
        line.strip().encode()
        for line in text.splitlines()
        if line.strip() and not line.strip().startswith("#")
    )
    if not tokens:
        raise ConfigError(f"uplink token file {path} holds no token")
    return tokens
