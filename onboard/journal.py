"""The service's log, for the systemd journal: structured lines on stderr, rate-limited.

systemd connects the service's stderr to the journal (and sets ``JOURNAL_STREAM``); journald
reads a ``<N>`` prefix on each line as its syslog priority (``SyslogLevelPrefix=``, on by
default), so a formatter is all the journal needs: ``journalctl -u snake-onboard -p warning``
then shows faults, e-stops and refusals. Each line carries the service's fields as
``key=value`` after the message (``event=fault_raised mode=fault device=lidar``), given by the
caller as ``extra={"fields": {...}}``; ``journalctl -g 'event=estop'`` finds them.

A flood (a client sending thousands of bad commands, a device flapping) must not fill the
journal: :class:`RateLimit` lets ``burst`` records of one kind (logger, message template)
through, then one per ``interval_s``, and says how many it held back on the next one it lets
through. Time is the record's own timestamp (``record.created``), so the limit needs no clock.
"""

from __future__ import annotations

import logging
import os
import sys
from dataclasses import dataclass

# syslog priorities (RFC 5424) of Python's levels
_PRIORITY = {
    logging.CRITICAL: 2,
    logging.ERROR: 3,
    logging.WARNING: 4,
    logging.INFO: 6,
    logging.DEBUG: 7,
}


def _priority(levelno: int) -> int:
    for level in (logging.CRITICAL, logging.ERROR, logging.WARNING, logging.INFO):
        if levelno >= level:
            return _PRIORITY[level]
    return _PRIORITY[logging.DEBUG]


def _quote(value: object) -> str:
    text = str(value)
    if not text or any(c.isspace() or c in '"=' for c in text):
        return '"' + text.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    return text


class JournalFormatter(logging.Formatter):
    """``<priority>logger: message key=value ...`` (``journal=False``: ``LEVEL`` instead of
    ``<priority>``, for a terminal). Newlines in messages are escaped: one record, one line."""

    def __init__(self, journal: bool) -> None:
        super().__init__()
        self.journal = journal

    def format(self, record: logging.LogRecord) -> str:
        message = record.getMessage()
        if record.exc_info:
            message = f"{message}\n{self.formatException(record.exc_info)}"
        fields = getattr(record, "fields", None)
        if isinstance(fields, dict) and fields:
            message += " " + " ".join(f"{k}={_quote(v)}" for k, v in fields.items())
        suppressed = getattr(record, "suppressed", 0)
        if suppressed:
            message += f" ({suppressed} similar held back)"
        message = message.replace("\n", "\\n")
        prefix = f"<{_priority(record.levelno)}>" if self.journal else f"{record.levelname} "
        return f"{prefix}{record.name}: {message}"


@dataclass(slots=True)
class _Bucket:
    tokens: float
    last_s: float
    held: int = 0


class RateLimit(logging.Filter):
    """Let ``burst`` records of one kind through, then one per ``interval_s`` (module docs)."""

    def __init__(self, burst: int = 20, interval_s: float = 5.0, max_kinds: int = 1024) -> None:
        super().__init__()
        self.burst = burst
        self.interval_s = interval_s
        self.max_kinds = max_kinds
        self._buckets: dict[tuple[str, str], _Bucket] = {}
        self.held_back = 0

    def filter(self, record: logging.LogRecord) -> bool:
        key = (record.name, str(record.msg))
        bucket = self._buckets.get(key)
        now = record.created
        if bucket is None:
            if len(self._buckets) >= self.max_kinds:
                self._buckets.clear()  # bounded memory whatever the messages
            bucket = self._buckets[key] = _Bucket(float(self.burst), now)
        elapsed = max(0.0, now - bucket.last_s)
        bucket.last_s = max(bucket.last_s, now)
        bucket.tokens = min(float(self.burst), bucket.tokens + elapsed / self.interval_s)
        if bucket.tokens < 1.0:
            bucket.held += 1
            self.held_back += 1
            return False
        bucket.tokens -= 1.0
        if bucket.held:
            record.suppressed = bucket.held
            bucket.held = 0
        return True


def configure_logging(verbose: bool = False) -> logging.Handler:
    """The service's root handler: stderr, journal priorities when systemd holds stderr
    (``JOURNAL_STREAM`` set), rate-limited. Returns the handler."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JournalFormatter(journal=bool(os.environ.get("JOURNAL_STREAM"))))
    handler.addFilter(RateLimit())
    root = logging.getLogger()
    for old in list(root.handlers):
        root.removeHandler(old)
    root.addHandler(handler)
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    return handler
