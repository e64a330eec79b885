"""The straight lead-out: go straight ahead first when the first turn would come too soon.

A first plan from a standstill with the body straight may turn before the body has left an
obstacle lying beside it where it moves sideways in that turn (the turn's outer side, where the
mid-section swings out, or the inner side beside the tail, where it curls in:
:func:`onboard.planning.footprint.nearest_beside`). Then the robot drives straight ahead until
the body is past it, up to ``NavigatorParams.lead_out_max_m``, and the rest is planned from the
end of that line. A pure function: the navigator queues the plan it returns.
Lengths in metres, poses in the map frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from onboard.datatypes import OccupancyView, Path, Pose2D
from onboard.navigator.params import NavigatorParams
from onboard.planning import PlannerParams, PlanResult
from onboard.planning.footprint import (
    STRAIGHT_BODY_RAD,
    BesideBody,
    Strip,
    clear_behind,
    first_turn,
    nearest_beside,
    straight_ahead,
)

LEAD_OUT_MARGIN_M = 0.1  # the lead-out goes this much past where the body clears


@dataclass(frozen=True, slots=True)
class LeadOut:
    """Drive ``line`` (straight ahead of the robot, ending at ``end``) before the plan's first
    turn ``turn_at_m`` along it, because of the obstacle ``beside`` the body."""

    line: Path
    end: Pose2D
    length_m: float
    turn_at_m: float
    beside: BesideBody

    def message(self, result: PlanResult) -> str:
        return (
            f"the path found ({result.describe()}) turns {self.turn_at_m:.2f} m ahead, while "
            f"an obstacle lies {self.beside.behind_m:.2f} m behind the head "
            f"{self.beside.describe()} in that turn: going {self.length_m:.2f} m straight "
            "ahead first"
        )


def decide_lead_out(
    result: PlanResult,
    *,
    params: NavigatorParams,
    planner: PlannerParams,
    steering_rad: float,
    view: OccupancyView | None,
    pose: Pose2D,
) -> LeadOut | None:
    """The lead-out to drive before ``result``'s path (a first plan from a standstill), or
    None when the path needs none, the body is bent (``steering_rad``), the line would be
    longer than ``lead_out_max_m`` or the strip ahead is not clear on ``view``."""
    path = result.path
    if (
        params.lead_out_max_m <= 0.0
        or path is None
        or path.curvature_per_m is None
        or view is None
        or abs(steering_rad) > STRAIGHT_BODY_RAD
    ):
        return None
    turn = first_turn(path)
    if turn is None:
        return None
    turn_at_m, left = turn
    strip = Strip.of(planner)
    body = params.body_length_m
    beside = nearest_beside(
        view, pose, left, body_length_m=body, swing_m=planner.turn_swing_m, strip=strip
    )
    if beside is None or turn_at_m >= body - beside.behind_m:
        return None  # nothing beside the body, or the body is past it by that turn
    length = body - beside.behind_m + LEAD_OUT_MARGIN_M
    if length > params.lead_out_max_m + 1e-9:
        return None
    ahead = Pose2D(pose.x_m, pose.y_m, pose.yaw_rad + math.pi)
    if not clear_behind(view, ahead, length, strip):
        return None  # the strip ahead is not clear: take the plan as it is
    c, sn = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
    end = Pose2D(pose.x_m + length * c, pose.y_m + length * sn, pose.yaw_rad)
    line = straight_ahead(pose, length, planner.curve_spacing_m)
    return LeadOut(line, end, length, turn_at_m, beside)
