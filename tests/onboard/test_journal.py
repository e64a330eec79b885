"""The journal formatter and its rate limit (onboard/journal.py)."""

from __future__ import annotations

import logging

from onboard.journal import JournalFormatter, RateLimit


def _record(
    msg: str, level: int = logging.WARNING, created: float = 0.0, **extra: object
) -> logging.LogRecord:
    record = logging.LogRecord("onboard.events", level, __file__, 1, msg, None, None)
    record.created = created
    for key, value in extra.items():
        setattr(record, key, value)
    return record


def test_journal_lines_carry_the_priority_and_the_fields() -> None:
    fmt = JournalFormatter(journal=True)
    line = fmt.format(
        _record(
            "LiDAR stale\nfor 2 s",
            fields={"event": "fault_raised", "mode": "fault", "why": "no data"},
        )
    )
    assert (
        line
        == '<4>onboard.events: LiDAR stale\\nfor 2 s event=fault_raised mode=fault why="no data"'
    )
    assert (
        JournalFormatter(journal=False).format(_record("x", logging.INFO))
        == "INFO onboard.events: x"
    )
    assert fmt.format(_record("x", logging.ERROR)).startswith("<3>")


def test_a_flood_is_held_back_and_counted() -> None:
    limit = RateLimit(burst=5, interval_s=1.0)
    passed = [limit.filter(_record("refused %s", created=0.001 * i)) for i in range(1000)]
    assert sum(passed) == 5  # the burst; the next token is due a second after the first
    assert limit.held_back == 995
    later = _record("refused %s", created=10.0)
    assert limit.filter(later)
    assert later.suppressed == 995  # type: ignore[attr-defined]
    assert "(995 similar held back)" in JournalFormatter(journal=True).format(later)
    # another kind of record has its own budget
    assert limit.filter(_record("another message", created=0.5))
