"""Backing up: when to creep straight back, tail first, and when a back-up is over.

A first plan from a standstill can be squeezed: an obstacle close ahead leaves no arc that
turns away from it along the robot's heading, or only one that gives up part of the planner's
margin or its first turn's outer room (``NavigatorParams.backup_step_m``). Backing up a step
changes that turn; the navigator then plans again (Mode.BACKING, invariant 1 of
:mod:`onboard.navigator.modes`). The same strip check lets the target follower back away from
a target that came too near. Pure functions: the navigator passes what they need and applies
what they return. Lengths in metres, times in seconds, poses in the map frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from onboard.datatypes import OccupancyView, Pose2D
from onboard.navigator.params import NavigatorParams
from onboard.planning import PlannerParams, PlanResult, PlanStats
from onboard.planning.footprint import STRAIGHT_BODY_RAD, Strip, clear_behind, tail_pose

# Backing away from a too-near target, the strip checked behind the tail end is this much
# longer than backup_step_m.
TAIL_MARGIN_M = 0.15


@dataclass(frozen=True, slots=True)
class BackUp:
    """Creep ``step_m`` straight back before taking the plan, because it is ``why``."""

    why: str
    step_m: float

    def message(self, result: PlanResult) -> str:
        return (
            f"the path found ({result.describe()}) {self.why}: an obstacle is too close "
            f"ahead; backing up {self.step_m:.2f} m, tail first, to plan again from there"
        )


def squeezed(stats: PlanStats, *, turn_swing_m: float, body_length_m: float) -> str:
    """Why backing up may give a better plan than the one ``stats`` describe ("" if nothing):
    its curve cannot leave along the heading, or does so only by giving up part of the margin,
    or its arcs lose the outer room the planner wants (``turn_swing_m``, where the body swings
    out in a turn) within a body length of the start, where backing up changes the turn."""
    if not stats.heading_aligned:
        return "cannot leave along the heading"
    if stats.clearance_margin_m < 0.0:
        return "leaves along the heading only by giving up part of the clearance margin"
    if stats.turn_swing_m < turn_swing_m and stats.outer_room_lost_m <= body_length_m:
        return "keeps no room for the body's swing in its first turn"
    return ""


def decide_back_up(
    result: PlanResult,
    *,
    params: NavigatorParams,
    planner: PlannerParams,
    backed_m: float,
    steering_rad: float,
    view: OccupancyView | None,
    pose: Pose2D,
) -> BackUp | None:
    """Whether to creep back before taking ``result``, a first plan from a standstill: it is
    squeezed (``squeezed``), back-up distance is left for this goal (``backed_m`` used of
    ``backup_max_m``), the body is straight (``steering_rad``, the yaw joints, near 0) and the
    strip behind it, a body length and a step long, is clear on ``view``."""
    why = squeezed(
        result.stats, turn_swing_m=planner.turn_swing_m, body_length_m=params.body_length_m
    )
    step = params.backup_step_m
    if not why or not planner.heading_lead_in or step <= 0.0:
        return None
    if backed_m + step > params.backup_max_m + 1e-9:
        return None
    if abs(steering_rad) > STRAIGHT_BODY_RAD or view is None:
        return None
    if not clear_behind(view, pose, params.body_length_m + step, Strip.of(planner)):
        return None
    return BackUp(why, step)


def backed_m(start: Pose2D | None, pose: Pose2D) -> float:
    """How far ``pose`` lies straight back from ``start`` along its heading (m; 0 without one)."""
    if start is None:
        return 0.0
    return -(
        (pose.x_m - start.x_m) * math.cos(start.yaw_rad)
        + (pose.y_m - start.y_m) * math.sin(start.yaw_rad)
    )


def back_up_over(back_m: float, elapsed_s: float, params: NavigatorParams) -> str | None:
    """How a back-up that has come ``back_m`` in ``elapsed_s`` ends now ("done" once it covered
    its step, "time limit reached" after ``backup_timeout_s``), or None while it goes on."""
    if back_m >= params.backup_step_m:
        return "done"
    if elapsed_s >= params.backup_timeout_s:
        return "time limit reached"
    return None


def room_to_back(
    view: OccupancyView, pose: Pose2D, back_m: float, params: NavigatorParams, strip: Strip
) -> bool:
    """While backing up: the strip the body still backs into (its length and what is left of
    the step, ``back_m`` come) is clear on a new map."""
    left = max(0.0, params.backup_step_m - back_m)
    return clear_behind(view, pose, params.body_length_m + left, strip)


def back_away_clear(
    view: OccupancyView,
    pose: Pose2D,
    trail: Sequence[tuple[float, float]],
    params: NavigatorParams,
    strip: Strip,
) -> bool:
    """Whether the follower may back away from a too-near target: the strip the tail backs
    into (``backup_step_m`` and ``TAIL_MARGIN_M`` on from the tail end, along the body's own
    track ``trail``: tail first, the body retraces it) is clear. Before the head has come a
    body length the body lies straight behind it, and the strip is checked from the head."""
    tail = tail_pose(trail, pose, params.body_length_m)
    if tail is None:
        return clear_behind(view, pose, params.body_length_m + params.backup_step_m, strip)
    return clear_behind(view, tail, params.backup_step_m + TAIL_MARGIN_M, strip)
