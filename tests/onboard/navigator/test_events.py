"""The navigator's event kinds are the uplink's, by name."""

from __future__ import annotations

from onboard.navigator import NavEvent, NavEventKind
from protocol.uplink import EventKind


def test_every_navigator_event_kind_travels_as_the_uplink_kind_of_that_name() -> None:
    for kind in NavEventKind:
        assert EventKind(kind).value == kind.value
        assert EventKind(kind).name == kind.name


def test_event_kinds_compare_and_print_as_their_wire_strings() -> None:
    event = NavEvent(1.0, NavEventKind.GOAL_REACHED, "at the goal")
    assert event.kind == "goal_reached" and f"{event.kind}" == "goal_reached"
