"""What the planner answers: a path or a typed failure, with statistics; replan reasons.

Failures are values, not exceptions: the navigator maps them to its events and the uplink's
error codes in one place (``PlanResult.describe()`` gives the operator's sentence).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum, StrEnum

from onboard.datatypes import Path


class PlanStatus(Enum):
    OK = "ok"
    INVALID_INPUT = "invalid_input"  # a non-finite start or goal
    START_OUTSIDE_MAP = "start_outside_map"
    START_IN_OBSTACLE = "start_in_obstacle"  # the start cell is within the body half-width
    GOAL_OUTSIDE_MAP = "goal_outside_map"
    GOAL_IN_OBSTACLE = "goal_in_obstacle"  # the goal is closer than goal_clearance_m
    NO_ROUTE = "no_route"  # none found within the iteration / time budget
    CANNOT_SMOOTH = "cannot_smooth"  # routes found, but no corner fits an arc >= the floor


class ReplanReason(StrEnum):
    BLOCKED = "blocked"  # a map update put an obstacle on the remaining path
    DEVIATED = "deviated"  # the robot is farther than replan_deviation_m from the path
    NEW_GOAL = "new_goal"  # the goal is not where the path ends


@dataclass(frozen=True, slots=True)
class PlanStats:
    """How the answer was reached. Lengths in metres, times in seconds (wall clock)."""

    planning_time_s: float = 0.0
    iterations: int = 0  # tree-search iterations over all attempts
    tree_nodes: int = 0
    attempts: int = 0  # clearance tiers tried
    timed_out: bool = False  # the time budget (not the iteration budget) cut a search
    clearance_margin_m: float = math.nan  # extra clearance the chosen route was planned with
    turn_swing_m: float = math.nan  # extra room its arcs keep on their outer side (0: none)
    # how far along the curve the first stretch of arc without ``turn_swing_m`` of outer room
    # begins (inf: none; when ``turn_swing_m`` is 0, the room the planner wants is checked)
    outer_room_lost_m: float = math.nan
    min_radius_m: float = math.nan  # tightest arc of the curve (inf: straight)
    heading_aligned: bool = False  # the curve leaves the start along the robot's heading
    lead_in_radius_m: float = math.nan  # the start arc's radius (inf: no arc needed or none fit)
    route_length_m: float = math.nan  # the corner path's length


@dataclass(frozen=True, slots=True)
class PlanResult:
    status: PlanStatus
    path: Path | None = None
    stats: PlanStats = PlanStats()
    message: str = ""

    @property
    def ok(self) -> bool:
        return self.status is PlanStatus.OK

    @property
    def planning_time_s(self) -> float:
        return self.stats.planning_time_s

    def describe(self) -> str:
        """One sentence for the operator."""
        if self.ok and self.path is not None:
            return (
                f"path of {self.path.length_m():.2f} m, tightest radius "
                f"{self.stats.min_radius_m:.2f} m, planned in {self.planning_time_s * 1e3:.0f} ms"
            )
        return f"{self.status.value}: {self.message}" if self.message else self.status.value
