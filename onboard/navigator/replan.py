"""Plan requests and the verdict on the planner's answer.

The navigator asks for a plan (:class:`PlanRequest`, with a :class:`PlanReason`) and the
service's worker answers with a :class:`~onboard.planning.PlanResult`. :func:`plan_verdict`
decides what the answer means for the robot, from the request and a :class:`Situation` (what
the navigator knows when it arrives), and returns one small frozen decision the navigator
applies:

- :class:`Stale`: superseded (a newer goal or request, or planned on from a path no longer
  tracked): dropped;
- :class:`AskAgain`: planned on from a point ahead of the robot, none found: plan again from
  the robot's pose before giving anything up;
- :class:`BackUpFirst` / :class:`LeadOutFirst`: a first plan that is squeezed
  (:mod:`onboard.navigator.backup`) or turns too soon (:mod:`onboard.navigator.leadout`);
- :class:`TakePath`: track this path (stitched onto the stretch kept or the lead-out);
- :class:`CarryOn`: no new path, but the old one is clear far enough ahead while more map can
  still show a way (``NavigatorParams.blocked_carry_on_m``);
- :class:`GiveUp`: planning failed; the robot stops and the operator decides.

Lengths in metres, poses in the map frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from onboard.datatypes import OccupancyView, Path, Pose2D
from onboard.navigator.backup import BackUp, decide_back_up
from onboard.navigator.leadout import LeadOut, decide_lead_out
from onboard.navigator.modes import Mode
from onboard.navigator.params import NavigatorParams
from onboard.planning import PlannerParams, PlanResult, PlanStatus, ReplanReason
from onboard.planning.footprint import arc_length_at, length_m, stitched


class PlanReason(StrEnum):
    """Why the navigator asks for a plan (said in its "replanning: ..." events)."""

    NEW_GOAL = "new goal"
    RESUME = "resume"
    EXPLORING = "exploring"
    BACKED_UP = "backed up"
    LEAD_OUT = "lead-out"
    PATH_BLOCKED = "the path check says blocked"
    PATH_DEVIATED = "the path check says deviated"
    PATH_GOAL_MOVED = "the path check says new_goal"
    TURNED_ROUND = "the robot has turned round to a path it could not leave along"

    @classmethod
    def after_check(cls, check: ReplanReason) -> PlanReason:
        """The reason for a replan the planner's path check asked for."""
        return _AFTER_CHECK[check]


_AFTER_CHECK = {
    ReplanReason.BLOCKED: PlanReason.PATH_BLOCKED,
    ReplanReason.DEVIATED: PlanReason.PATH_DEVIATED,
    ReplanReason.NEW_GOAL: PlanReason.PATH_GOAL_MOVED,
}


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """A planning job for the service's worker: plan from ``start`` to ``goal`` on ``view``."""

    request_id: int
    start: Pose2D
    goal: tuple[float, float]
    reason: PlanReason
    # Set when ``start`` is a point ahead on the path being tracked (the navigator's own
    # business): the index of that point on the path's curve, and the path itself.
    commit_index: int | None = None
    commit_path: Path | None = None
    # Set when ``start`` is the end of a straight lead-out from the robot's pose (see
    # ``NavigatorParams.lead_out_max_m``): that line, and the plan from the robot's pose to
    # fall back on if none is found from its end.
    lead_out: Path | None = None
    fallback: PlanResult | None = None


@dataclass(frozen=True, slots=True)
class Situation:
    """What the navigator knows when a plan arrives."""

    mode: Mode
    goal: tuple[float, float] | None
    queued: bool  # a newer request waits to be taken
    path: Path | None  # the path being tracked
    progress_index: int  # the tracker's progress on ``path.curve``
    clear_ahead_m: float  # path clear ahead of the robot (inf: all; 0: not tracking)
    backed_m: float  # backed up for this goal so far
    steering_rad: float  # the yaw joints' bend
    view: OccupancyView | None
    pose: Pose2D  # the robot's (head's)


@dataclass(frozen=True, slots=True)
class Stale:
    pass


@dataclass(frozen=True, slots=True)
class AskAgain:
    reason: PlanReason


@dataclass(frozen=True, slots=True)
class BackUpFirst:
    back_up: BackUp
    result: PlanResult


@dataclass(frozen=True, slots=True)
class LeadOutFirst:
    lead_out: LeadOut
    result: PlanResult


@dataclass(frozen=True, slots=True)
class TakePath:
    path: Path
    message: str  # the path_planned event's
    note: str = ""  # said first (the lead-out's fallback taken)
    # The curve does not leave along the robot's heading (the planner's last resort): the
    # robot swings wide of its first edge as it turns to it, off the planned curve.
    swings: bool = False


@dataclass(frozen=True, slots=True)
class CarryOn:
    why: str  # the planner's verdict
    clear_m: float  # of the old path ahead of the robot
    note: str = ""


@dataclass(frozen=True, slots=True)
class GiveUp:
    why: str  # the planner's verdict
    note: str = ""


Verdict = Stale | AskAgain | BackUpFirst | LeadOutFirst | TakePath | CarryOn | GiveUp


def plan_verdict(
    req: PlanRequest,
    result: PlanResult,
    now: Situation,
    params: NavigatorParams,
    planner: PlannerParams,
) -> Verdict:
    """What the answer ``result`` to ``req`` means now (see the module's docstring)."""
    if _stale(req, now):
        return Stale()
    committed = req.commit_index is not None
    if committed and result.path is None:
        return AskAgain(req.reason)
    if req.lead_out is None and result.path is not None and now.mode is Mode.PLANNING:
        first = _before_first_plan(result, now, params, planner)
        if first is not None:
            return first
    return _answer(req, result, now, params)


def _stale(req: PlanRequest, now: Situation) -> bool:
    if now.goal is None or now.mode not in (Mode.PLANNING, Mode.TRACKING):
        return True
    if req.goal != now.goal or now.queued:
        return True  # superseded: a newer goal or replan is queued
    # planned on from a path no longer tracked
    return req.commit_index is not None and (
        req.commit_path is not now.path or now.mode is not Mode.TRACKING
    )


def _before_first_plan(
    result: PlanResult, now: Situation, params: NavigatorParams, planner: PlannerParams
) -> BackUpFirst | LeadOutFirst | None:
    back = decide_back_up(
        result,
        params=params,
        planner=planner,
        backed_m=now.backed_m,
        steering_rad=now.steering_rad,
        view=now.view,
        pose=now.pose,
    )
    if back is not None:
        return BackUpFirst(back, result)
    lead = decide_lead_out(
        result,
        params=params,
        planner=planner,
        steering_rad=now.steering_rad,
        view=now.view,
        pose=now.pose,
    )
    return None if lead is None else LeadOutFirst(lead, result)


def _answer(
    req: PlanRequest, result: PlanResult, now: Situation, params: NavigatorParams
) -> TakePath | CarryOn | GiveUp:
    note = lead = ""
    if req.lead_out is not None:
        if result.path is None and req.fallback is not None:
            note = (
                f"no path from the end of the straight lead-out ({result.describe()}); "
                "taking the one from the robot's pose"
            )
            result = req.fallback
        elif result.path is not None:
            lead = f" after {length_m(req.lead_out.curve):.2f} m straight ahead"
    path = result.path
    if path is None:
        return _no_path(result, now, params, note)
    kept = ""
    if req.commit_index is not None and now.path is not None:
        path = stitched(now.path, now.progress_index, req.commit_index, path)
        kept = f"; the next {params.replan_commit_m:.2f} m of the last path kept"
    elif lead and req.lead_out is not None:
        path = stitched(req.lead_out, 0, req.lead_out.curve.shape[0] - 1, path)
    # planned from the robot's pose (not on from a point ahead or a lead-out's end)
    swings = not result.stats.heading_aligned and req.commit_index is None and not lead
    return TakePath(path, result.describe() + lead + kept, note, swings)


def _no_path(
    result: PlanResult, now: Situation, params: NavigatorParams, note: str
) -> CarryOn | GiveUp:
    # Only where more map can show a way: routes without a smooth curve (the room for the
    # arcs may lie beyond what is seen), or a search cut short by its budget. No route through
    # unknown space taken as free is final: more map only adds walls.
    hopeful = result.status is PlanStatus.CANNOT_SMOOTH or (
        result.status is PlanStatus.NO_ROUTE and result.stats.timed_out
    )
    keep = params.blocked_carry_on_m
    if now.mode is Mode.TRACKING and hopeful and keep > 0.0 and now.clear_ahead_m > keep:
        # The path is blocked far ahead: the part before the block is still safe, and the
        # robot sees more of the map as it goes (an optimistic plan through unknown space
        # meets walls one scan at a time). Every map update that still finds it blocked asks
        # for a replan again; the navigator stops the robot once less than
        # blocked_carry_on_m of it is clear.
        return CarryOn(result.describe(), now.clear_ahead_m, note)
    # Otherwise the replan was asked for because the path is blocked near the robot or the
    # robot left it, so carrying on along it is not safe. The planner is deterministic for a
    # map, so retrying at once would only repeat the answer; the operator decides (a new
    # goal, or the same one once the map changed).
    return GiveUp(result.describe(), note)


def commit_point(
    path: Path, progress_index: int, progress_m: float, keep_m: float, clear_ahead_m: float
) -> tuple[Pose2D, int] | None:
    """The pose ``keep_m`` ahead of the robot (at ``progress_m`` along ``path``, on the segment
    that starts at sample ``progress_index``) on the path being tracked (the curve's tangent
    there) and its index on the curve, when the path is clear for twice that
    (``clear_ahead_m``) and goes on beyond it; else None."""
    if keep_m <= 0.0 or clear_ahead_m < 2.0 * keep_m:
        return None
    curve = path.curve
    i0 = progress_index
    seg = np.hypot(*np.diff(curve[i0:], axis=0).T)
    along = np.cumsum(seg)
    # the projection lies on segment i0; measure from the sample that starts it
    k = int(np.searchsorted(along, keep_m + (progress_m - arc_length_at(path, i0))))
    i = i0 + k + 1
    if i >= curve.shape[0] - 1:
        return None  # the goal is about as near: plan from the robot
    dx, dy = curve[i + 1] - curve[i]
    pose = Pose2D(float(curve[i, 0]), float(curve[i, 1]), math.atan2(float(dy), float(dx)))
    return pose, i
