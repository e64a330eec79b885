"""The navigator: the mission state machine wired to the core (SLAM pose, planner, LOS/PD, gait,
head stabiliser, target follower).

Pure and synchronous: the service calls it with the current time and the latest inputs and
gets joint targets back each control tick. It does no I/O and starts no threads; the heavy
work (scan matching, planning) runs in the service's workers, and the navigator only asks for
it (``take_plan_request``) and takes the answer (``on_plan_result``).

Commands (``set_goal``, ``stop``, ``estop``, ...) are the interface the uplink calls through
the service; they raise :mod:`onboard.errors` exceptions the uplink maps to wire codes.
The mode table and its invariants are in :mod:`onboard.navigator.modes`. The navigator holds
the state and applies decisions; the deciders are pure functions beside it:
:mod:`~onboard.navigator.replan` (the verdict on a plan), :mod:`~onboard.navigator.backup`
(backing up, backing away) and :mod:`~onboard.navigator.leadout` (going straight first), on the
body's geometry in :mod:`onboard.planning.footprint`.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from enum import Flag, auto

import numpy as np
import numpy.typing as npt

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
    ImuSample,
    LaserScan,
    OccupancyView,
    Path,
    Pose2D,
    wrap_angle,
)
from onboard.errors import GoalRejected, InvalidParameter, InvalidState
from onboard.navigator import backup
from onboard.navigator.events import NavEvent, NavEventKind
from onboard.navigator.explore import ExploreAction, ExplorePhase, Explorer, ExplorerParams
from onboard.navigator.leadout import LeadOut
from onboard.navigator.modes import GAIT_MODES, HOLD_MODES, Mode, Trigger, next_mode
from onboard.navigator.params import NavigatorParams
from onboard.navigator.replan import (
    AskAgain,
    BackUpFirst,
    CarryOn,
    GiveUp,
    LeadOutFirst,
    PlanReason,
    PlanRequest,
    Situation,
    Stale,
    TakePath,
    commit_point,
    plan_verdict,
)
from onboard.planning import PlannerParams, PlanResult, ReplanReason
from onboard.planning.footprint import Strip, arc_length_at, blocked_centres, tail_pose
from onboard.planning.frontiers import ExploreParams, FrontierChoice
from onboard.planning.reach import reachable

__all__ = [
    "ExploreRequest",
    "Fault",
    "NavEvent",
    "NavEventKind",
    "Navigator",
    "NavigatorParams",
    "PlanReason",
    "PlanRequest",
    "TickOutput",
]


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


@dataclass(frozen=True, slots=True)
class ExploreRequest:
    """A frontier decision for the service's worker: ``onboard.planning.frontiers.
    find_frontiers(view, (pose.x_m, pose.y_m), pose.yaw_rad, params, excluded)``."""

    request_id: int
    pose: Pose2D
    view: OccupancyView
    params: ExploreParams
    excluded: tuple[tuple[float, float], ...]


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
    # The path being tracked does not leave along the heading the robot had when it was
    # planned: the robot swings wide of it while it turns, and plans again once it points
    # along it (``_turned_round``).
    turning_round: bool = False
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

    def _event(self, t_s: float, kind: NavEventKind, message: str) -> None:
        """Queue an event for ``drain_events``."""
        self._s.events.append(NavEvent(t_s, kind, message))

    def _fire(self, trigger: Trigger, t_s: float) -> Mode:
        new = next_mode(self._mode, trigger)
        if new is None:
            raise InvalidState(f"{trigger.value} is not allowed in mode {self._mode.value}")
        if new is not self._mode:
            old = self._mode
            self._mode = new
            self._s.progress_ref = None
            self._event(
                t_s, NavEventKind.MODE_CHANGED, f"{old.value} -> {new.value} ({trigger.value})"
            )
            self._follow_gait(old, new, t_s)
            if new in GAIT_MODES and old not in GAIT_MODES:
                self._gait.set_reverse(new is Mode.BACKING, t_s)
                self._gait.start(t_s)
            elif new not in GAIT_MODES and old in GAIT_MODES:
                self._gait.stop(t_s)
            if new in HOLD_MODES and old not in HOLD_MODES:
                self._gait.hold(t_s)  # the posture is held: the wave goes on from it later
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
        check: ReplanReason | None = None,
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
            back = self._backed_m()
            if not backup.room_to_back(view, self.pose, back, self.params, self._strip):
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
                else arc_length_at(s.path, blocked_index)
            )
        else:
            s.blocked_at_m = None
        self._request_replan(
            t_s, PlanReason.after_check(check), commit=check is ReplanReason.BLOCKED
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
                self._event(t_s, NavEventKind.FAULT_RAISED, f"fault raised: {f.name.lower()}")
            if f in cleared:
                self._event(t_s, NavEventKind.FAULT_CLEARED, f"fault cleared: {f.name.lower()}")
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
        self._event(t_s, NavEventKind.GOAL_ACCEPTED, f"goal ({x_m:.2f}, {y_m:.2f}) accepted")
        self._queue_plan(t_s, PlanReason.NEW_GOAL)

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
        cx, cy = blocked_centres(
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
        self._event(t_s, NavEventKind.GOAL_CANCELLED, "goal cancelled")

    def stop(self, t_s: float, reason: str = "operator stop") -> None:
        """Stop moving (the gait ramps down); the goal is kept for a later resume."""
        if self._mode in HOLD_MODES:
            return  # already holding still
        self._end_exploration(t_s, f"stopped ({reason})")
        self._s.pending_request = None
        self._fire(Trigger.STOP, t_s)
        self._event(t_s, NavEventKind.STOPPED, reason)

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
            self._event(t_s, NavEventKind.ESTOP, reason)

    def hold_posture(self, angles_rad: npt.NDArray[np.float64], t_s: float) -> None:
        """The joints were found at ``angles_rad`` (rad, neck first), e.g. by an FPGA that came
        back holding them after a reconnect: in ESTOP/FAULT hold exactly these from now on, and
        let the frozen wave continue from them (step-limited) once the operator resumes, so no
        joint jumps to the posture held before the outage and the body does not straighten.
        Ignored outside ESTOP/FAULT and for angles of the wrong shape or non-finite values.
        """
        angles = np.asarray(angles_rad, dtype=np.float64)
        if self._mode not in HOLD_MODES or angles.shape != (self._gait.params.joint_count,):
            return
        if not np.all(np.isfinite(angles)):
            return
        self._control.hold_posture(t_s, angles)

    def release_estop(self, t_s: float) -> None:
        self._fire(Trigger.RELEASE_ESTOP, t_s)
        self._event(t_s, NavEventKind.ESTOP_RELEASED, "e-stop released; the robot stays stopped")

    def resume(self, t_s: float) -> None:
        """Leave FAULT once every fault has cleared; an active goal is planned afresh."""
        if self._mode is not Mode.FAULT:
            raise InvalidState(f"nothing to resume in mode {self._mode.value}")
        if self._s.faults:
            raise InvalidState(f"faults still active: {self._s.faults}")
        self._fire(Trigger.RESUME, t_s)
        if self._s.goal is not None:
            self._fire(Trigger.GOAL, t_s)
            self._queue_plan(t_s, PlanReason.RESUME)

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
            NavEventKind.INFO,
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
            self._event(t_s, NavEventKind.EXPLORATION_DONE, action.message)
            return
        if action.goal is None:
            return
        if action.message:
            kind = (
                NavEventKind.FRONTIER_CHOSEN if action.frontier is not None else NavEventKind.INFO
            )
            self._event(t_s, kind, action.message)
        x, y = action.goal
        s = self._s
        s.goal = _Goal(x, y, None)
        s.path = None
        s.backed_m = 0.0
        if self._mode is not Mode.PLANNING:
            self._fire(Trigger.GOAL, t_s)
        self._queue_plan(t_s, PlanReason.EXPLORING)

    # --------------------------------------------------------------- planning
    def _queue_plan(self, t_s: float, reason: PlanReason, commit: bool = False) -> None:
        s = self._s
        g = s.goal
        if g is None:
            return
        rid = s.next_request_id
        s.next_request_id += 1
        start, index = self.pose, None
        ahead = None
        if commit and self._mode is Mode.TRACKING and s.path is not None:
            ahead = commit_point(
                s.path,
                self._tracker.progress_index,
                self._tracker.progress_m,
                self.params.replan_commit_m,
                self._clear_ahead_m(),
            )
        if ahead is not None:
            start, index = ahead
        s.pending_request = PlanRequest(
            rid, start, (g.x_m, g.y_m), reason, index, s.path if index is not None else None
        )

    def _request_replan(self, t_s: float, reason: PlanReason, *, commit: bool = False) -> bool:
        """Queue a replan unless one is under way or the last was too recent; whether it was."""
        s = self._s
        if s.in_flight is not None or s.pending_request is not None:
            return False
        if t_s - s.last_replan_s < self.params.replan_min_interval_s:
            return False
        s.last_replan_s = t_s
        s.replans += 1
        self._event(t_s, NavEventKind.INFO, f"replanning: {reason}")
        self._queue_plan(t_s, reason, commit)
        return True

    def take_plan_request(self) -> PlanRequest | None:
        """The planning job to run now, if any (at most one is in flight)."""
        s = self._s
        if s.in_flight is not None or s.pending_request is None:
            return None
        req, s.pending_request = s.pending_request, None
        s.in_flight = req
        return req

    def on_plan_result(self, request_id: int, result: PlanResult, t_s: float) -> None:
        """The worker's answer; stale answers (superseded requests) are dropped. What it means
        is :func:`onboard.navigator.replan.plan_verdict`'s to say; this applies it."""
        s = self._s
        if s.in_flight is None or s.in_flight.request_id != request_id:
            return
        req, s.in_flight = s.in_flight, None
        now = Situation(
            mode=self._mode,
            goal=None if s.goal is None else (s.goal.x_m, s.goal.y_m),
            queued=s.pending_request is not None,
            path=s.path,
            progress_index=self._tracker.progress_index,
            clear_ahead_m=self._clear_ahead_m(),
            backed_m=s.backed_m,
            steering_rad=s.steering_rad,
            view=s.view,
            pose=self.pose,
        )
        verdict = plan_verdict(req, result, now, self.params, self.planner_params)
        match verdict:
            case Stale():
                pass
            case AskAgain(reason):
                # Planned on from a point ahead, the planner found nothing: ask again from the
                # robot's pose (another start may have a way), before giving anything up.
                self._queue_plan(t_s, reason)
            case BackUpFirst(back, first):
                self._back_up(t_s, back, first)
            case LeadOutFirst(lead, first):
                self._lead_out(t_s, lead, first)
            case TakePath() | CarryOn() | GiveUp():
                if verdict.note:
                    self._event(t_s, NavEventKind.INFO, verdict.note)
                self._apply_answer(verdict, req, t_s)

    def _apply_answer(
        self, verdict: TakePath | CarryOn | GiveUp, req: PlanRequest, t_s: float
    ) -> None:
        s = self._s
        match verdict:
            case TakePath(path, message, _, swings):
                s.path = path
                s.progress_ref = None  # progress is measured along the new path from here
                s.blocked_at_m = None
                s.carrying_on = False
                s.turning_round = swings and self.planner_params.heading_lead_in
                self._tracker.set_path(path)
                self._event(t_s, NavEventKind.PATH_PLANNED, message)
                self._fire(Trigger.PLAN_OK, t_s)
            case CarryOn(why, clear_m):
                s.carrying_on = True
                s.carry_on_reason = why
                self._event(
                    t_s,
                    NavEventKind.INFO,
                    f"no new path yet ({why}); carrying on along the current "
                    f"path, blocked {clear_m:.2f} m ahead, while the map grows",
                )
            case GiveUp(why):
                self._event(t_s, NavEventKind.PLANNING_FAILED, why)
                s.path = None
                self._fire(Trigger.PLAN_FAILED, t_s)
                if self._exploring():
                    self._apply_explore(self._explorer_now().on_plan_failed(t_s), t_s)

    # ------------------------------------------------- lead-out, backing up
    def _lead_out(self, t_s: float, lead: LeadOut, result: PlanResult) -> None:
        """Queue a plan from the end of the straight lead-out, ``result`` to fall back on."""
        s = self._s
        assert s.goal is not None  # plan_verdict gives a lead-out only for the current goal
        self._event(t_s, NavEventKind.INFO, lead.message(result))
        rid = s.next_request_id
        s.next_request_id += 1
        s.pending_request = PlanRequest(
            rid,
            lead.end,
            (s.goal.x_m, s.goal.y_m),
            PlanReason.LEAD_OUT,
            lead_out=lead.line,
            fallback=result,
        )

    @property
    def _strip(self) -> Strip:
        return Strip.of(self.planner_params)

    @property
    def tail_pose(self) -> Pose2D | None:
        """Where the tail end is and which way the body points there, from the head's track a
        body length back (None while the head has come less than that)."""
        return tail_pose(self._s.trail, self.pose, self.params.body_length_m)

    def _may_back_away(self, t_s: float, out: FollowOutput) -> bool:
        """Whether the follower may back away from a target that came too near
        (:func:`onboard.navigator.backup.back_away_clear`, checked once per pose and map).
        Says so, once, when it may not and the robot holds instead."""
        s = self._s
        view = s.view
        last = s.follow_back_check
        if view is None:
            clear = False
        elif last is not None and last[0] == s.pose_stamp_s and last[1] is view:
            clear = last[2]
        else:
            clear = backup.back_away_clear(view, self.pose, s.trail, self.params, self._strip)
            s.follow_back_check = (s.pose_stamp_s, view, clear)
        if not clear and not s.follow_back_blocked:
            self._event(
                t_s,
                NavEventKind.INFO,
                f"the target is {out.distance_m:.2f} m away, nearer than the stand-off, and "
                "the map shows something where the tail would back into: holding instead of "
                "backing away",
            )
        s.follow_back_blocked = not clear
        return clear

    def _back_up(self, t_s: float, back: backup.BackUp, result: PlanResult) -> None:
        s = self._s
        s.backup_from = self.pose
        s.backup_started_s = t_s
        s.backups += 1
        self._event(t_s, NavEventKind.INFO, back.message(result))
        self._fire(Trigger.BACK_UP, t_s)

    def _backed_m(self) -> float:
        """How far the robot has come straight back since this back-up started (m)."""
        return backup.backed_m(self._s.backup_from, self.pose)

    def _end_back_up(self, t_s: float, how: str) -> None:
        s = self._s
        back = self._backed_m()
        s.backed_m += self.params.backup_step_m  # a cut-short back-up uses up its step too
        s.backup_from = None
        self._event(
            t_s, NavEventKind.INFO, f"backed up {max(back, 0.0):.2f} m ({how}); planning again"
        )
        self._fire(Trigger.BACKED_UP, t_s)
        self._queue_plan(t_s, PlanReason.BACKED_UP)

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
            self._event(t_s, NavEventKind.STOPPED, why)
            s.path = None
            s.goal = None
            s.pending_request = None
            self._fire(Trigger.STOP, t_s)
            self._apply_explore(self._explorer_now().on_plan_failed(t_s), t_s)
            return True
        self.stop(t_s, why)
        return True

    # ------------------------------------------------------------------- tick
    def _steer(self, t_s: float) -> tuple[float, LosOutput | None]:
        """This tick's steering (rad) and the tracker's output, from the mode's own step."""
        if self._mode is Mode.TRACKING and self._s.path is not None:
            return self._tick_tracking(t_s)
        if self._mode is Mode.BACKING:
            self._tick_backing(t_s)
            return 0.0, None  # straight back: the body was straight when it started
        if self._mode is Mode.FOLLOWING:
            return self._tick_following(t_s), None
        # outside tracking and following the yaw joints keep the last steering (the gait's
        # stop ramps the wave down only): no body reshape when the robot arrives or stops
        return self._s.steering_rad, None

    def _tick_tracking(self, t_s: float) -> tuple[float, LosOutput]:
        """Track the path: LOS/PD steering, and the ends of tracking (arrival, a block
        reached while carrying on, a stall); the steering stays as it was when it ends."""
        s = self._s
        pose = self.pose
        u, los = self._tracker.step(t_s, pose)
        s.last_los = los
        if s.carrying_on and self._clear_ahead_m() < self.params.blocked_carry_on_m:
            self._event(
                t_s,
                NavEventKind.PLANNING_FAILED,
                f"no new path found ({s.carry_on_reason}), and the path is blocked "
                f"{max(self._clear_ahead_m(), 0.0):.2f} m ahead",
            )
            s.path = None
            s.carrying_on = False
            self._fire(Trigger.PLAN_FAILED, t_s)
            if self._exploring():
                self._apply_explore(self._explorer_now().on_plan_failed(t_s), t_s)
            return s.steering_rad, los
        if los.arrived:
            self._fire(Trigger.ARRIVE, t_s)
            g = s.goal
            where = f"goal ({g.x_m:.2f}, {g.y_m:.2f})" if g is not None else "goal"
            self._event(
                t_s,
                NavEventKind.GOAL_REACHED,
                f"{where} reached at ({pose.x_m:.2f}, {pose.y_m:.2f})",
            )
            s.goal = None
            if self._exploring():
                self._apply_explore(self._explorer_now().on_arrived(t_s), t_s)
        elif self._stalled(t_s, los):
            return s.steering_rad, los
        elif (
            s.turning_round
            and self._turned_round(pose)
            and self._request_replan(t_s, PlanReason.TURNED_ROUND)
        ):
            s.turning_round = False
        return u, los

    def _turned_round(self, pose: Pose2D) -> bool:
        """Whether the robot, swinging round to a path it could not leave along, now points
        along it (within ``TURNED_ROUND_RAD`` of the curve's direction at its progress).

        The swing is no part of the plan: the head ends up to a turning diameter beside the
        curve and the body trails the head's track, not the curve, so it would cut past what
        the curve keeps its clearance from (a door's jamb beside a U-turn's way out). Planned
        again from where the robot then is, the curve leaves along its heading with the
        clearance kept from there on."""
        path = self._s.path
        assert path is not None
        curve = path.curve
        i = min(self._tracker.progress_index, curve.shape[0] - 2)
        j = min(i + _TANGENT_SAMPLES, curve.shape[0] - 1)
        dx, dy = curve[j] - curve[i]
        along = math.atan2(float(dy), float(dx))
        return abs(wrap_angle(along - pose.yaw_rad)) <= TURNED_ROUND_RAD

    def _tick_backing(self, t_s: float) -> None:
        """End the back-up once it has covered its step or run out of time."""
        elapsed = t_s - self._s.backup_started_s
        how = backup.back_up_over(self._backed_m(), elapsed, self.params)
        if how is not None:
            self._end_back_up(t_s, how)

    def _tick_following(self, t_s: float) -> float:
        """Follow the target: steer at it, and slow, hold or back away as the follower asks
        (backing away only into a clear strip, ``_may_back_away``)."""
        out = self._follower.step(t_s)
        if out.lost:
            self._fire(Trigger.TARGET_LOST, t_s)
            self._event(t_s, NavEventKind.TARGET_LOST, out.reason)
            return self._s.steering_rad
        back = out.speed is Speed.BACK and self._may_back_away(t_s, out)
        self._control.follow_speed(t_s, out, back_away=back)
        return out.steering_rad

    # ------------------------------------------------------------------- tick
    def tick(self, t_s: float) -> TickOutput:
        """One control tick: the 16 joint targets (rad) for the FPGA."""
        s = self._s
        u, los = self._steer(t_s)
        s.steering_rad = u

        joints = self._control.step(t_s, u, s.latest_imu, hold=self._mode in HOLD_MODES)
        if joints.roll_tripped:
            self._event(t_s, NavEventKind.INFO, "head rolled too far: gait paused until it settles")
        return TickOutput(joints.targets_rad, self._mode is Mode.ESTOP, u, los)


# The head's track for the tail's whereabouts (footprint.tail_pose): one point per this much
# travel, coarser than the gait's fore-and-aft sway of the head (a few cm), which would
# otherwise lay the track down several times over and put the tail half a body length too near.
_TRAIL_STEP_M = 0.1
# A robot swinging round to a path it could not leave along points along it once its heading
# is this near the curve's direction, taken over this many samples ahead of its progress.
TURNED_ROUND_RAD = math.radians(30.0)
_TANGENT_SAMPLES = 5
