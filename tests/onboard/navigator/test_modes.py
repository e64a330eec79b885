"""The invariants written at the top of onboard/navigator/modes.py, checked on the table."""

from __future__ import annotations

import itertools

from onboard.navigator.modes import (
    GAIT_MODES,
    HOLD_MODES,
    TRANSITIONS,
    Mode,
    Trigger,
    next_mode,
)


def test_estop_is_reachable_from_every_mode() -> None:
    for mode in Mode:
        assert next_mode(mode, Trigger.ESTOP) is Mode.ESTOP


def test_fault_is_reachable_from_every_mode_but_estop_wins() -> None:
    for mode in Mode:
        expected = None if mode is Mode.ESTOP else Mode.FAULT
        assert next_mode(mode, Trigger.FAULT) is expected


def test_estop_is_left_only_by_release_and_only_into_stopped() -> None:
    exits = {
        (t, new) for (m, t), new in TRANSITIONS.items() if m is Mode.ESTOP and new is not Mode.ESTOP
    }
    assert exits == {(Trigger.RELEASE_ESTOP, Mode.STOPPED)}
    assert Mode.STOPPED not in GAIT_MODES


def test_fault_is_left_only_by_resume_into_stopped() -> None:
    exits = {
        (t, new) for (m, t), new in TRANSITIONS.items() if m is Mode.FAULT and new is not Mode.FAULT
    }
    assert exits == {(Trigger.ESTOP, Mode.ESTOP), (Trigger.RESUME, Mode.STOPPED)}


def test_no_trigger_leads_from_a_hold_mode_straight_into_motion() -> None:
    for (mode, _), new in TRANSITIONS.items():
        if mode in HOLD_MODES:
            assert new not in GAIT_MODES


def test_planning_never_moves_and_only_plan_ok_starts_tracking() -> None:
    assert Mode.PLANNING not in GAIT_MODES
    into_tracking = {(m, t) for (m, t), new in TRANSITIONS.items() if new is Mode.TRACKING}
    assert into_tracking == {
        (Mode.PLANNING, Trigger.PLAN_OK),
        (Mode.TRACKING, Trigger.PLAN_OK),
    }


def test_transitions_not_in_the_table_are_refused() -> None:
    refused = [(m, t) for m, t in itertools.product(Mode, Trigger) if (m, t) not in TRANSITIONS]
    assert refused, "the table should not be total"
    for m, t in refused:
        assert next_mode(m, t) is None
    assert next_mode(Mode.IDLE, Trigger.ARRIVE) is None
    assert next_mode(Mode.ESTOP, Trigger.GOAL) is None


def test_backing_is_entered_only_from_planning_and_ends_in_planning() -> None:
    assert Mode.BACKING in GAIT_MODES
    into = {(m, t) for (m, t), new in TRANSITIONS.items() if new is Mode.BACKING}
    assert into == {(Mode.PLANNING, Trigger.BACK_UP)}
    out = {
        (t, new)
        for (m, t), new in TRANSITIONS.items()
        if m is Mode.BACKING and new is not Mode.BACKING
    }
    assert out == {
        (Trigger.BACKED_UP, Mode.PLANNING),
        (Trigger.GOAL, Mode.PLANNING),
        (Trigger.FOLLOW, Mode.FOLLOWING),
        (Trigger.CANCEL, Mode.IDLE),
        (Trigger.STOP, Mode.STOPPED),
        (Trigger.IDLE, Mode.IDLE),
        (Trigger.ESTOP, Mode.ESTOP),
        (Trigger.FAULT, Mode.FAULT),
    }
