"""The mission state machine of the navigator, as a table you can read.

Invariants (each one is tested in tests/onboard/navigator/test_modes.py):

1. The gait runs only in TRACKING, FOLLOWING and BACKING. In every other mode the joint
   targets are the held posture or a ramp down to the resting posture; nothing else moves the
   robot. BACKING creeps straight backwards (the wave reversed), for a bounded distance, and
   is entered only from PLANNING, when the path found cannot leave along the robot's heading
   (an obstacle close ahead) and the strip behind the tail is clear; it always ends in
   PLANNING again (BACKED_UP) or in a mode a command asked for.
2. ESTOP is left only by RELEASE_ESTOP, and only into STOPPED: a released e-stop never moves
   the robot by itself.
3. FAULT is left only by RESUME (the operator's word) and only while no fault is active; it
   goes to STOPPED, and when a goal was active the navigator plans to it afresh from there
   (STOPPED -> PLANNING), so the mission resumes from where the robot stands.
4. ESTOP and FAULT can be entered from every mode; ESTOP wins over FAULT.
5. PLANNING never moves the robot; a replan while TRACKING keeps TRACKING on the old path
   until the new one arrives (that is not a mode change).
6. A transition that is not in the table is refused with the current mode named; it never
   changes the mode.
"""

from __future__ import annotations

from enum import Enum


class Mode(Enum):
    IDLE = "idle"
    PLANNING = "planning"
    TRACKING = "tracking"
    ARRIVED = "arrived"
    FOLLOWING = "following"
    BACKING = "backing"
    STOPPED = "stopped"
    ESTOP = "estop"
    FAULT = "fault"


class Trigger(Enum):
    GOAL = "goal"  # a new goal was accepted
    PLAN_OK = "plan_ok"  # the planner returned a path
    PLAN_FAILED = "plan_failed"  # the planner found no path (reason in the event)
    ARRIVE = "arrive"  # the tracker reached the goal
    BACK_UP = "back_up"  # the path found leaves off the heading: creep back, then plan again
    BACKED_UP = "backed_up"  # the back-up is done (its distance, or its time limit)
    FOLLOW = "follow"  # the operator asked to follow the target
    TARGET_LOST = "target_lost"  # the follower lost the target
    CANCEL = "cancel"  # cancel the goal / the following
    STOP = "stop"  # operator stop, link loss, battery warning stop
    IDLE = "idle"  # set_mode idle
    ESTOP = "estop"
    RELEASE_ESTOP = "release_estop"
    FAULT = "fault"  # a device went stale, the battery hit the cut-off, ...
    RESUME = "resume"  # the operator clears a fault once the devices are healthy


_ALL = tuple(Mode)
_MOVING_OR_READY = (
    Mode.IDLE,
    Mode.PLANNING,
    Mode.TRACKING,
    Mode.ARRIVED,
    Mode.FOLLOWING,
    Mode.BACKING,
    Mode.STOPPED,
)

TRANSITIONS: dict[tuple[Mode, Trigger], Mode] = {
    # goals: accepted from every mode where the robot is not e-stopped or faulted
    **{(m, Trigger.GOAL): Mode.PLANNING for m in _MOVING_OR_READY},
    (Mode.PLANNING, Trigger.PLAN_OK): Mode.TRACKING,
    (Mode.TRACKING, Trigger.PLAN_OK): Mode.TRACKING,  # a replan replaced the path
    (Mode.PLANNING, Trigger.PLAN_FAILED): Mode.STOPPED,
    (Mode.TRACKING, Trigger.PLAN_FAILED): Mode.STOPPED,
    (Mode.TRACKING, Trigger.ARRIVE): Mode.ARRIVED,
    (Mode.PLANNING, Trigger.BACK_UP): Mode.BACKING,
    (Mode.BACKING, Trigger.BACKED_UP): Mode.PLANNING,
    # target following
    **{(m, Trigger.FOLLOW): Mode.FOLLOWING for m in _MOVING_OR_READY},
    (Mode.FOLLOWING, Trigger.TARGET_LOST): Mode.STOPPED,
    # cancel / stop / idle
    (Mode.PLANNING, Trigger.CANCEL): Mode.IDLE,
    (Mode.TRACKING, Trigger.CANCEL): Mode.IDLE,
    (Mode.FOLLOWING, Trigger.CANCEL): Mode.IDLE,
    (Mode.BACKING, Trigger.CANCEL): Mode.IDLE,
    (Mode.ARRIVED, Trigger.CANCEL): Mode.IDLE,
    (Mode.STOPPED, Trigger.CANCEL): Mode.IDLE,
    (Mode.IDLE, Trigger.CANCEL): Mode.IDLE,
    **{(m, Trigger.STOP): Mode.STOPPED for m in _MOVING_OR_READY},
    **{(m, Trigger.IDLE): Mode.IDLE for m in _MOVING_OR_READY},
    # safety: e-stop from anywhere, fault from anywhere but e-stop
    **{(m, Trigger.ESTOP): Mode.ESTOP for m in _ALL},
    (Mode.ESTOP, Trigger.RELEASE_ESTOP): Mode.STOPPED,
    **{(m, Trigger.FAULT): Mode.FAULT for m in _ALL if m is not Mode.ESTOP},
    (Mode.FAULT, Trigger.RESUME): Mode.STOPPED,
}

# Modes in which the creeping gait runs (invariant 1).
GAIT_MODES = frozenset({Mode.TRACKING, Mode.FOLLOWING, Mode.BACKING})
# Modes in which the joint targets are frozen where they are (no ramp: hold the posture).
HOLD_MODES = frozenset({Mode.ESTOP, Mode.FAULT})


def next_mode(mode: Mode, trigger: Trigger) -> Mode | None:
    """The mode after ``trigger`` in ``mode``, or None when the table has no such transition."""
    return TRANSITIONS.get((mode, trigger))
