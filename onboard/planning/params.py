"""Planner parameters (DESIGN §6 "Planning", issue 5).

Lengths in metres, angles in radians, times in seconds. Defaults: the body half-width of the
16-module snake (0.065 m modules, half-width ~0.045 m) plus a margin gives ~0.2 m of inflation;
the creeping gait holds a turn of ~1.1 m radius at u = 12°, 0.47 m at 20° and 0.30 m at 30° (the
steering's limit; docs/control.md "Steering limit"), so the curve aims for 1 m and never goes
below the 0.35 m floor, which the steering can hold for a whole turn-around. The costmap window's
pad (1.5 m) leaves room round the known map for the inflation (0.2 m), the widest clearance tier
(0.15 m) and a 1 m arc; wider pads only add unknown space for the trees to wander in (3 m:
1.2-1.4x the CPU time on the scene views of bench/planning.py, and one 11 m detour round the
outside of the cluttered arena).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator


class PlannerParams(BaseModel):
    """Everything the planner decides; frozen, unknown keys rejected."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    algorithm: Literal["lattice", "rrt_connect", "rrt"] = Field(
        "lattice",
        description="shortest path on a coarse 16-connected lattice (RRT-Connect where it has "
        "none), bidirectional RRT-Connect, or the paper's single-tree RRT",
    )
    lattice_cell_m: float = Field(
        0.1,
        gt=0.0,
        description="the lattice's cell size, grown where the window would have more than "
        "12 000 of them (0.2 m on a 20 m window at 0.05 m)",
    )
    body_half_width_m: float = Field(0.045, gt=0.0, description="half the body's width")
    margin_m: float = Field(0.155, ge=0.0, description="clearance beyond the body half-width")
    goal_clearance_m: float = Field(
        0.1, gt=0.0, description="a goal closer than this to a mapped obstacle is refused"
    )
    unknown_is_free: bool = Field(
        True, description="plan through unmapped cells (optimistic) or treat them as obstacles"
    )
    smoothing_margin_m: float = Field(
        0.15,
        ge=0.0,
        description="extra clearance first asked of the corner path so the arcs have room; "
        "halved, then dropped, when no route or no smooth curve exists with it",
    )
    turn_swing_m: float = Field(
        0.15,
        ge=0.0,
        description="extra room every arc keeps on its outer side, where the body runs in a "
        "turn (its mid-section up to 0.2 m outside the head's path); dropped where no curve "
        "has it",
    )
    turn_swing_behind_m: float = Field(
        0.8,
        ge=0.0,
        description="the stretch of curve before each arc that keeps the arc's outer room too: "
        "the body still lies there as the head turns, and swings out as it bends (up to 0.2 m "
        "at the floor radius, 0.09 m at 1.2 m; 0.09 m and less beyond 0.8 m back)",
    )
    min_turning_radius_m: float = Field(1.0, gt=0.0, description="the radius the curve aims for")
    min_turning_radius_floor_m: float = Field(
        0.35, gt=0.0, description="the tightest radius accepted where 1 m does not fit"
    )
    window_pad_m: float | None = Field(
        1.5,
        ge=0.0,
        description="the costmap covers the known cells and the query's points grown by this "
        "much (outside them lies only unknown space); None: the whole view",
    )
    time_budget_s: float = Field(0.5, gt=0.0, description="safety net on the whole plan() call")
    max_iterations: int = Field(
        20000, gt=0, description="RRT iteration budget per search (keeps results seed-determined)"
    )
    goal_bias: float = Field(0.05, ge=0.0, le=1.0, description="fraction of samples at the goal")
    step_m: float = Field(1.0, gt=0.0, description="RRT extension step")
    seed: int = Field(0, description="default random seed")
    random_shortcuts: int = Field(40, ge=0, description="random shortcut attempts after the greedy")
    pull_passes: int = Field(6, ge=0, description="string-pulling passes over the corners")
    curve_spacing_m: float = Field(0.02, gt=0.0, description="spacing of the curve's samples")
    curvature_search_expansions: int = Field(
        5000,
        ge=0,
        description="where no route's curve leaves along the heading, search curves of lines "
        "and arcs (never below the floor radius) directly, up to this many expansions "
        "(hybrid A*; 0: off)",
    )
    heading_lead_in: bool = Field(
        True, description="leave the start along the robot's heading with a turning arc"
    )
    replan_deviation_m: float = Field(
        0.5, gt=0.0, description="replan when the robot is farther than this from the path"
    )
    new_goal_tolerance_m: float = Field(
        0.05, gt=0.0, description="a goal farther than this from the path's end is a new goal"
    )

    @model_validator(mode="after")
    def _check_radii(self) -> PlannerParams:
        if self.min_turning_radius_floor_m > self.min_turning_radius_m:
            raise ValueError("min_turning_radius_floor_m must not exceed min_turning_radius_m")
        if self.window_pad_m is not None and self.window_pad_m < (
            self.inflation_m + self.smoothing_margin_m
        ):
            raise ValueError(
                "window_pad_m must be at least body_half_width_m + margin_m + smoothing_margin_m"
            )
        return self

    @property
    def inflation_m(self) -> float:
        """Distance from a mapped obstacle that the body's centre line must keep, metres."""
        return self.body_half_width_m + self.margin_m
