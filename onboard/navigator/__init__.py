"""The mission state machine (``modes``) and the navigator that wires the core together."""

from onboard.navigator.modes import GAIT_MODES, HOLD_MODES, TRANSITIONS, Mode, Trigger, next_mode
from onboard.navigator.navigator import (
    Fault,
    NavEvent,
    Navigator,
    NavigatorParams,
    PlanRequest,
    TickOutput,
)

__all__ = [
    "GAIT_MODES",
    "HOLD_MODES",
    "TRANSITIONS",
    "Fault",
    "Mode",
    "NavEvent",
    "Navigator",
    "NavigatorParams",
    "PlanRequest",
    "TickOutput",
    "Trigger",
    "next_mode",
]
