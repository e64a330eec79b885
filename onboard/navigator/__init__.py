"""The mission state machine (``modes``) and the navigator that wires the core together; the
navigator's deciders (``replan``, ``backup``, ``leadout``) beside it."""

from onboard.navigator.events import NavEvent, NavEventKind
from onboard.navigator.modes import GAIT_MODES, HOLD_MODES, TRANSITIONS, Mode, Trigger, next_mode
from onboard.navigator.navigator import Fault, Navigator, TickOutput
from onboard.navigator.params import NavigatorParams
from onboard.navigator.replan import PlanReason, PlanRequest

__all__ = [
    "GAIT_MODES",
    "HOLD_MODES",
    "TRANSITIONS",
    "Fault",
    "Mode",
    "NavEvent",
    "NavEventKind",
    "Navigator",
    "NavigatorParams",
    "PlanReason",
    "PlanRequest",
    "TickOutput",
    "Trigger",
    "next_mode",
]
