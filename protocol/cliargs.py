"""Command-line arguments checked at the edge, for every entry point (``snake-onboard``,
``snake-sim``, ``snake-host``).

:class:`OneLineParser` is an ``argparse.ArgumentParser`` whose usage errors are one line
(``prog: error: message (see --help)``) and exit status 2; :func:`finite_float` and
:func:`bounded_int` are argument types that refuse what argparse's ``float`` and ``int``
accept but no command can use (``inf``, ``nan``, ``1e-6`` m cells, a port of 70000), naming
the range in the message.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import NoReturn

#: The exit status of a usage error (argparse's own).
USAGE_EXIT = 2


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line usage error; subparsers inherit it."""

    def error(self, message: str) -> NoReturn:
        text = " ".join(message.split())
        self.exit(USAGE_EXIT, f"{self.prog}: error: {text} (see --help)\n")

    def exit(self, status: int = 0, message: str | None = None) -> NoReturn:
        if message:
            sys.stderr.write(message)
        raise SystemExit(status)


def finite_float(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    unit: str = "",
) -> Callable[[str], float]:
    """An argparse type: a finite number within [low, high] (``low_open``: above ``low``)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
        bad = not math.isfinite(value)
        if low is not None:
            bad = bad or (value <= low if low_open else value < low)
        if high is not None:
            bad = bad or value > high
        if bad:
            raise argparse.ArgumentTypeError(f"{text} is not {_range(low, high, low_open, unit)}")
        return value

    parse.__name__ = "number"  # argparse names the type in its messages
    return parse


def bounded_int(low: int, high: int) -> Callable[[str], int]:
    """An argparse type: a whole number within [low, high]."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"{text} is not between {low} and {high}")
        return value

    parse.__name__ = "integer"
    return parse


def _range(low: float | None, high: float | None, low_open: bool, unit: str) -> str:
    u = f" {unit}" if unit else ""
    if low is not None and high is not None:
        op = "above" if low_open else "from"
        return f"a finite number {op} {low:g}{u} up to {high:g}{u}"
    if low is not None:
        return f"a finite number {'above' if low_open else 'of at least'} {low:g}{u}"
    if high is not None:
        return f"a finite number up to {high:g}{u}"
    return "a finite number"
