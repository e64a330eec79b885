"""Exploration: the navigator's ``explore`` task, as a small state machine of its own.

The explorer decides *where to go next*; the navigator plans, tracks and stops exactly as for an
operator's goal. Its states:

=========== ================================================================================
CHOOSING     waiting for a frontier decision (``onboard.planning.frontiers``, run in the
             service's worker; ``wants_decision``)
TRAVELLING   driving to the chosen frontier's goal; while the map grows the decision is taken
             again every ``redecide_interval_s``, and the robot turns to another frontier only
             when its own has gone (explored, or no longer reachable)
RETURNING    no reachable frontier left (or a limit reached) and ``return_home``: driving to
             where the exploration started
DONE         finished; ``done_reason`` says why (the navigator says it in an event, the
             service saves the map)
=========== ================================================================================

Invariants: the explorer never moves the robot itself (it only names goals, which the navigator
plans like any other); a goal the planner fails on, and a goal reached, is put aside
(``excluded``) and never chosen again (a frontier still there once its goal is reached is one
the LiDAR cannot see into from there); the explorer ends on an operator's stop, cancel, idle or
e-stop (a released e-stop must not move the robot), and carries on after a fault once the
operator resumes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import Enum

from pydantic import BaseModel, ConfigDict, Field

from onboard.planning.frontiers import Frontier, FrontierChoice

__all__ = ["ExploreAction", "ExplorePhase", "Explorer", "ExplorerParams"]


class ExplorerParams(BaseModel):
    """How the exploration task runs (the frontiers' own weighing: ``ExploreParams``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    return_home: bool = Field(True, description="drive back to the start when done")
    max_duration_s: float = Field(
        0.0, ge=0.0, le=1e6, description="end the exploration after this long; 0: no limit"
    )
    max_known_area_m2: float = Field(
        0.0, ge=0.0, le=1e7, description="end it once the map knows this much area; 0: no limit"
    )
    redecide_interval_s: float = Field(
        10.0, gt=0.0, le=600.0, description="while travelling, look at the frontiers this often"
    )
    same_frontier_m: float = Field(
        0.8, gt=0.0, description="a new decision's goal this near the current one is the same"
    )
    max_plan_failures: int = Field(
        30, ge=1, le=10000, description="end the exploration after this many failed plans"
    )


class ExplorePhase(Enum):
    CHOOSING = "choosing"
    TRAVELLING = "travelling"
    RETURNING = "returning"
    DONE = "done"


@dataclass(frozen=True, slots=True)
class ExploreAction:
    """What the navigator does with a decision: go to ``goal`` (a frontier or home), keep
    going (``goal`` None and not ``done``), or finish (``done``)."""

    goal: tuple[float, float] | None
    done: bool = False
    message: str = ""
    frontier: Frontier | None = None


@dataclass(slots=True)
class Explorer:
    """One exploration, from ``start_xy`` at ``started_s``."""

    params: ExplorerParams
    start_xy: tuple[float, float]
    started_s: float
    phase: ExplorePhase = ExplorePhase.CHOOSING
    goal: tuple[float, float] | None = None
    excluded: list[tuple[float, float]] = field(default_factory=list)
    chosen: list[tuple[float, Frontier]] = field(default_factory=list)
    plan_failures: int = 0
    done_reason: str = ""
    done_s: float | None = None
    last_decision_s: float = -math.inf
    _pending: bool = True

    def wants_decision(self, t_s: float) -> bool:
        """Whether a frontier decision should be computed now."""
        if self.phase in (ExplorePhase.DONE, ExplorePhase.RETURNING):
            return False
        if self._pending:
            return True
        return (
            self.phase is ExplorePhase.TRAVELLING
            and t_s - self.last_decision_s >= self.params.redecide_interval_s
        )

    def taken(self, t_s: float) -> None:
        """A decision was asked for (one at a time)."""
        self._pending = False
        self.last_decision_s = t_s

    def _limit(self, t_s: float, known_area_m2: float) -> str:
        p = self.params
        if p.max_duration_s > 0.0 and t_s - self.started_s >= p.max_duration_s:
            return f"time limit ({p.max_duration_s:.0f} s)"
        if p.max_known_area_m2 > 0.0 and known_area_m2 >= p.max_known_area_m2:
            return f"known area limit ({p.max_known_area_m2:.0f} m²)"
        if self.plan_failures >= p.max_plan_failures:
            return f"{self.plan_failures} failed plans"
        return ""

    def on_choice(self, choice: FrontierChoice, t_s: float, known_area_m2: float) -> ExploreAction:
        """The decision's frontiers (best first): where to go now."""
        if self.phase in (ExplorePhase.DONE, ExplorePhase.RETURNING):
            return ExploreAction(None)
        limit = self._limit(t_s, known_area_m2)
        best = choice.best
        if limit or best is None:
            why = limit or {
                "no_frontier": "no frontier left",
                "unreachable": "no reachable frontier left",
                "robot_blocked": "the robot has no clear cell around it",
            }.get(choice.reason, choice.reason or "no frontier left")
            return self._finish(why, t_s)
        if self.phase is ExplorePhase.TRAVELLING and self.goal is not None:
            still = any(
                math.dist(f.goal, self.goal) <= self.params.same_frontier_m
                for f in choice.frontiers
            )
            if still:
                return ExploreAction(None)  # its frontier is still there: keep going
        self.goal = best.goal
        self.phase = ExplorePhase.TRAVELLING
        self.chosen.append((t_s, best))
        return ExploreAction(
            best.goal,
            message=(
                f"frontier at ({best.goal[0]:.2f}, {best.goal[1]:.2f}): {best.length_m:.1f} m "
                f"long, {best.gain_m2:.1f} m² unknown within reach, route {best.route_m:.1f} m, "
                f"turn {math.degrees(best.turn_rad):.0f}°"
                f"{'' if len(choice.frontiers) == 1 else f'; best of {len(choice.frontiers)}'}"
            ),
            frontier=best,
        )

    def _finish(self, why: str, t_s: float) -> ExploreAction:
        if self.params.return_home:
            self.phase = ExplorePhase.RETURNING
            self.goal = self.start_xy
            self.done_reason = why
            return ExploreAction(
                self.start_xy,
                message=f"{why}: returning to the start "
                f"({self.start_xy[0]:.2f}, {self.start_xy[1]:.2f})",
            )
        return self._done(why, t_s)

    def _done(self, why: str, t_s: float) -> ExploreAction:
        self.phase = ExplorePhase.DONE
        self.done_reason = why
        self.done_s = t_s
        self.goal = None
        return ExploreAction(None, done=True, message=f"exploration done: {why}")

    def on_arrived(self, t_s: float) -> ExploreAction | None:
        """The navigator reached the explorer's goal. Its frontier is done with: what is left
        of it (a frontier the LiDAR cannot see into from there) is put aside, or the robot
        would choose it again and again where it stands."""
        if self.phase is ExplorePhase.RETURNING:
            return self._done(f"{self.done_reason}; back at the start", t_s)
        if self.phase is ExplorePhase.TRAVELLING:
            if self.goal is not None:
                self.excluded.append(self.goal)
            self.goal = None
            self.phase = ExplorePhase.CHOOSING
            self._pending = True
        return None

    def on_plan_failed(self, t_s: float) -> ExploreAction | None:
        """The planner found no way to the explorer's goal: put it aside and choose again."""
        self.plan_failures += 1
        if self.phase is ExplorePhase.RETURNING:
            return self._done(f"{self.done_reason}; the start cannot be reached", t_s)
        if self.goal is not None:
            self.excluded.append(self.goal)
        self.goal = None
        self.phase = ExplorePhase.CHOOSING
        self._pending = True
        return None

    def end(self, why: str, t_s: float) -> ExploreAction:
        """Ended from outside (an operator's command)."""
        return self._done(why, t_s)
