"""Bounded reading of the files a user hands us: TOML documents and token files.

Every loader of a user's file (the onboard configuration, a scene, the host's configuration, a
token file, on the robot and on the host) reads it through here, so one set of limits holds
everywhere: at most ``max_bytes`` read (a larger file is refused, never read whole), UTF-8 only,
TOML nested at most ``max_depth`` tables and arrays deep, and at most ``max_values`` keys and
array items in all.
``tomllib`` recurses once per nesting level, so ``"[" * 100000`` would otherwise end in a
``RecursionError``; and a 10 MB file of unknown keys would make the validator build a
message for each of them.

Token files (the uplink's shared secrets, the same file on the robot and on the host): one token
a line, ``#`` comments and blank lines skipped; each token at least :data:`MIN_TOKEN_BYTES`
printable ASCII characters without spaces, and the file readable by its owner only
(:func:`secret_mode_problem`).

Pure: the caller opens the file (``with path.open("rb") as fp``); these functions only read
the stream they are given, like ``tomllib.load``.

Errors: :class:`InputFileError`, a ``ValueError`` whose message is one line,
``source: problem`` (``source`` as the caller names the file).
"""

from __future__ import annotations

import stat
import tomllib
from typing import Any, BinaryIO

#: The deepest nesting of tables and arrays a document may have (the configuration needs 3).
MAX_DEPTH = 16
#: The most keys and array items a document may hold in all.
MAX_VALUES = 20_000


#: The shortest token accepted: 16 bytes, 96 bits of base64 (``head -c 32 /dev/urandom |
#: base64`` gives 44).
MIN_TOKEN_BYTES = 16
#: The largest token file read.
MAX_TOKEN_FILE_BYTES = 64 * 1024


class InputFileError(ValueError):
    """A user's file is too large, not UTF-8, not TOML, or too deep; one line, names the file."""


def printable(text: str) -> str:
    """``text`` as it may appear in a one-line message: itself when printable, else escaped
    (a key or file name with a newline, a NUL, an escape sequence)."""
    if text.isprintable():
        return text
    return text.encode("unicode_escape", "backslashreplace").decode("ascii")


def read_limited(fp: BinaryIO, source: str, max_bytes: int) -> bytes:
    """At most ``max_bytes`` from ``fp``; a longer stream is refused without reading it all."""
    raw = fp.read(max_bytes + 1)
    if len(raw) > max_bytes:
        raise InputFileError(f"{source}: larger than the {max_bytes} byte limit")
    return raw


def decode_text(raw: bytes, source: str) -> str:
    """``raw`` as UTF-8 text; the error names the line and byte of the first bad sequence."""
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        line = raw.count(b"\n", 0, exc.start) + 1
        raise InputFileError(
            f"{source}: not UTF-8 text (byte 0x{raw[exc.start]:02x} at line {line}, "
            f"offset {exc.start})"
        ) from None


def parse_toml(
    raw: bytes,
    source: str,
    *,
    max_depth: int = MAX_DEPTH,
    max_values: int = MAX_VALUES,
) -> dict[str, Any]:
    """Decode a TOML document from bytes within the limits."""
    text = decode_text(raw, source)
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputFileError(f"{source}: not valid TOML: {_one_line(str(exc))}") from None
    except RecursionError:
        raise InputFileError(
            f"{source}: nested deeper than the limit of {max_depth} tables and arrays"
        ) from None
    _check_shape(data, source, max_depth, max_values)
    return data


def load_toml(
    fp: BinaryIO,
    source: str,
    *,
    max_bytes: int,
    max_depth: int = MAX_DEPTH,
    max_values: int = MAX_VALUES,
) -> dict[str, Any]:
    """Read and decode a TOML document from a binary stream within the limits."""
    raw = read_limited(fp, source, max_bytes)
    return parse_toml(raw, source, max_depth=max_depth, max_values=max_values)


def parse_tokens(raw: bytes, source: str) -> tuple[str, ...]:
    """The tokens in a token file's bytes, each checked; at least one."""
    text = decode_text(raw, source)
    tokens: list[str] = []
    for number, line in enumerate(text.splitlines(), start=1):
        token = line.strip()
        if not token or token.startswith("#"):
            continue
        if not (token.isascii() and token.isprintable()) or " " in token:
            raise InputFileError(
                f"{source}: line {number}: a token is printable ASCII without spaces"
            )
        if len(token) < MIN_TOKEN_BYTES:
            raise InputFileError(
                f"{source}: line {number}: token of {len(token)} characters, the minimum is "
                f"{MIN_TOKEN_BYTES} (make one with `head -c 32 /dev/urandom | base64`)"
            )
        tokens.append(token)
    if not tokens:
        raise InputFileError(f"{source}: holds no token")
    return tuple(tokens)


def secret_mode_problem(st_mode: int, path: str) -> str | None:
    """Why a file at ``path`` with this ``st_mode`` cannot hold a secret (None: it can): it must
    be a regular file that neither its group nor others may read, write or run."""
    if not stat.S_ISREG(st_mode):
        return "not a regular file"
    mode = stat.S_IMODE(st_mode)
    if mode & 0o077:
        return (
            f"accessible by group or others (mode {mode:04o}); a token must be secret: "
            f"run `chmod 600 {path}`"
        )
    return None


def _check_shape(data: dict[str, Any], source: str, max_depth: int, max_values: int) -> None:
    # Iterative, so that the check itself cannot recurse too deep.
    stack: list[tuple[Any, int, str]] = [(data, 0, "")]
    count = 0
    while stack:
        node, depth, path = stack.pop()
        if isinstance(node, dict):
            children: list[tuple[Any, str]] = [
                (v, f"{path}.{k}" if path else str(k)) for k, v in node.items()
            ]
        elif isinstance(node, list):
            children = [(v, f"{path}[{i}]") for i, v in enumerate(node)]
        else:
            continue
        if depth >= max_depth:
            raise InputFileError(
                f"{source}: {path or '(top level)'}: nested deeper than the limit of "
                f"{max_depth} tables and arrays"
            )
        count += len(children)
        if count > max_values:
            raise InputFileError(
                f"{source}: more than {max_values} keys and array items (the limit)"
            )
        stack.extend((v, depth + 1, p) for v, p in children)


def _one_line(text: str) -> str:
    return " ".join(text.split())
