"""What the navigator itself decides (the core components have their own parameter sections).

Lengths in metres, times in seconds, frequencies in rad/s.
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class NavigatorParams(BaseModel):
    """What the navigator itself decides (the components have their own parameter sections)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    goal_tolerance_m: float = Field(0.1, gt=0.0, description="arrival radius around the goal")
    max_goal_distance_m: float = Field(100.0, gt=0.0)
    replan_min_interval_s: float = Field(1.0, ge=0.0, description="at most one replan per this")
    follow_temporal_freq_radps: float | None = Field(
        4.0,
        gt=0.0,
        le=20.0,
        description="the gait's w_t while following a target (it must outpace the target); "
        "None keeps the navigation gait",
    )
    yaw_prediction: bool = Field(
        True, description="propagate the SLAM yaw between scans with the IMU's yaw"
    )
    stall_timeout_s: float = Field(
        60.0,
        ge=0.0,
        description="stop and report when the path still to go has not shrunk by "
        "stall_min_progress_m for this long while tracking (stuck against something, or the "
        "pose no longer moves); 0: never",
    )
    stall_min_progress_m: float = Field(
        0.1, gt=0.0, description="the least progress along the path per stall_timeout_s"
    )
    replan_commit_m: float = Field(
        0.5,
        ge=0.0,
        description="a replan for a path found blocked farther ahead than twice this keeps "
        "this much of the current path ahead of the robot and plans on from its end, so the "
        "stretch the robot is about to drive (a turn it is in) does not change under it; "
        "0: always plan from the robot's pose",
    )
    backup_step_m: float = Field(
        0.15,
        ge=0.0,
        description="when the path found for a goal cannot leave along the robot's heading "
        "(an obstacle too close ahead for any arc to turn away from it), or does so only by "
        "giving up part of the margin or its first turn's outer room, creep straight back "
        "this far, tail first, then plan again; only from a standstill with the body straight "
        "and the strip behind the tail clear on the map. 0: never back up",
    )
    backup_max_m: float = Field(
        0.6, ge=0.0, description="the most the robot backs up for one goal, m"
    )
    backup_timeout_s: float = Field(
        30.0,
        gt=0.0,
        description="a back-up that has not covered backup_step_m by then ends anyway, and the "
        "robot plans again from where it is",
    )
    body_length_m: float = Field(
        1.65,
        gt=0.0,
        description="from the head's centre (the LiDAR) to the tail's end, m: the strip this "
        "long plus backup_step_m behind the head must be clear before the robot backs up",
    )
    lead_out_max_m: float = Field(
        1.65,
        ge=0.0,
        description="when the first plan for a goal (from a standstill, the body straight) "
        "turns before the body has left an obstacle lying beside it on that turn's outer side "
        "(where the body swings out as it bends into the turn: within the planner's "
        "turn_swing_m plus clearance) or beside the rear third of it on the inner side (where "
        "the tail curls in: within the clearance), go straight first until it has, up to this "
        "far, and plan the rest from there; only if the strip ahead is clear on the map. "
        "0: never",
    )
    blocked_carry_on_m: float = Field(
        1.0,
        ge=0.0,
        description="when the path check finds the path blocked and the replan finds no new "
        "path, keep tracking the old one while at least this much of it is clear ahead of the "
        "robot (the map grows as it goes, and every map update that still finds it blocked "
        "asks for a replan again); stop once less is left. 0: stop at once",
    )
