"""The navigator: the mission state machine wired to the core (SLAM pose, planner, LOS/PD, gait,
head stabiliser, target follower).

Pure and synchronous: the service calls it with the current time and the latest inputs and
gets joint targets back each control tick. It does no I/O and starts no threads; the heavy
work (scan matching, planning) runs in the service's workers, and the navigator only asks for
it (``take_plan_request``) and takes the answer (``on_plan_result``).

Commands (``set_goal``, ``stop``, ``estop``, ...) are the interface the uplink calls through
the service; they raise :mod:`onboard.errors` exceptions the uplink maps to wire codes.
The mode table and its invariants are in :mod:`onboard.navigator.modes`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Flag, auto

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.control.los import LosOutput, LosParams
from onboard.control.pipeline import ControlPipeline
from onboard.control.steering import SteeringParams
from onboard.control.target import (
    FollowOutput,
    Speed,
    TargetDetection,
    TargetParams,
)
from onboard.datatypes import (
    CELL_OCCUPIED,
    CELL_UNKNOWN,
    FloatArray,
    ImuSample,
    LaserScan,
    OccupancyView,
    Path,
    Pose2D,
    wrap_angle,
)
from onboard.errors import GoalRejected, InvalidParameter, InvalidState
from onboard.navigator.explore import ExploreAction, ExplorePhase, Explorer, ExplorerParams
from onboard.navigator.modes import GAIT_MODES, HOLD_MODES, Mode, Trigger, next_mode
from onboard.planning import PlannerParams, PlanResult, PlanStatus, ReplanReason
from onboard.planning.frontiers import ExploreParams, FrontierChoice
from onboard.planning.reach import reachable


class Fault(Flag):
    """Conditions that stop the robot (FAULT mode) until they clear and the operator resumes."""

    NONE = 0
    LIDAR_STALE = auto()
    IMU_STALE = auto()
    FPGA_LINK = auto()
    FPGA_FAULT = auto()
    BATTERY_CUTOFF = auto()
    # the data arrives but is no use (onboard.drivers.quality)
    LIDAR_BLIND = auto()
    LIDAR_MISMATCH = auto()
    LIDAR_CORRUPT = auto()
    IMU_CORRUPT = auto()
    FPGA_CORRUPT = auto()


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


@dataclass(frozen=True, slots=True)
class PlanRequest:
    """A planning job for the service's worker: plan from ``start`` to ``goal`` on ``view``."""

    request_id: int
    start: Pose2D
    goal: tuple[float, float]
    reason: str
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
class ExploreRequest:
    """A frontier decision for the service's worker: ``onboard.planning.frontiers.
    find_frontiers(view, (pose.x_m, pose.y_m), pose.yaw_rad, params, excluded)``."""

    request_id: int
    pose: Pose2D
    view: OccupancyView
    params: ExploreParams
    excluded: tuple[tuple[float, float], ...]


@dataclass(frozen=True, slots=True)
class NavEvent:
    """Something the operator should hear about (goal reached, planning failed, fault, ...).

    ``kind`` is one of the uplink's event kinds (``protocol.uplink.EventKind`` values):
    goal_accepted, goal_reached, goal_cancelled, path_planned, planning_failed, target_lost,
    mode_changed, stopped, estop, estop_released, fault_raised, fault_cleared, info.
    """

    stamp_s: float
    kind: str
    message: str


@dataclass(slots=True)
class TickOutput:
    """What one control tick produces: 16 joint targets (rad) and whether to e-stop the FPGA."""

    joint_targets_rad: npt.NDArray[np.float64]
    estop: bool
    steering_rad: float
    los: LosOutput | None = None


@dataclass(slots=True)
class _Goal:
    x_m: float
    y_m: float
    yaw_rad: float | None


@dataclass(slots=True)
class _State:
    pose: Pose2D
    pose_stamp_s: float = -math.inf
    imu_yaw_at_pose: float | None = None
    latest_imu: ImuSample | None = None
    view: OccupancyView | None = None
    goal: _Goal | None = None
    path: Path | None = None
    next_request_id: int = 1
    pending_request: PlanRequest | None = None
    in_flight: PlanRequest | None = None
    last_replan_s: float = -math.inf
    replans: int = 0
    faults: Fault = Fault.NONE
    events: list[NavEvent] = field(default_factory=list)
    steering_rad: float = 0.0
    last_los: LosOutput | None = None
    # (time, path still to go) when the robot last made stall_min_progress_m of progress
    progress_ref: tuple[float, float] | None = None
    # Where along the path (arc length from its start, m) the last path check found it
    # blocked (None: clear), and whether the robot carries on along it after a failed replan.
    blocked_at_m: float | None = None
    carrying_on: bool = False
    carry_on_reason: str = ""  # the planner's verdict that left the robot carrying on
    # Backing up (Mode.BACKING): how far the robot has backed up for this goal, and the pose
    # and time the current back-up started at.
    backed_m: float = 0.0
    backups: int = 0
    backup_from: Pose2D | None = None
    backup_started_s: float = 0.0
    # Following: whether the last wish to back away from a too-near target was refused (the
    # strip behind not clear), so that the event is said once per refusal.
    follow_back_blocked: bool = False
    # The last verdict on the strip behind the tail: (pose stamp, map view, clear). The pose
    # and the map change at the scan rate, the control tick runs five times as often.
    follow_back_check: tuple[float, OccupancyView, bool] | None = None
    # The head's recent track (x, y, m), newest last, points >= _TRAIL_STEP_M apart, about a
    # body length and a half of it: the body lies along it (it creeps where the head went).
    trail: deque[tuple[float, float]] = field(default_factory=deque)


class Navigator:
    """The mission state machine and the per-tick control pipeline."""

    def __init__(
        self,
        *,
        params: NavigatorParams,
        gait: GaitParams,
        los: LosParams,
        steering: SteeringParams,
        head: HeadParams,
        target: TargetParams,
        planner: PlannerParams,
        start_pose: Pose2D,
        explore: ExploreParams | None = None,
        explorer: ExplorerParams | None = None,
    ) -> None:
        self.params = params
        self.planner_params = planner
        self.explore_params = explore if explore is not None else ExploreParams()
        self.explorer_params = explorer if explorer is not None else ExplorerParams()
        self._explorer: Explorer | None = None
        self._explore_in_flight: int | None = None
        self._control = ControlPipeline(
            gait=gait, head=head, los=los, steering=steering, target=target
        )
        # the pipeline's stages, by the names the mode logic commands them with
        self._gait = self._control.gait
        self._tracker = self._control.tracker
        self._head = self._control.head
        self._follower = self._control.follower
        self._mode = Mode.IDLE
        self._s = _State(pose=start_pose)
        self._nav_gait: GaitParams | None = None

    # ------------------------------------------------------------------ state
    @property
    def mode(self) -> Mode:
        return self._mode

    @property
    def pose(self) -> Pose2D:
        """The best current pose estimate of the head (laser) in the map frame."""
        s = self._s
        if not self.params.yaw_prediction or s.latest_imu is None or s.imu_yaw_at_pose is None:
            return s.pose
        dyaw = wrap_angle(s.latest_imu.yaw_rad - s.imu_yaw_at_pose)
        return Pose2D(s.pose.x_m, s.pose.y_m, wrap_angle(s.pose.yaw_rad + dyaw))

    @property
    def path(self) -> Path | None:
        return self._s.path

    @property
    def target_detection(self) -> TargetDetection | None:
        """The target follower's last fitted circle (laser frame; None: none yet)."""
        return self._follower.last_detection

    @property
    def goal(self) -> tuple[float, float] | None:
        g = self._s.goal
        return None if g is None else (g.x_m, g.y_m)

    @property
    def faults(self) -> Fault:
        return self._s.faults

    @property
    def tracked_target(self) -> TargetDetection | None:
        """The follower's latest detection (laser frame) while following, else None."""
        if self._mode is not Mode.FOLLOWING:
            return None
        return self._follower.last_detection

    @property
    def replans(self) -> int:
        return self._s.replans

    @property
    def backups(self) -> int:
        """Back-ups begun (BACKING entered) since start."""
        return self._s.backups

    @property
    def last_los(self) -> LosOutput | None:
        return self._s.last_los

    @property
    def gait_params(self) -> GaitParams:
        """The navigation gait's parameters (also while following with a faster wave)."""
        return self._nav_gait if self._nav_gait is not None else self._gait.params

    @property
    def los_params(self) -> LosParams:
        return self._tracker.los_params

    @property
    def steering_params(self) -> SteeringParams:
        return self._tracker.steering_params

    @property
    def exploration(self) -> Explorer | None:
        """The exploration task under way or last run (None: never explored)."""
        return self._explorer

    def drain_events(self) -> list[NavEvent]:
        events, self._s.events = self._s.events, []
        return events

    def _event(self, t_s: float, kind: str, message: str) -> None:
        self._s.events.append(NavEvent(t_s, kind, message))

    def _fire(self, trigger: Trigger, t_s: float) -> Mode:
        new = next_mode(self._mode, trigger)
        if new is None:
            raise InvalidState(f"{trigger.value} is not allowed in mode {self._mode.value}")
        if new is not self._mode:
            old = self._mode
            self._mode = new
            self._s.progress_ref = None
            self._event(t_s, "mode_changed", f"{old.value} -> {new.value} ({trigger.value})")
            self._follow_gait(old, new, t_s)
            if new in GAIT_MODES and old not in GAIT_MODES:
                self._gait.set_reverse(new is Mode.BACKING, t_s)
                self._gait.start(t_s)
            elif new not in GAIT_MODES and old in GAIT_MODES:
                self._gait.stop(t_s)
        return new

    def _follow_gait(self, old: Mode, new: Mode, t_s: float) -> None:
        """Following uses a faster wave (the snake creeps at ~2 cm/s at the navigation gait,
        as fast as the targets it follows); the navigation gait comes back afterwards."""
        if old is Mode.FOLLOWING and new is not Mode.FOLLOWING:
            self._gait.set_speed_scale(1.0, t_s)  # the follower's slowing ends with it
            self._gait.set_reverse(new is Mode.BACKING, t_s)  # and its backing away
            self._s.follow_back_blocked = False
        w_t = self.params.follow_temporal_freq_radps
        if w_t is None:
            return
        if new is Mode.FOLLOWING and old is not Mode.FOLLOWING:
            self._nav_gait = self._gait.params
            self._gait.set_params(
                self._nav_gait.model_copy(update={"temporal_freq_radps": w_t}), t_s
            )
        elif old is Mode.FOLLOWING and new is not Mode.FOLLOWING and self._nav_gait is not None:
            self._gait.set_params(self._nav_gait, t_s)
            self._nav_gait = None

    # ----------------------------------------------------------------- inputs
    def on_imu(self, sample: ImuSample) -> None:
        """Every IMU sample: the head stabiliser's input and the yaw prediction."""
        self._s.latest_imu = sample

    def head_level(self) -> bool:
        """True while the head (LiDAR) is within its tilt limit; for the SLAM's gating."""
        imu = self._s.latest_imu
        return imu is not None and self._head.head_level(imu)

    def on_pose(self, pose: Pose2D, stamp_s: float, imu_yaw_rad: float | None = None) -> None:
        """A new SLAM pose for the time ``stamp_s``; ``imu_yaw_rad`` the IMU's yaw then."""
        s = self._s
        s.pose = pose
        s.pose_stamp_s = stamp_s
        trail = s.trail
        head = (pose.x_m, pose.y_m)
        # backing up (or swaying back) the head retraces its track: points it has come back
        # past go, so that the track never folds back on itself
        while len(trail) >= 2 and math.dist(head, trail[-2]) < math.dist(trail[-1], trail[-2]):
            trail.pop()
        if not trail or math.dist(trail[-1], head) >= _TRAIL_STEP_M:
            trail.append(head)
            if len(trail) * _TRAIL_STEP_M > 1.5 * self.params.body_length_m + 1.0:
                trail.popleft()
        s.imu_yaw_at_pose = (
            imu_yaw_rad
            if imu_yaw_rad is not None
            else (s.latest_imu.yaw_rad if s.latest_imu is not None else None)
        )

    def on_map(
        self,
        view: OccupancyView,
        t_s: float,
        check: object | None = None,
        blocked_index: int | None = None,
        checked: Path | None = None,
    ) -> None:
        """A new map snapshot; while tracking, ask for a replan when it blocks the path.

        ``check`` is the planner's verdict on the remaining path (a replan reason or None),
        computed by the service's worker with ``Planner.check_path_at``; with a BLOCKED one,
        ``blocked_index`` is where on ``path.curve`` the first blocked segment starts
        (``Planner.first_blocked``; None: unknown, taken as right here). ``checked`` is the
        path the verdict is about (``needs_path_check``'s): a verdict on a path replaced
        since is dropped.
        """
        s = self._s
        s.view = view
        if self._mode is Mode.BACKING:
            # the strip still to back into is checked again on every new map
            left = max(0.0, self.params.backup_step_m - self._backed_m())
            if not self._clear_behind(view, self.pose, self.params.body_length_m + left):
                self._end_back_up(t_s, "the map shows something behind: stopped short")
            return
        if self._mode is not Mode.TRACKING or s.path is None:
            return
        if checked is not None and checked is not s.path:
            return
        if check is None:
            s.blocked_at_m = None
            s.carrying_on = False
            return
        if check is ReplanReason.BLOCKED:
            s.blocked_at_m = (
                self._tracker.progress_m
                if blocked_index is None
                else _arc_length_at(s.path, blocked_index)
            )
        else:
            s.blocked_at_m = None
        reason = getattr(check, "value", check)
        self._request_replan(
            t_s, f"the path check says {reason}", commit=check is ReplanReason.BLOCKED
        )

    def on_scan(self, scan: LaserScan, t_s: float) -> None:
        """Every LiDAR scan: the target follower's input while following."""
        if self._mode is Mode.FOLLOWING:
            self._follower.observe(t_s, scan)

    def set_faults(self, faults: Fault, t_s: float) -> None:
        """The service's verdict on device and battery health; a new fault stops the robot."""
        s = self._s
        new = faults & ~s.faults
        cleared = s.faults & ~faults
        s.faults = faults
        for f in Fault:
            if f is Fault.NONE or f.name is None:
                continue
            if f in new:
                self._event(t_s, "fault_raised", f"fault raised: {f.name.lower()}")
            if f in cleared:
                self._event(t_s, "fault_cleared", f"fault cleared: {f.name.lower()}")
        if new and self._mode is not Mode.ESTOP:
            self._fire(Trigger.FAULT, t_s)

    # --------------------------------------------------------------- commands
    def set_goal(self, x_m: float, y_m: float, yaw_rad: float | None, t_s: float) -> None:
        """Accept a goal: refused at once when it is plainly unusable, else planned."""
        if not (math.isfinite(x_m) and math.isfinite(y_m)):
            raise InvalidParameter("goal coordinates must be finite")
        if self._mode in HOLD_MODES:
            raise InvalidState(f"no goals in mode {self._mode.value}: release or resume first")
        here = self.pose
        if math.hypot(x_m - here.x_m, y_m - here.y_m) > self.params.max_goal_distance_m:
            raise GoalRejected(
                f"goal is {math.hypot(x_m - here.x_m, y_m - here.y_m):.1f} m away, "
                f"more than max_goal_distance_m={self.params.max_goal_distance_m}"
            )
        view = self._s.view
        if view is not None:
            self._check_goal_cell(view, x_m, y_m)
            self._check_goal_reachable(view, here, x_m, y_m)
        self._end_exploration(t_s, "the operator gave a goal")
        self._s.goal = _Goal(x_m, y_m, yaw_rad)
        self._s.path = None
        self._s.backed_m = 0.0
        self._fire(Trigger.GOAL, t_s)
        self._event(t_s, "goal_accepted", f"goal ({x_m:.2f}, {y_m:.2f}) accepted")
        self._queue_plan(t_s, "new goal")

    def _check_goal_reachable(
        self, view: OccupancyView, here: Pose2D, x_m: float, y_m: float
    ) -> None:
        """Refuse a goal that no route joins to the robot in the map (onboard.planning.reach)."""
        p = self.planner_params
        joined = reachable(
            view,
            (here.x_m, here.y_m),
            (x_m, y_m),
            body_half_width_m=p.body_half_width_m,
            unknown_is_free=p.unknown_is_free,
        )
        if joined is False:
            raise GoalRejected(
                f"goal ({x_m:.2f}, {y_m:.2f}) is unreachable: mapped obstacles close it off "
                "from the robot"
            )

    def _check_goal_cell(self, view: OccupancyView, x_m: float, y_m: float) -> None:
        if not view.contains(x_m, y_m):
            # the planner plans on the map it has: a goal beyond it can only fail
            x0, y0 = view.origin_x_m, view.origin_y_m
            rows, cols = view.shape
            x1, y1 = x0 + cols * view.resolution_m, y0 + rows * view.resolution_m
            raise GoalRejected(
                f"goal ({x_m:.2f}, {y_m:.2f}) is outside the map "
                f"(x {x0:.2f} to {x1:.2f} m, y {y0:.2f} to {y1:.2f} m)"
            )
        clearance = self.planner_params.goal_clearance_m
        cx, cy = _blocked_centres(
            view, x_m - clearance, y_m - clearance, x_m + clearance, y_m + clearance
        )
        if np.any(np.hypot(cx - x_m, cy - y_m) <= clearance + 0.5 * view.resolution_m):
            raise GoalRejected(
                f"goal ({x_m:.2f}, {y_m:.2f}) is inside or within "
                f"{clearance} m of a mapped obstacle"
            )

    def cancel(self, t_s: float) -> None:
        self._end_exploration(t_s, "cancelled")
        self._s.goal = None
        self._s.path = None
        self._s.pending_request = None
        self._fire(Trigger.CANCEL, t_s)
        self._event(t_s, "goal_cancelled", "goal cancelled")

    def stop(self, t_s: float, reason: str = "operator stop") -> None:
        """Stop moving (the gait ramps down); the goal is kept for a later resume."""
        if self._mode in HOLD_MODES:
            return  # already holding still
        self._end_exploration(t_s, f"stopped ({reason})")
        self._s.pending_request = None
        self._fire(Trigger.STOP, t_s)
        self._event(t_s, "stopped", reason)

    def idle(self, t_s: float) -> None:
        self._end_exploration(t_s, "set to idle")
        self._s.goal = None
        self._s.path = None
        self._s.pending_request = None
        self._fire(Trigger.IDLE, t_s)

    def estop(self, t_s: float, reason: str = "operator e-stop") -> None:
        """E-stop: the FPGA's e-stop goes out on this tick and the posture is frozen."""
        self._s.pending_request = None
        self._end_exploration(t_s, "e-stop")
        if self._mode is not Mode.ESTOP:
            self._fire(Trigger.ESTOP, t_s)
            self._event(t_s, "estop", reason)

    def hold_posture(self, angles_rad: npt.NDArray[np.float64], t_s: float) -> None:
        """The joints were found at ``angles_rad`` (rad, neck first), e.g. by an FPGA that came
        back holding them after a reconnect: in ESTOP/FAULT hold exactly these from now on, and
        let the gait continue from them (step-limited) once the operator resumes, so no joint
        jumps to the posture held before the outage. Ignored outside ESTOP/FAULT and for angles
        of the wrong shape or non-finite values.
        """
        angles = np.asarray(angles_rad, dtype=np.float64)
        if self._mode not in HOLD_MODES or angles.shape != (self._gait.params.joint_count,):
            return
        if not np.all(np.isfinite(angles)):
            return
        self._control.hold_posture(t_s, angles)

    def release_estop(self, t_s: float) -> None:
        self._fire(Trigger.RELEASE_ESTOP, t_s)
        self._event(t_s, "estop_released", "e-stop released; the robot stays stopped")

    def resume(self, t_s: float) -> None:
        """Leave FAULT once every fault has cleared; an active goal is planned afresh."""
        if self._mode is not Mode.FAULT:
            raise InvalidState(f"nothing to resume in mode {self._mode.value}")
        if self._s.faults:
            raise InvalidState(f"faults still active: {self._s.faults}")
        self._fire(Trigger.RESUME, t_s)
        if self._s.goal is not None:
            self._fire(Trigger.GOAL, t_s)
            self._queue_plan(t_s, "resume")

    def follow(self, t_s: float) -> None:
        if self._mode in HOLD_MODES:
            raise InvalidState(f"cannot follow in mode {self._mode.value}")
        self._end_exploration(t_s, "following a target")
        self._follower.reset(t_s)
        self._s.goal = None
        self._s.path = None
        self._fire(Trigger.FOLLOW, t_s)

    def set_gait(self, params: GaitParams, t_s: float) -> None:
        """New navigation gait parameters (phase-continuous); while following, they take
        effect with the follow frequency and are restored as given afterwards."""
        w_t = self.params.follow_temporal_freq_radps
        if self._nav_gait is not None and w_t is not None:
            self._nav_gait = params
            params = params.model_copy(update={"temporal_freq_radps": w_t})
        self._gait.set_params(params, t_s)

    def set_steering(self, los: LosParams, steering: SteeringParams) -> None:
        self._tracker.set_params(los, steering)
        self._follower.set_steering(steering)

    # ------------------------------------------------------------- exploration
    def explore(self, t_s: float, return_home: bool | None = None) -> None:
        """Explore on its own (``onboard.navigator.explore``): frontier after frontier until
        none is reachable or a limit is reached, then (``return_home``, the configured default
        when None) back to where it started; the robot plans first (PLANNING)."""
        if self._mode in HOLD_MODES:
            raise InvalidState(f"cannot explore in mode {self._mode.value}")
        if self._mode is Mode.FOLLOWING:
            self._follower.reset(t_s)
        params = self.explorer_params
        if return_home is not None:
            params = params.model_copy(update={"return_home": return_home})
        self._end_exploration(t_s, "a new exploration started")
        here = self.pose
        self._explorer = Explorer(params, (here.x_m, here.y_m), t_s)
        s = self._s
        s.goal = None
        s.path = None
        s.pending_request = None
        s.backed_m = 0.0
        self._fire(Trigger.GOAL, t_s)
        self._event(
            t_s,
            "info",
            f"exploring from ({here.x_m:.2f}, {here.y_m:.2f})"
            + ("; back to the start when done" if params.return_home else ""),
        )

    def _exploring(self) -> bool:
        e = self._explorer
        return e is not None and e.phase is not ExplorePhase.DONE

    def _explorer_now(self) -> Explorer:
        assert self._explorer is not None
        return self._explorer

    def _end_exploration(self, t_s: float, why: str) -> None:
        if self._exploring():
            self._apply_explore(self._explorer_now().end(why, t_s), t_s)
        self._explore_in_flight = None

    def take_explore_request(self, t_s: float) -> ExploreRequest | None:
        """The frontier decision to compute now, if the exploration wants one."""
        e = self._explorer
        s = self._s
        if (
            e is None
            or self._explore_in_flight is not None
            or s.view is None
            or self._mode not in (Mode.PLANNING, Mode.TRACKING, Mode.ARRIVED, Mode.STOPPED)
            or not e.wants_decision(t_s)
        ):
            return None
        e.taken(t_s)
        rid = s.next_request_id
        s.next_request_id += 1
        self._explore_in_flight = rid
        return ExploreRequest(rid, self.pose, s.view, self.explore_params, tuple(e.excluded))

    def on_explore_result(
        self, request_id: int, choice: FrontierChoice, known_area_m2: float, t_s: float
    ) -> None:
        """The worker's frontiers for ``take_explore_request``'s job; stale ones dropped."""
        if self._explore_in_flight != request_id:
            return
        self._explore_in_flight = None
        if not self._exploring() or self._mode in HOLD_MODES:
            return
        self._apply_explore(self._explorer_now().on_choice(choice, t_s, known_area_m2), t_s)

    def _apply_explore(self, action: ExploreAction | None, t_s: float) -> None:
        if action is None:
            return
        if action.done:
            self._event(t_s, "exploration_done", action.message)
            return
        if action.goal is None:
            return
        if action.message:
            kind = "frontier_chosen" if action.frontier is not None else "info"
            self._event(t_s, kind, action.message)
        x, y = action.goal
        s = self._s
        s.goal = _Goal(x, y, None)
        s.path = None
        s.backed_m = 0.0
        if self._mode is not Mode.PLANNING:
            self._fire(Trigger.GOAL, t_s)
        self._queue_plan(t_s, "exploring")

    # --------------------------------------------------------------- planning
    def _queue_plan(self, t_s: float, reason: str, commit: bool = False) -> None:
        s = self._s
        g = s.goal
        if g is None:
            return
        rid = s.next_request_id
        s.next_request_id += 1
        start, index = self.pose, None
        ahead = self._commit_point() if commit else None
        if ahead is not None:
            start, index = ahead
        s.pending_request = PlanRequest(
            rid, start, (g.x_m, g.y_m), reason, index, s.path if index is not None else None
        )

    def _commit_point(self) -> tuple[Pose2D, int] | None:
        """The pose ``replan_commit_m`` ahead of the robot on the path being tracked (the
        curve's tangent there) and its index on the curve, when the path is clear for twice
        that and goes on beyond it; else None."""
        s = self._s
        keep = self.params.replan_commit_m
        if keep <= 0.0 or self._mode is not Mode.TRACKING or s.path is None:
            return None
        if self._clear_ahead_m() < 2.0 * keep:
            return None
        curve = s.path.curve
        i0 = self._tracker.progress_index
        seg = np.hypot(*np.diff(curve[i0:], axis=0).T)
        along = np.cumsum(seg)
        # the projection lies on segment i0; measure from the sample that starts it
        k = int(
            np.searchsorted(along, keep + (self._tracker.progress_m - _arc_length_at(s.path, i0)))
        )
        i = i0 + k + 1
        if i >= curve.shape[0] - 1:
            return None  # the goal is about as near: plan from the robot
        dx, dy = curve[i + 1] - curve[i]
        pose = Pose2D(float(curve[i, 0]), float(curve[i, 1]), math.atan2(float(dy), float(dx)))
        return pose, i

    def _request_replan(self, t_s: float, reason: str, *, commit: bool = False) -> None:
        s = self._s
        if s.in_flight is not None or s.pending_request is not None:
            return
        if t_s - s.last_replan_s < self.params.replan_min_interval_s:
            return
        s.last_replan_s = t_s
        s.replans += 1
        self._event(t_s, "info", f"replanning: {reason}")
        self._queue_plan(t_s, reason, commit)

    def take_plan_request(self) -> PlanRequest | None:
        """The planning job to run now, if any (at most one is in flight)."""
        s = self._s
        if s.in_flight is not None or s.pending_request is None:
            return None
        req, s.pending_request = s.pending_request, None
        s.in_flight = req
        return req

    def on_plan_result(self, request_id: int, result: PlanResult, t_s: float) -> None:
        """The worker's answer; stale answers (superseded requests) are dropped."""
        s = self._s
        if s.in_flight is None or s.in_flight.request_id != request_id:
            return
        req, s.in_flight = s.in_flight, None
        if s.goal is None or self._mode not in (Mode.PLANNING, Mode.TRACKING):
            return
        if req.goal != (s.goal.x_m, s.goal.y_m) or s.pending_request is not None:
            return  # superseded: a newer goal or replan is queued
        committed = req.commit_index is not None
        if committed and (req.commit_path is not s.path or self._mode is not Mode.TRACKING):
            return  # planned on from a path no longer tracked
        if committed and result.path is None:
            # Planned on from a point ahead, the planner found nothing: ask again from the
            # robot's pose (another start may have a way), before giving anything up.
            self._queue_plan(t_s, req.reason)
            return
        if req.lead_out is None and result.path is not None and self._should_back_up(result):
            self._back_up(t_s, result)
            return
        if req.lead_out is None and result.path is not None and self._lead_out(t_s, result):
            return
        lead = ""
        if req.lead_out is not None:
            if result.path is None and req.fallback is not None:
                self._event(
                    t_s,
                    "info",
                    f"no path from the end of the straight lead-out ({result.describe()}); "
                    "taking the one from the robot's pose",
                )
                result = req.fallback
            elif result.path is not None:
                lead = f" after {_length_m(req.lead_out.curve):.2f} m straight ahead"
        if result.path is not None:
            path = result.path
            if committed and s.path is not None and req.commit_index is not None:
                path = _stitched(s.path, self._tracker.progress_index, req.commit_index, path)
            elif lead and req.lead_out is not None:
                path = _stitched(req.lead_out, 0, req.lead_out.curve.shape[0] - 1, path)
            s.path = path
            s.progress_ref = None  # progress is measured along the new path from here
            s.blocked_at_m = None
            s.carrying_on = False
            self._tracker.set_path(path)
            kept = ""
            if committed:
                kept = f"; the next {self.params.replan_commit_m:.2f} m of the last path kept"
            self._event(t_s, "path_planned", result.describe() + lead + kept)
            self._fire(Trigger.PLAN_OK, t_s)
        else:
            clear = self._clear_ahead_m()
            keep = self.params.blocked_carry_on_m
            # Only where more map can show a way: routes without a smooth curve (the room
            # for the arcs may lie beyond what is seen), or a search cut short by its budget.
            # No route through unknown space taken as free is final: more map only adds walls.
            hopeful = result.status is PlanStatus.CANNOT_SMOOTH or (
                result.status is PlanStatus.NO_ROUTE and result.stats.timed_out
            )
            if self._mode is Mode.TRACKING and hopeful and keep > 0.0 and clear > keep:
                # The path is blocked far ahead: the part before the block is still safe, and
                # the robot sees more of the map as it goes (an optimistic plan through
                # unknown space meets walls one scan at a time). Every map update that still
                # finds it blocked asks for a replan again; tick() stops the robot once less
                # than blocked_carry_on_m of it is clear.
                s.carrying_on = True
                s.carry_on_reason = result.describe()
                self._event(
                    t_s,
                    "info",
                    f"no new path yet ({result.describe()}); carrying on along the current "
                    f"path, blocked {clear:.2f} m ahead, while the map grows",
                )
                return
            # Otherwise the replan was asked for because the path is blocked near the robot
            # or the robot left it, so carrying on along it is not safe. The planner is
            # deterministic for a map, so retrying at once would only repeat the answer;
            # the operator decides (a new goal, or the same one once the map changed).
            self._event(t_s, "planning_failed", result.describe())
            s.path = None
            self._fire(Trigger.PLAN_FAILED, t_s)
            if self._exploring():
                self._apply_explore(self._explorer_now().on_plan_failed(t_s), t_s)

    # ------------------------------------------------------------- the lead-out
    def _lead_out(self, t_s: float, result: PlanResult) -> bool:
        """Before taking a first plan: if its first turn comes before the straight body has
        left an obstacle beside it where it moves sideways in that turn (the outer side, or
        the inner side beside the tail: ``_nearest_beside``), queue a plan from the end of a
        straight lead-out instead (True); see ``NavigatorParams.lead_out_max_m``."""
        p = self.params
        s = self._s
        path = result.path
        if (
            self._mode is not Mode.PLANNING
            or p.lead_out_max_m <= 0.0
            or path is None
            or path.curvature_per_m is None
            or s.view is None
            or s.goal is None
            or abs(s.steering_rad) > _STRAIGHT_BODY_RAD
        ):
            return False
        pose = self.pose
        turn = _first_turn(path)
        if turn is None:
            return False
        turn_at_m, left = turn
        beside = self._nearest_beside(s.view, pose, left)
        if beside is None or turn_at_m >= p.body_length_m - beside[0]:
            return False  # nothing beside the body, or the body is past it by that turn
        behind_m, where = beside
        length = p.body_length_m - behind_m + _LEAD_OUT_MARGIN_M
        if length > p.lead_out_max_m + 1e-9:
            return False
        c, sn = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        ahead = Pose2D(pose.x_m, pose.y_m, pose.yaw_rad + math.pi)
        if not self._clear_behind(s.view, ahead, length):
            return False  # the strip ahead is not clear: take the plan as it is
        end = Pose2D(pose.x_m + length * c, pose.y_m + length * sn, pose.yaw_rad)
        steps = max(2, math.ceil(length / self.planner_params.curve_spacing_m) + 1)
        f = np.linspace(0.0, 1.0, steps)[:, None]
        line = np.array([pose.x_m, pose.y_m]) + f * np.array([length * c, length * sn])
        lead = Path(waypoints=line[[0, -1]], curve=line, curvature_per_m=np.zeros(steps))
        self._event(
            t_s,
            "info",
            f"the path found ({result.describe()}) turns {turn_at_m:.2f} m ahead, while an "
            f"obstacle lies {behind_m:.2f} m behind the head {where} in that turn: going "
            f"{length:.2f} m straight ahead first",
        )
        rid = s.next_request_id
        s.next_request_id += 1
        s.pending_request = PlanRequest(
            rid, end, (s.goal.x_m, s.goal.y_m), "lead-out", lead_out=lead, fallback=result
        )
        return True

    def _nearest_beside(
        self, view: OccupancyView, pose: Pose2D, left_turn: bool
    ) -> tuple[float, str] | None:
        """How far behind the head (m) the nearest obstacle lies beside the straight body
        where it moves sideways as it bends into a turn, and where that is; None if there is
        none. The body's mid-section swings out: obstacles on the turn's outer side (the
        right for a left turn) within the planner's clearance of the body's axis moved
        ``turn_swing_m`` outwards count. Its rear curls in, as a trailer cuts a corner:
        obstacles on the inner side within the clearance of the axis beside the rear
        ``_REAR_CURL_SHARE`` of the body count too."""
        swing = self.planner_params.turn_swing_m
        length = self.params.body_length_m
        out = -1.0 if left_turn else 1.0  # the outer side's sign along the left normal
        c, sn = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        moved = Pose2D(pose.x_m - out * swing * sn, pose.y_m + out * swing * c, pose.yaw_rad)
        found: list[tuple[float, str]] = []
        cells = self._blocked_behind(view, moved, length, whole_strip=False)
        if cells is not None:
            along, side, near = cells
            # only what lies on the outer side of the body's own axis: the mid-section
            # swings away from the inner side
            near &= out * side + swing > 0.0
            if np.any(near):
                outer = "right" if left_turn else "left"
                where = f"on the body's {outer}, where the body swings out"
                found.append((float(np.min(np.clip(along[near], 0.0, length))), where))
        cells = self._blocked_behind(view, pose, length, whole_strip=False)
        if cells is not None:
            along, side, near = cells
            near &= (out * side < 0.0) & (along >= (1.0 - _REAR_CURL_SHARE) * length)
            if np.any(near):
                inner = "left" if left_turn else "right"
                where = f"beside the tail on the body's {inner}, where the tail curls in"
                found.append((float(np.min(np.clip(along[near], 0.0, length))), where))
        return min(found) if found else None

    # ------------------------------------------------------------- backing up
    def _squeezed(self, result: PlanResult) -> str:
        """Why backing up may give a better plan than ``result`` ("" if nothing): its curve
        cannot leave along the heading, or does so only by giving up part of the margin, or
        its arcs lose their outer room (where the body swings out in a turn) within a body
        length of the start, where backing up changes the turn."""
        stats = result.stats
        if not stats.heading_aligned:
            return "cannot leave along the heading"
        if stats.clearance_margin_m < 0.0:
            return "leaves along the heading only by giving up part of the clearance margin"
        if (
            stats.turn_swing_m < self.planner_params.turn_swing_m
            and stats.outer_room_lost_m <= self.params.body_length_m
        ):
            return "keeps no room for the body's swing in its first turn"
        return ""

    def _should_back_up(self, result: PlanResult) -> bool:
        """Whether to creep back before taking ``result``: a first plan (the robot standing)
        that is squeezed (``_squeezed``), with back-up distance left for this goal, the body
        straight (the yaw joints near 0) and the strip behind it clear."""
        p = self.params
        s = self._s
        if self._mode is not Mode.PLANNING or not self._squeezed(result):
            return False
        if not self.planner_params.heading_lead_in or p.backup_step_m <= 0.0:
            return False
        if s.backed_m + p.backup_step_m > p.backup_max_m + 1e-9:
            return False
        if abs(s.steering_rad) > _STRAIGHT_BODY_RAD or s.view is None:
            return False
        return self._clear_behind(s.view, self.pose, p.body_length_m + p.backup_step_m)

    def _clear_behind(self, view: OccupancyView, pose: Pose2D, length_m: float) -> bool:
        """No occupied cell (nor unknown one, if the planner takes unknown as blocked) within
        the body's clearance of the segment ``length_m`` straight back from ``pose``."""
        cells = self._blocked_behind(view, pose, length_m, whole_strip=True)
        return cells is not None and not bool(np.any(cells[2]))

    def _tail_pose(self) -> Pose2D | None:
        """Where the tail end is and which way the body points there, from the head's track
        a body length back (None while the head has come less than that)."""
        trail = self._s.trail
        pose = self.pose
        left = self.params.body_length_m
        ahead = (pose.x_m, pose.y_m)
        for point in reversed(trail):
            step = math.dist(point, ahead)
            if step >= left and step > 0.0:
                f = left / step
                tail = (ahead[0] + (point[0] - ahead[0]) * f, ahead[1] + (point[1] - ahead[1]) * f)
                yaw = math.atan2(ahead[1] - point[1], ahead[0] - point[0])
                return Pose2D(tail[0], tail[1], yaw)
            left -= step
            ahead = point
        return None

    def _may_back_away(self, t_s: float, out: FollowOutput) -> bool:
        """Whether the follower may back away from a target that came too near: the strip the
        tail backs into (``backup_step_m`` and a margin on from the tail end, along the body's
        own track: tail first, the body retraces it) is clear on the map. Before the head has
        come a body length the body lies straight behind it, and the strip is checked from
        the head. Says so, once, when it is not and the robot holds instead."""
        s = self._s
        view = s.view
        p = self.params
        last = s.follow_back_check
        if view is None:
            clear = False
        elif last is not None and last[0] == s.pose_stamp_s and last[1] is view:
            clear = last[2]
        else:
            tail = self._tail_pose()
            if tail is None:
                clear = self._clear_behind(view, self.pose, p.body_length_m + p.backup_step_m)
            else:
                clear = self._clear_behind(view, tail, p.backup_step_m + _TAIL_MARGIN_M)
            s.follow_back_check = (s.pose_stamp_s, view, clear)
        if not clear and not s.follow_back_blocked:
            self._event(
                t_s,
                "info",
                f"the target is {out.distance_m:.2f} m away, nearer than the stand-off, and "
                "the map shows something where the tail would back into: holding instead of "
                "backing away",
            )
        s.follow_back_blocked = not clear
        return clear

    def _blocked_behind(
        self, view: OccupancyView, pose: Pose2D, length_m: float, *, whole_strip: bool
    ) -> tuple[FloatArray, FloatArray, npt.NDArray[np.bool_]] | None:
        """The blocked cells (occupied; unknown too if the planner takes it as blocked) round
        the segment ``length_m`` straight back from ``pose``: how far behind ``pose`` each
        centre lies, how far to its left (signed), and whether it is within the planner's
        clearance (``body_half_width_m + margin_m``, and half a cell with ``whole_strip``) of
        the segment and not ahead of ``pose``. None with ``whole_strip`` when the strip leaves
        the map (nothing is known there)."""
        pp = self.planner_params
        half = pp.body_half_width_m + pp.margin_m
        c, sn = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        tail_x, tail_y = pose.x_m - length_m * c, pose.y_m - length_m * sn
        lo_x, hi_x = min(pose.x_m, tail_x) - half, max(pose.x_m, tail_x) + half
        lo_y, hi_y = min(pose.y_m, tail_y) - half, max(pose.y_m, tail_y) + half
        rows, cols = view.shape
        res = view.resolution_m
        if whole_strip and (
            view.origin_x_m > lo_x
            or view.origin_y_m > lo_y
            or view.origin_x_m + cols * res < hi_x
            or view.origin_y_m + rows * res < hi_y
        ):
            return None
        cx, cy = _blocked_centres(view, lo_x, lo_y, hi_x, hi_y, unknown=not pp.unknown_is_free)
        # each such cell's centre in the pose's frame: how far behind it (along > 0) and how
        # far to its left
        dx, dy = cx - pose.x_m, cy - pose.y_m
        along = -(dx * c + dy * sn)
        side = -dx * sn + dy * c
        within = np.clip(along, 0.0, length_m)
        reach = half + (0.5 * res if whole_strip else 0.0)
        near = (np.hypot(along - within, side) <= reach) & (along >= 0.0)
        return along, side, near

    def _back_up(self, t_s: float, result: PlanResult) -> None:
        s = self._s
        s.backup_from = self.pose
        s.backup_started_s = t_s
        s.backups += 1
        step = self.params.backup_step_m
        self._event(
            t_s,
            "info",
            f"the path found ({result.describe()}) {self._squeezed(result)}: an obstacle is "
            f"too close ahead; backing up {step:.2f} m, tail first, to plan again from there",
        )
        self._fire(Trigger.BACK_UP, t_s)

    def _backed_m(self) -> float:
        """How far the robot has come straight back since this back-up started (m)."""
        start = self._s.backup_from
        if start is None:
            return 0.0
        pose = self.pose
        return -(
            (pose.x_m - start.x_m) * math.cos(start.yaw_rad)
            + (pose.y_m - start.y_m) * math.sin(start.yaw_rad)
        )

    def _backing_done(self, t_s: float) -> None:
        """While backing up: end it once it has covered its distance or run out of time."""
        back = self._backed_m()
        if back >= self.params.backup_step_m:
            self._end_back_up(t_s, "done")
        elif t_s - self._s.backup_started_s >= self.params.backup_timeout_s:
            self._end_back_up(t_s, "time limit reached")

    def _end_back_up(self, t_s: float, how: str) -> None:
        s = self._s
        back = self._backed_m()
        s.backed_m += self.params.backup_step_m  # a cut-short back-up uses up its step too
        s.backup_from = None
        self._event(t_s, "info", f"backed up {max(back, 0.0):.2f} m ({how}); planning again")
        self._fire(Trigger.BACKED_UP, t_s)
        self._queue_plan(t_s, "backed up")

    def _clear_ahead_m(self) -> float:
        """Path length (m) from the robot's progress to where the path was found blocked
        (inf when it was not; 0 outside tracking)."""
        s = self._s
        if self._mode is not Mode.TRACKING or s.path is None:
            return 0.0
        if s.blocked_at_m is None:
            return math.inf
        return s.blocked_at_m - self._tracker.progress_m

    def needs_path_check(self) -> tuple[Path, tuple[float, float], int] | None:
        """What the service's worker should check against the next map (path, robot, progress)."""
        if self._mode is not Mode.TRACKING or self._s.path is None:
            return None
        p = self.pose
        return self._s.path, (p.x_m, p.y_m), self._tracker.progress_index

    def _stalled(self, t_s: float, los: LosOutput) -> bool:
        """Stop (STOPPED, goal kept) when the path still to go has not shrunk by
        ``stall_min_progress_m`` within ``stall_timeout_s``.

        The robot has no bump sensor: a body pressed against an obstacle, a gait that cannot
        make headway on the floor, or a pose estimate that stopped moving all look like this,
        and creeping on regardless can only push harder against whatever holds it. The clock
        restarts on every mode change and every new path.
        """
        timeout = self.params.stall_timeout_s
        if timeout <= 0.0:
            return False
        s = self._s
        ref = s.progress_ref
        if ref is None or los.remaining_m <= ref[1] - self.params.stall_min_progress_m:
            s.progress_ref = (t_s, los.remaining_m)
            return False
        if t_s - ref[0] < timeout:
            return False
        why = (
            f"no progress: {ref[1] - los.remaining_m:+.2f} m along the path in the last "
            f"{t_s - ref[0]:.0f} s (less than {self.params.stall_min_progress_m} m); the robot "
            f"may be stuck or its pose lost, {los.remaining_m:.2f} m to go"
        )
        if self._exploring():
            self._event(t_s, "stopped", why)
            s.path = None
            s.goal = None
            s.pending_request = None
            self._fire(Trigger.STOP, t_s)
            self._apply_explore(self._explorer_now().on_plan_failed(t_s), t_s)
            return True
        self.stop(t_s, why)
        return True

    # ------------------------------------------------------------------- tick
    def tick(self, t_s: float) -> TickOutput:
        """One control tick: the 16 joint targets (rad) for the FPGA."""
        s = self._s
        # outside tracking and following the yaw joints keep the last steering (the gait's
        # stop ramps the wave down only): no body reshape when the robot arrives or stops
        u = s.steering_rad
        los: LosOutput | None = None
        if self._mode is Mode.TRACKING and s.path is not None:
            pose = self.pose
            u, los = self._tracker.step(t_s, pose)
            s.last_los = los
            if s.carrying_on and self._clear_ahead_m() < self.params.blocked_carry_on_m:
                self._event(
                    t_s,
                    "planning_failed",
                    f"no new path found ({s.carry_on_reason}), and the path is blocked "
                    f"{max(self._clear_ahead_m(), 0.0):.2f} m ahead",
                )
                s.path = None
                s.carrying_on = False
                self._fire(Trigger.PLAN_FAILED, t_s)
                u = s.steering_rad
                if self._exploring():
                    self._apply_explore(self._explorer_now().on_plan_failed(t_s), t_s)
            elif los.arrived:
                self._fire(Trigger.ARRIVE, t_s)
                g = s.goal
                where = f"goal ({g.x_m:.2f}, {g.y_m:.2f})" if g is not None else "goal"
                self._event(
                    t_s, "goal_reached", f"{where} reached at ({pose.x_m:.2f}, {pose.y_m:.2f})"
                )
                s.goal = None
                if self._exploring():
                    self._apply_explore(self._explorer_now().on_arrived(t_s), t_s)
            elif self._stalled(t_s, los):
                u = s.steering_rad
        elif self._mode is Mode.BACKING:
            u = 0.0  # straight back: the body was straight when it started
            self._backing_done(t_s)
        elif self._mode is Mode.FOLLOWING:
            out = self._follower.step(t_s)
            if out.lost:
                self._fire(Trigger.TARGET_LOST, t_s)
                self._event(t_s, "target_lost", out.reason)
            else:
                u = out.steering_rad
                back = out.speed is Speed.BACK and self._may_back_away(t_s, out)
                self._control.follow_speed(t_s, out, back_away=back)
        s.steering_rad = u

        joints = self._control.step(t_s, u, s.latest_imu, hold=self._mode in HOLD_MODES)
        if joints.roll_tripped:
            self._event(t_s, "info", "head rolled too far: gait paused until it settles")
        return TickOutput(joints.targets_rad, self._mode is Mode.ESTOP, u, los)


def _blocked_centres(
    view: OccupancyView,
    lo_x: float,
    lo_y: float,
    hi_x: float,
    hi_y: float,
    *,
    unknown: bool = False,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """World centres (x, y, m) of the occupied cells of ``view`` (and the unknown ones with
    ``unknown``) among the cells that overlap the box [lo_x, hi_x] x [lo_y, hi_y]."""
    res = view.resolution_m
    rows, cols = view.shape
    x0 = max(0, math.floor((lo_x - view.origin_x_m) / res))
    x1 = min(cols, math.ceil((hi_x - view.origin_x_m) / res))
    y0 = max(0, math.floor((lo_y - view.origin_y_m) / res))
    y1 = min(rows, math.ceil((hi_y - view.origin_y_m) / res))
    if x0 >= x1 or y0 >= y1:
        return np.empty(0), np.empty(0)
    cells = view.cells[y0:y1, x0:x1]
    bad = cells == CELL_OCCUPIED
    if unknown:
        bad |= cells == CELL_UNKNOWN
    iy, ix = np.nonzero(bad)
    xs = view.origin_x_m + (ix + x0 + 0.5).astype(np.float64) * res
    ys = view.origin_y_m + (iy + y0 + 0.5).astype(np.float64) * res
    return xs, ys


# The head's track for the tail's whereabouts (_tail_pose): one point per this much travel,
# coarser than the gait's fore-and-aft sway of the head (a few cm), which would otherwise lay
# the track down several times over and put the tail half a body length too near.
_TRAIL_STEP_M = 0.1
# Backing away from a too-near target, the strip checked behind the tail end is this much
# longer than backup_step_m.
_TAIL_MARGIN_M = 0.15

# The body counts as straight (its strip behind the head as the body's own) within this bend.
_STRAIGHT_BODY_RAD = math.radians(2.0)
_LEAD_OUT_MARGIN_M = 0.1  # the lead-out goes this much past where the body clears
# The rear share of the body that curls in towards a turn's inner side as the body bends into
# it (random-29-5 of bench/random_scenes.py: a box beside the tail's last 0.35 m, on the
# inner side of the first turn, was touched by the tail link as the robot left).
_REAR_CURL_SHARE = 1.0 / 3.0
_TURN_CURVATURE_PER_M = 0.05  # a curve bending more than this (20 m radius) turns


def _length_m(curve: FloatArray) -> float:
    return float(np.hypot(*np.diff(curve, axis=0).T).sum())


def _first_turn(path: Path) -> tuple[float, bool] | None:
    """Where (m along the curve) the path's first turn begins and whether it turns left;
    None for a straight path or one without curvature."""
    k = path.curvature_per_m
    if k is None:
        return None
    turning = np.flatnonzero(np.abs(k) > _TURN_CURVATURE_PER_M)
    if turning.size == 0:
        return None
    i = int(turning[0])
    return _length_m(path.curve[: i + 1]), bool(k[i] > 0.0)


def _arc_length_at(path: Path, index: int) -> float:
    """Arc length (m) of ``path.curve`` from its first sample to sample ``index``."""
    curve = path.curve[: max(0, int(index)) + 1]
    if curve.shape[0] < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(curve, axis=0).T)))


def _stitched(old: Path, from_index: int, to_index: int, new: Path) -> Path:
    """``old``'s curve from sample ``from_index`` to ``to_index`` (where ``new`` starts),
    then ``new``: the path the robot drives after a replan that kept the stretch ahead."""
    i0 = min(max(0, int(from_index)), int(to_index) - 1)
    head = old.curve[i0:to_index]
    curve = np.vstack([head, new.curve])
    curvature = None
    if new.curvature_per_m is not None:
        before = (
            old.curvature_per_m[i0:to_index]
            if old.curvature_per_m is not None
            else np.zeros(head.shape[0])
        )
        curvature = np.concatenate([before, new.curvature_per_m])
    waypoints = np.vstack([old.curve[i0], new.waypoints])
    return Path(waypoints=waypoints, curve=curve, curvature_per_m=curvature)
