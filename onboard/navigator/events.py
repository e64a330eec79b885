"""What the navigator tells the operator: event kinds and events.

The kinds are a subset of the uplink's (``protocol.uplink.EventKind``) with the same strings,
so the service's adapter maps each one to the wire kind of that name; the navigator, part of
the pure core, does not import the wire format.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class NavEventKind(StrEnum):
    GOAL_ACCEPTED = "goal_accepted"
    GOAL_REACHED = "goal_reached"
    GOAL_CANCELLED = "goal_cancelled"
    PATH_PLANNED = "path_planned"
    PLANNING_FAILED = "planning_failed"
    TARGET_LOST = "target_lost"
    MODE_CHANGED = "mode_changed"
    STOPPED = "stopped"
    ESTOP = "estop"
    ESTOP_RELEASED = "estop_released"
    FAULT_RAISED = "fault_raised"
    FAULT_CLEARED = "fault_cleared"
    FRONTIER_CHOSEN = "frontier_chosen"
    EXPLORATION_DONE = "exploration_done"
    INFO = "info"


@dataclass(frozen=True, slots=True)
class NavEvent:
    """Something the operator should hear about (goal reached, planning failed, fault, ...);
    ``stamp_s`` the navigator's time (s)."""

    stamp_s: float
    kind: NavEventKind
    message: str
