"""The navigator on its own: commands, planning hand-off, safety modes, joint targets."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.control.los import LosParams
from onboard.control.steering import SteeringParams
from onboard.control.target import TargetParams
from onboard.datatypes import (
    CELL_FREE,
    CELL_OCCUPIED,
    ImuSample,
    LaserScan,
    OccupancyView,
    Path,
    Pose2D,
)
from onboard.errors import GoalRejected, InvalidParameter, InvalidState
from onboard.navigator import Fault, Mode, Navigator, NavigatorParams
from onboard.navigator.replan import PlanReason
from onboard.planning import PlannerParams, PlanResult, PlanStats, PlanStatus, ReplanReason
from tests.onboard.navigator.worlds import arc_plan, room, squeezable_plan

DT = 0.02


def make_nav(params: NavigatorParams | None = None) -> Navigator:
    return Navigator(
        params=params if params is not None else NavigatorParams(),
        gait=GaitParams(),
        los=LosParams(),
        steering=SteeringParams(),
        head=HeadParams(),
        target=TargetParams(),
        planner=PlannerParams(),
        start_pose=Pose2D(0.0, 0.0, 0.0),
    )


def free_view() -> OccupancyView:
    cells = np.full((100, 100), CELL_FREE, dtype=np.int8)
    cells[50, 80] = CELL_OCCUPIED  # a post at (4.0x, 2.5y) with 0.05 m cells
    return OccupancyView(cells, 0.05, origin_x_m=0.0, origin_y_m=0.0)


def straight_path() -> Path:
    pts = np.array([[0.0, 0.0], [2.0, 0.0]])
    return Path(waypoints=pts, curve=np.column_stack([np.linspace(0, 2, 101), np.zeros(101)]))


def plan_ok(path: Path) -> PlanResult:
    """A plan whose curve leaves along the robot's heading."""
    return PlanResult(PlanStatus.OK, path=path, stats=PlanStats(heading_aligned=True))


def run_ticks(nav: Navigator, t0: float, n: int) -> tuple[float, list[np.ndarray]]:
    out = []
    t = t0
    for _ in range(n):
        t += DT
        nav.on_imu(ImuSample(t, 0.0, 0.0, 0.0))
        out.append(nav.tick(t).joint_targets_rad)
    return t, out


def to_tracking(nav: Navigator) -> float:
    nav.set_goal(2.0, 0.0, None, 0.0)
    req = nav.take_plan_request()
    assert req is not None and req.goal == (2.0, 0.0)
    nav.on_plan_result(req.request_id, plan_ok(straight_path()), 0.1)
    assert nav.mode is Mode.TRACKING
    return 0.1


def test_a_goal_is_planned_then_tracked_with_the_gait_running() -> None:
    nav = make_nav()
    t = to_tracking(nav)
    t, targets = run_ticks(nav, t, 200)
    pitch_motion = np.ptp(np.array(targets)[:, 2::2], axis=0)
    assert pitch_motion.max() > math.radians(10.0)  # the pitch wave is running
    kinds = [e.kind for e in nav.drain_events()]
    assert "goal_accepted" in kinds and "path_planned" in kinds


def test_only_one_plan_request_is_in_flight_and_stale_answers_are_dropped() -> None:
    nav = make_nav()
    nav.set_goal(2.0, 0.0, None, 0.0)
    first = nav.take_plan_request()
    assert first is not None
    assert nav.take_plan_request() is None
    nav.set_goal(1.0, 1.0, None, 0.05)  # a newer goal while the first is being planned
    nav.on_plan_result(first.request_id, plan_ok(straight_path()), 0.1)
    assert nav.mode is Mode.PLANNING and nav.path is None  # the answer was for the old goal
    second = nav.take_plan_request()
    assert second is not None and second.goal == (1.0, 1.0)
    nav.on_plan_result(first.request_id, plan_ok(straight_path()), 0.2)  # a duplicate: ignored
    assert nav.path is None
    nav.on_plan_result(second.request_id, plan_ok(straight_path()), 0.3)
    assert nav.mode is Mode.TRACKING and nav.path is not None


def test_planning_failure_stops_and_says_why() -> None:
    nav = make_nav()
    nav.set_goal(2.0, 0.0, None, 0.0)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, PlanResult(PlanStatus.NO_ROUTE, message="walled in"), 0.1)
    assert nav.mode is Mode.STOPPED
    events = nav.drain_events()
    assert any(e.kind == "planning_failed" and "walled in" in e.message for e in events)


def test_a_goal_on_a_mapped_obstacle_is_refused_at_once() -> None:
    nav = make_nav()
    nav.on_map(free_view(), 0.0)
    with pytest.raises(GoalRejected):
        nav.set_goal(4.02, 2.52, None, 0.0)
    assert nav.mode is Mode.IDLE
    nav.set_goal(4.5, 2.52, None, 0.0)  # 0.5 m away: fine
    assert nav.mode is Mode.PLANNING


def test_a_goal_off_the_map_or_closed_off_by_mapped_walls_is_refused_at_once() -> None:
    nav = make_nav(NavigatorParams())
    cells = np.full((100, 100), CELL_FREE, dtype=np.int8)
    cells[40:61, 60] = CELL_OCCUPIED  # a closed box round (3.5, 2.5): x 3.0-4.05, y 2.0-3.05
    cells[40:61, 80] = CELL_OCCUPIED
    cells[40, 60:81] = CELL_OCCUPIED
    cells[60, 60:81] = CELL_OCCUPIED
    nav.on_map(OccupancyView(cells, 0.05, origin_x_m=0.0, origin_y_m=0.0), 0.0)
    with pytest.raises(GoalRejected, match="outside the map"):
        nav.set_goal(6.0, 1.0, None, 0.0)
    with pytest.raises(GoalRejected, match="unreachable"):
        nav.set_goal(3.5, 2.5, None, 0.0)
    assert nav.mode is Mode.IDLE and not nav.drain_events()
    nav.set_goal(4.5, 2.5, None, 0.0)  # beside the box: reachable round it
    assert nav.mode is Mode.PLANNING


def test_bad_goals_and_commands_in_the_wrong_mode_are_refused() -> None:
    nav = make_nav()
    with pytest.raises(InvalidParameter):
        nav.set_goal(math.nan, 0.0, None, 0.0)
    with pytest.raises(GoalRejected):
        nav.set_goal(1e4, 0.0, None, 0.0)
    with pytest.raises(InvalidState):
        nav.release_estop(0.0)
    with pytest.raises(InvalidState):
        nav.resume(0.0)


def test_estop_freezes_the_targets_and_asks_for_the_fpga_estop() -> None:
    nav = make_nav()
    t = to_tracking(nav)
    t, targets = run_ticks(nav, t, 100)
    nav.estop(t)
    out = nav.tick(t + DT)
    assert out.estop
    assert np.array_equal(out.joint_targets_rad, targets[-1])
    t, held = run_ticks(nav, t + DT, 20)
    assert all(np.array_equal(h, targets[-1]) for h in held)
    with pytest.raises(InvalidState):
        nav.set_goal(1.0, 0.0, None, t)
    nav.release_estop(t)
    assert nav.mode is Mode.STOPPED and not nav.tick(t + DT).estop


def test_a_fault_holds_the_posture_until_it_clears_and_the_operator_resumes() -> None:
    nav = make_nav()
    t = to_tracking(nav)
    t, targets = run_ticks(nav, t, 50)
    nav.set_faults(Fault.LIDAR_STALE, t)
    assert nav.mode is Mode.FAULT
    t, held = run_ticks(nav, t, 10)
    assert all(np.array_equal(h, targets[-1]) for h in held)
    with pytest.raises(InvalidState):
        nav.resume(t)  # still stale
    nav.set_faults(Fault.NONE, t)
    assert nav.mode is Mode.FAULT  # clearing alone does not move the robot
    nav.resume(t)
    assert nav.mode is Mode.PLANNING  # the goal is planned afresh from here
    kinds = [e.kind for e in nav.drain_events()]
    assert "fault_raised" in kinds and "fault_cleared" in kinds


def test_joint_targets_never_jump_across_mode_changes() -> None:
    nav = make_nav()
    t = to_tracking(nav)
    t, a = run_ticks(nav, t, 150)
    nav.stop(t)
    t, b = run_ticks(nav, t, 150)
    nav.set_goal(2.0, 0.5, None, t)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, plan_ok(straight_path()), t)
    t, c = run_ticks(nav, t, 150)
    seq = np.array(a + b + c)
    step = np.abs(np.diff(seq, axis=0)).max()
    limit = math.radians(GaitParams().max_step_deg) + math.radians(HeadParams().max_step_deg)
    assert step <= limit + 1e-9


def test_arrival_stops_the_gait_and_reports() -> None:
    nav = make_nav()
    t = to_tracking(nav)
    nav.on_pose(Pose2D(1.98, 0.0, 0.0), t)
    nav.tick(t + DT)
    assert nav.mode is Mode.ARRIVED
    reached = [e for e in nav.drain_events() if e.kind == "goal_reached"]
    assert [e.message for e in reached] == ["goal (2.00, 0.00) reached at (1.98, 0.00)"]
    assert nav.goal is None


def test_arrival_keeps_the_yaw_joints_bent_and_the_next_leg_starts_from_them() -> None:
    # the gait's stop ramps the wave down only; the steering is held through ARRIVED and the
    # next leg's tracker starts from it, so the body is never reshaped at once
    nav = make_nav()
    t = to_tracking(nav)
    nav.on_pose(Pose2D(1.0, 0.1, -0.4), t)  # off the path, heading away: u turns left
    t, _ = run_ticks(nav, t, 200)
    u = nav.tick(t).steering_rad
    assert u > math.radians(3.0)
    nav.on_pose(Pose2D(1.98, 0.0, 0.0), t)
    t, held = run_ticks(nav, t, 1)
    assert nav.mode is Mode.ARRIVED
    t, held = run_ticks(nav, t, 150)
    yaw = [i for i in range(len(held[-1])) if i % 2 == 1]
    sign = GaitParams().yaw_joint_sign
    assert np.allclose(np.asarray(held[-1])[yaw], sign * u, atol=math.radians(0.5))
    nav.set_goal(4.0, 0.0, None, t)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, plan_ok(straight_path()), t)
    first = nav.tick(t + DT)
    assert abs(first.steering_rad - u) <= math.radians(1.0)


def test_following_runs_a_faster_wave_and_restores_the_navigation_gait() -> None:
    nav = make_nav()
    base = nav.gait_params.temporal_freq_radps
    nav.follow(0.0)
    assert nav.mode is Mode.FOLLOWING
    assert nav.gait_params.temporal_freq_radps == base  # what the operator set is kept
    nav.set_gait(nav.gait_params.model_copy(update={"amplitude_deg": 25.0}), 0.1)
    nav.cancel(0.2)
    assert nav.mode is Mode.IDLE
    assert nav.gait_params.temporal_freq_radps == base
    assert nav.gait_params.amplitude_deg == 25.0


def _target_scan(t: float, distance_m: float) -> LaserScan:
    """A scan of a 0.12 m round target straight ahead, its centre ``distance_m`` away."""
    beams = np.linspace(-math.pi, math.pi, 1600, endpoint=False)
    b = distance_m * np.cos(beams)
    disc = b**2 - (distance_m**2 - 0.12**2)
    hit = (disc >= 0.0) & (b > 0.0)
    ranges = np.where(hit, b - np.sqrt(np.maximum(disc, 0.0)), np.inf)
    return LaserScan(stamp_s=t, angles_rad=beams, ranges_m=ranges)


def test_following_slows_the_wave_at_the_standoff_and_restores_its_speed() -> None:
    nav = make_nav()
    nav.follow(0.0)
    t = 0.0
    for start, distance, scale in ((1.5, 1.5, 1.0), (1.5, 0.58, 0.0)):
        for k in range(10):  # the target closes in within the tracker's gate
            nav.on_scan(_target_scan(t, distance + (start - distance) * (9 - k) / 9), t)
            t, _ = run_ticks(nav, t, 5)
        assert nav._gait.speed_scale == scale
    assert nav.mode is Mode.FOLLOWING and not nav._gait.paused  # slowed to rest, not paused
    t, held = run_ticks(nav, t, 20)
    pitch = np.asarray(held)[:, 2::2]  # the wave's joints but the stabilised neck
    assert np.ptp(pitch, axis=0).max() < 1e-9  # the wave stands still
    nav.cancel(t)
    assert nav.mode is Mode.IDLE and nav._gait.speed_scale == 1.0


def _come_at(nav: Navigator, t: float, distances: np.ndarray) -> float:
    for d in distances:
        nav.on_scan(_target_scan(t, float(d)), t)
        t, _ = run_ticks(nav, t, 5)
    return t


def test_following_backs_away_from_a_target_that_comes_near_while_the_way_back_is_clear() -> None:
    nav = make_nav()
    view = free_view()
    cells = view.cells.copy()
    cells[50, 80] = CELL_FREE
    nav.on_map(OccupancyView(cells, 0.05, origin_x_m=-2.5, origin_y_m=-2.5), 0.0)
    nav.follow(0.0)
    t = _come_at(nav, 0.0, np.linspace(0.9, 0.5, 12))  # the target comes at the robot
    assert nav.mode is Mode.FOLLOWING
    assert nav._gait.reverse and not nav._gait.paused  # tail first, away from it
    t = _come_at(nav, t, np.linspace(0.5, 0.62, 6))  # it is at the stand-off again
    assert not nav._gait.reverse
    t = _come_at(nav, t, np.linspace(0.62, 0.5, 6))
    assert nav._gait.reverse
    nav.cancel(t)
    assert not nav._gait.reverse  # the back-away ends with the following
    assert not [e for e in nav.drain_events() if "holding" in e.message]


def test_the_tail_is_found_a_body_length_back_along_the_heads_track() -> None:
    nav = make_nav()
    length = nav.params.body_length_m
    assert nav.tail_pose is None  # the head has not come a body length yet
    # forward 1 m along x, then a quarter circle of radius 1 m to the left, swaying 3 cm
    # back and forth; then 0.3 m back along the arc (backing up retraces the track)
    track = [(x, 0.0) for x in np.arange(0.0, 1.0, 0.01)]
    track += [(1.0 + math.sin(a), 1.0 - math.cos(a)) for a in np.arange(0.0, math.pi / 2, 0.01)]
    swayed = []
    for k, (x, y) in enumerate(track):
        swayed.append((x, y))
        if k % 5 == 4 and k >= 5:
            swayed.append(track[k - 3])  # a step back, as the gait sways the head
    a_back = math.pi / 2 - 0.3
    swayed += [
        (1.0 + math.sin(a), 1.0 - math.cos(a)) for a in np.arange(math.pi / 2, a_back, -0.01)
    ]
    for x, y in swayed:
        nav.on_pose(Pose2D(float(x), float(y), 0.0), 0.0)
    tail = nav.tail_pose
    assert tail is not None
    # the head is 0.3 rad short of the arc's end: the tail lies a body length back along it
    head_s = 1.0 + a_back  # arc length of the head along the track
    tail_s = head_s - length
    assert tail_s < 1.0  # on the straight part
    assert (tail.x_m, tail.y_m) == pytest.approx((tail_s, 0.0), abs=0.06)
    assert abs(tail.yaw_rad) < math.radians(12.0)  # pointing along the straight


def test_following_holds_when_something_is_behind_instead_of_backing_into_it() -> None:
    nav = make_nav()
    cells = np.full((100, 100), CELL_FREE, dtype=np.int8)
    cells[45:56, 10:14] = CELL_OCCUPIED  # a box 1.8-2.0 m behind the head (the body is 1.65 m)
    nav.on_map(OccupancyView(cells, 0.05, origin_x_m=-2.5, origin_y_m=-2.5), 0.0)
    nav.follow(0.0)
    t = _come_at(nav, 0.0, np.linspace(0.9, 0.5, 12))
    assert nav.mode is Mode.FOLLOWING and nav._gait.paused and not nav._gait.reverse
    t = _come_at(nav, t, np.full(4, 0.5))
    holding = [e for e in nav.drain_events() if "holding instead of backing away" in e.message]
    assert len(holding) == 1  # said once, not every tick


def test_no_progress_along_the_path_stops_the_robot_and_says_why() -> None:
    # the pose never moves (stuck, or the SLAM pose froze): after stall_timeout_s the navigator
    # stops, keeps the goal, and the gait ramps down
    nav = make_nav()
    timeout = nav.params.stall_timeout_s
    t = to_tracking(nav)
    t, _ = run_ticks(nav, t, round((timeout - 1.0) / DT))
    assert nav.mode is Mode.TRACKING
    t, _ = run_ticks(nav, t, round(2.0 / DT))
    assert nav.mode is Mode.STOPPED
    assert nav.goal == (2.0, 0.0)
    stopped = [e for e in nav.drain_events() if e.kind == "stopped"]
    assert len(stopped) == 1 and "no progress" in stopped[0].message
    _, targets = run_ticks(nav, t, round(5.0 / DT))
    assert np.allclose(targets[-1][2::2], 0.0, atol=1e-6)  # the pitch wave has ramped out


def test_progress_along_the_path_keeps_the_stall_clock_from_firing() -> None:
    nav = make_nav()
    timeout = nav.params.stall_timeout_s
    step = nav.params.stall_min_progress_m * 1.5
    t = to_tracking(nav)
    x = 0.0
    # creeping slowly but steadily: stall_min_progress_m * 1.5 per (timeout / 2)
    for _ in range(6):
        t, _ = run_ticks(nav, t, round(timeout / 2.0 / DT))
        x += step
        nav.on_pose(Pose2D(x, 0.0, 0.0), t)
    assert nav.mode is Mode.TRACKING


def test_a_new_path_restarts_the_stall_clock_and_zero_disables_it() -> None:
    nav = make_nav()
    timeout = nav.params.stall_timeout_s
    t = to_tracking(nav)
    t, _ = run_ticks(nav, t, round(0.75 * timeout / DT))
    nav.set_goal(2.0, 0.5, None, t)  # a new goal: a new path, progress counted afresh
    req = nav.take_plan_request()
    assert req is not None
    path = Path(
        waypoints=np.array([[0.0, 0.0], [2.0, 0.5]]),
        curve=np.column_stack([np.linspace(0, 2, 101), np.linspace(0, 0.5, 101)]),
    )
    nav.on_plan_result(req.request_id, plan_ok(path), t)
    t, _ = run_ticks(nav, t, round(0.75 * timeout / DT))
    assert nav.mode is Mode.TRACKING

    never = make_nav(NavigatorParams(stall_timeout_s=0.0))
    t = to_tracking(never)
    run_ticks(never, t, round(3.0 * timeout / DT))
    assert never.mode is Mode.TRACKING


def _four_metres_along_x() -> Path:
    """A 4 m straight path along +x from the origin, sampled every 0.02 m."""
    return Path(
        waypoints=np.array([[0.0, 0.0], [4.0, 0.0]]),
        curve=np.column_stack([np.linspace(0.0, 4.0, 201), np.zeros(201)]),
    )


def _on_a_long_path(
    params: NavigatorParams | None = None, x_m: float = 0.5, y_m: float = 0.0
) -> tuple[Navigator, float, Path]:
    """A navigator tracking a 4 m straight path along +x (samples every 0.02 m) from the
    origin, its robot at (``x_m``, ``y_m``) on it: the navigator, the time and the path."""
    nav = make_nav(params)
    path = _four_metres_along_x()
    nav.set_goal(4.0, 0.0, None, 0.0)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, plan_ok(path), 0.1)
    assert nav.mode is Mode.TRACKING
    nav.on_pose(Pose2D(x_m, y_m, 0.0), 0.1)
    t, _ = run_ticks(nav, 0.1, 5)
    return nav, t, path


def _blocked_then_no_path(nav: Navigator, t: float, blocked_index: int) -> list[Pose2D]:
    """A map update finds the path blocked from ``blocked_index`` on; every replan it leads
    to fails. The starts of those replans."""
    nav.on_map(free_view(), t, ReplanReason.BLOCKED, blocked_index)
    starts = []
    while (req := nav.take_plan_request()) is not None:
        starts.append(req.start)
        failed = PlanResult(PlanStatus.CANNOT_SMOOTH, message="no arc")
        nav.on_plan_result(req.request_id, failed, t)
    assert starts
    return starts


def test_a_path_blocked_far_ahead_is_followed_on_while_no_new_path_is_found() -> None:
    nav, t, path = _on_a_long_path(x_m=0.5)
    _blocked_then_no_path(nav, t, 150)  # blocked from x = 3.0 m: 2.5 m ahead
    assert nav.mode is Mode.TRACKING and nav.path is path
    events = nav.drain_events()
    assert not any(e.kind == "planning_failed" for e in events)
    assert any(e.kind == "info" and "carrying on" in e.message for e in events)
    # The next map update that still finds it blocked asks again, and a new path is taken.
    t += nav.params.replan_min_interval_s
    nav.on_map(free_view(), t, ReplanReason.BLOCKED, 150)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, plan_ok(straight_path()), t)
    assert nav.mode is Mode.TRACKING and nav.path is not path


def test_a_path_blocked_near_the_robot_stops_it_when_no_new_path_is_found() -> None:
    nav, t, _ = _on_a_long_path(x_m=2.5)
    _blocked_then_no_path(nav, t, 150)  # 0.5 m ahead: less than blocked_carry_on_m
    assert nav.mode is Mode.STOPPED and nav.path is None
    assert any(e.kind == "planning_failed" for e in nav.drain_events())
    # A block of unknown place counts as here; 0 turns carrying on off.
    for params, index in ((NavigatorParams(), None), (NavigatorParams(blocked_carry_on_m=0), 199)):
        nav, t, _ = _on_a_long_path(params, x_m=0.2)
        nav.on_map(free_view(), t, ReplanReason.BLOCKED, index)
        while (req := nav.take_plan_request()) is not None:
            nav.on_plan_result(req.request_id, PlanResult(PlanStatus.NO_ROUTE, message="-"), t)
        assert nav.mode is Mode.STOPPED, (params, index)


def test_carrying_on_stops_short_of_the_block_when_no_path_turns_up() -> None:
    nav, t, _ = _on_a_long_path(x_m=0.5)
    _blocked_then_no_path(nav, t, 150)
    x = 0.5
    while nav.mode is Mode.TRACKING and x < 3.0:
        x += 0.05
        nav.on_pose(Pose2D(x, 0.0, 0.0), t)
        t, _ = run_ticks(nav, t, 5)
    assert nav.mode is Mode.STOPPED
    # stopped with blocked_carry_on_m still clear, give or take a tick's creep
    assert 3.0 - x == pytest.approx(nav.params.blocked_carry_on_m, abs=0.06)
    failed = [e for e in nav.drain_events() if e.kind == "planning_failed"]
    assert len(failed) == 1 and "blocked" in failed[0].message
    assert "cannot_smooth: no arc" in failed[0].message  # the planner's verdict is kept


def test_no_route_at_all_is_not_carried_on_however_far_the_block() -> None:
    # No route even through unknown space taken as free: more map can only add walls.
    for stats, carried in ((PlanStats(), False), (PlanStats(timed_out=True), True)):
        nav, t, _ = _on_a_long_path(x_m=0.5)
        nav.on_map(free_view(), t, ReplanReason.BLOCKED, 150)
        while (req := nav.take_plan_request()) is not None:
            result = PlanResult(PlanStatus.NO_ROUTE, stats=stats, message="walled in")
            nav.on_plan_result(req.request_id, result, t)
        assert (nav.mode is Mode.TRACKING) is carried, stats


def test_a_path_found_clear_again_is_no_longer_carried_on_as_blocked() -> None:
    nav, t, path = _on_a_long_path(x_m=0.5)
    _blocked_then_no_path(nav, t, 150)
    nav.on_map(free_view(), t + 0.5, None)  # the block is gone from the map
    x = 0.5
    while x < 3.5:
        x += 0.05
        nav.on_pose(Pose2D(x, 0.0, 0.0), t)
        t, _ = run_ticks(nav, t, 5)
    assert nav.mode is Mode.TRACKING and nav.path is path


def test_a_replan_for_a_block_far_ahead_keeps_the_stretch_ahead_of_the_robot() -> None:
    nav, t, path = _on_a_long_path(x_m=0.5, y_m=0.03)
    nav.on_map(free_view(), t, ReplanReason.BLOCKED, 150)  # blocked 2.5 m ahead
    req = nav.take_plan_request()
    assert req is not None
    keep = nav.params.replan_commit_m
    # planned on from replan_commit_m ahead on the path, along its tangent
    assert req.start.x_m == pytest.approx(0.5 + keep, abs=0.021)
    assert req.start.y_m == 0.0 and req.start.yaw_rad == 0.0
    # the answer is joined on: the path runs from the robot's projection along the old one
    # to that point, then along the new one
    new = Path(
        waypoints=np.array([[req.start.x_m, 0.0], [req.start.x_m + 1.0, 1.0]]),
        curve=np.column_stack(
            [req.start.x_m + np.linspace(0.0, 1.0, 51), np.linspace(0.0, 1.0, 51)]
        ),
        curvature_per_m=np.zeros(51),
    )
    nav.on_plan_result(req.request_id, plan_ok(new), t)
    got = nav.path
    assert got is not None and got is not path and nav.mode is Mode.TRACKING
    assert got.curve[0, 0] == pytest.approx(0.5, abs=0.021)
    assert np.array_equal(got.curve[-51:], new.curve)
    before = got.curve[:-51]
    assert np.all(before[:, 1] == 0.0) and np.all(np.diff(before[:, 0]) > 0.0)
    assert got.curvature_per_m is not None and got.curvature_per_m.shape == (len(got.curve),)
    message = [e.message for e in nav.drain_events() if e.kind == "path_planned"][-1]
    assert "kept" in message


def test_replans_plan_from_the_robot_unless_the_block_is_far_ahead() -> None:
    # a block near the robot, a deviation, and replan_commit_m = 0: from the robot's pose
    for params, check, index in (
        (NavigatorParams(), ReplanReason.BLOCKED, 60),  # 0.7 m ahead: less than 2 x 0.5
        (NavigatorParams(), ReplanReason.DEVIATED, None),
        (NavigatorParams(replan_commit_m=0.0), ReplanReason.BLOCKED, 150),
    ):
        nav, t, _ = _on_a_long_path(params, x_m=0.5, y_m=0.03)
        nav.on_map(free_view(), t, check, index)
        req = nav.take_plan_request()
        assert req is not None and req.commit_index is None, (params, check)
        assert (req.start.x_m, req.start.y_m) == (0.5, 0.03)
    # near the goal there is nothing to plan on from
    nav, t, _ = _on_a_long_path(x_m=3.6)
    nav.on_map(free_view(), t, ReplanReason.BLOCKED, 199)
    req = nav.take_plan_request()
    assert req is not None and req.commit_index is None


def test_a_failed_replan_from_ahead_is_asked_again_from_the_robot() -> None:
    nav, t, path = _on_a_long_path(x_m=0.5, y_m=0.03)
    starts = _blocked_then_no_path(nav, t, 150)
    assert len(starts) == 2
    assert starts[0].x_m > 0.9 and (starts[1].x_m, starts[1].y_m) == (0.5, 0.03)
    assert nav.mode is Mode.TRACKING and nav.path is path  # then carrying on
    # and a success from the robot's pose is taken as it is
    t += nav.params.replan_min_interval_s
    nav.on_map(free_view(), t, ReplanReason.BLOCKED, 150)
    req = nav.take_plan_request()
    assert req is not None and req.commit_index is not None
    nav.on_plan_result(req.request_id, PlanResult(PlanStatus.NO_ROUTE, message="none"), t)
    again = nav.take_plan_request()
    assert again is not None and again.commit_index is None
    fresh = straight_path()
    nav.on_plan_result(again.request_id, plan_ok(fresh), t)
    assert nav.path is fresh


def test_a_path_check_on_a_path_replaced_since_is_dropped() -> None:
    nav, t, path = _on_a_long_path(x_m=0.5)
    nav.on_map(free_view(), t, ReplanReason.BLOCKED, 150, straight_path())  # another path's
    assert nav.take_plan_request() is None
    nav.on_map(free_view(), t, ReplanReason.BLOCKED, 150, path)  # this one's
    assert nav.take_plan_request() is not None


# -- backing up from an obstacle too close ahead ---------------------------------------------


def _answer(nav: Navigator, result: PlanResult, t: float) -> None:
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, result, t)


def _back_up_by(nav: Navigator, t: float, back_m: float) -> float:
    """Ticks while the pose moves ``back_m`` straight back (along -x) over 5 s."""
    for k in range(1, 251):
        t += DT
        nav.on_pose(Pose2D(-back_m * k / 250, 0.0, 0.0), t)
        nav.on_imu(ImuSample(t, 0.0, 0.0, 0.0))
        nav.tick(t)
        if nav.mode is not Mode.BACKING:
            break
    return t


def test_a_path_off_the_heading_is_backed_away_from_then_planned_again() -> None:
    nav = make_nav()
    nav.on_map(room((0.35, 0.0), (0.35, 0.1), (0.35, -0.1)), 0.0)  # a wall 0.35 m ahead
    nav.set_goal(-1.0, 1.0, None, 0.0)
    _answer(nav, squeezable_plan(aligned=False), 0.1)
    assert nav.mode is Mode.BACKING and nav.path is None  # the path off the heading: not taken
    assert nav.backups == 1
    events = nav.drain_events()
    assert any(e.kind == "info" and "backing up 0.15 m" in e.message for e in events)
    assert nav.take_plan_request() is None  # nothing is planned while it backs up
    t, targets = run_ticks(nav, 0.1, 100)
    assert nav._gait.reverse and nav.mode is Mode.BACKING  # the wave runs head-wards
    assert np.ptp(np.array(targets)[:, 2::2], axis=0).max() > math.radians(10.0)
    assert np.abs(np.array(targets)[-1, 1::2]).max() < 1e-9  # straight: the yaw joints at 0
    t = _back_up_by(nav, t, 0.16)
    assert nav.mode is Mode.PLANNING
    events = nav.drain_events()
    assert any("backed up 0.1" in e.message and "(done)" in e.message for e in events)
    req = nav.take_plan_request()
    assert req is not None and req.reason == "backed up"
    assert req.start.x_m == pytest.approx(-0.16, abs=0.01)  # planned from where it backed to
    nav.on_plan_result(req.request_id, squeezable_plan(aligned=True), t)
    assert nav.mode is Mode.TRACKING and nav.path is not None
    run_ticks(nav, t, 5)
    assert not nav._gait.reverse  # head first again


def test_backing_up_stops_at_its_limit_and_then_takes_the_path_off_the_heading() -> None:
    nav = make_nav(NavigatorParams(backup_step_m=0.2, backup_max_m=0.4))
    nav.on_map(room(), 0.0)
    nav.set_goal(-1.0, 1.0, None, 0.0)
    t = 0.1
    for _ in range(2):
        _answer(nav, squeezable_plan(aligned=False), t)
        assert nav.mode is Mode.BACKING
        for _ in range(400):  # the pose moves back 0.2 m more each time
            t += DT
            nav.on_pose(Pose2D(nav.pose.x_m - 0.002, 0.0, 0.0), t)
            nav.tick(t)
            if nav.mode is not Mode.BACKING:
                break
        assert nav.mode is Mode.PLANNING
    _answer(nav, squeezable_plan(aligned=False), t)  # 0.4 m backed up: no more
    assert nav.mode is Mode.TRACKING and nav.path is not None
    nav.set_goal(-1.5, 1.0, None, t)  # a new goal may back up again
    _answer(nav, squeezable_plan(aligned=False), t)
    assert nav.mode is Mode.BACKING


def test_a_back_up_that_makes_no_headway_ends_at_its_time_limit() -> None:
    nav = make_nav(NavigatorParams(backup_timeout_s=3.0))
    nav.on_map(room(), 0.0)
    nav.set_goal(-1.0, 1.0, None, 0.0)
    _answer(nav, squeezable_plan(aligned=False), 0.1)
    t, _ = run_ticks(nav, 0.1, 140)  # 2.8 s, the pose never moves
    assert nav.mode is Mode.BACKING
    run_ticks(nav, t, 20)
    assert nav.mode is Mode.PLANNING
    assert any("time limit reached" in e.message for e in nav.drain_events())
    assert nav.take_plan_request() is not None


def test_stop_cancel_and_estop_end_a_back_up() -> None:
    for command, mode in (("stop", Mode.STOPPED), ("cancel", Mode.IDLE), ("estop", Mode.ESTOP)):
        nav = make_nav()
        nav.on_map(room(), 0.0)
        nav.set_goal(-1.0, 1.0, None, 0.0)
        _answer(nav, squeezable_plan(aligned=False), 0.1)
        assert nav.mode is Mode.BACKING
        t, _ = run_ticks(nav, 0.1, 50)
        getattr(nav, command)(t)
        assert nav.mode is mode
        t, targets = run_ticks(nav, t, 200)
        assert nav.mode is mode and nav.take_plan_request() is None
        if mode is Mode.ESTOP:
            assert np.ptp(np.array(targets), axis=0).max() == 0.0  # frozen
        else:
            assert np.ptp(np.array(targets[-20:])[:, 2::2], axis=0).max() < 1e-6  # ramped down


def test_a_back_up_stops_short_when_a_new_map_shows_something_behind() -> None:
    nav = make_nav()
    nav.on_map(room(), 0.0)
    nav.set_goal(-1.0, 1.0, None, 0.0)
    _answer(nav, squeezable_plan(aligned=False), 0.1)
    t, _ = run_ticks(nav, 0.1, 10)
    nav.on_map(room((-2.5, 0.0)), t)  # clear of the strip: backing goes on
    assert nav.mode is Mode.BACKING
    nav.on_map(room((-1.78, 0.0)), t)  # within the step behind the tail
    assert nav.mode is Mode.PLANNING
    assert any("stopped short" in e.message for e in nav.drain_events())
    assert nav.take_plan_request() is not None


def test_a_first_turn_that_swings_the_body_into_an_obstacle_beside_it_waits_for_a_lead_out() -> (
    None
):
    # The body lies along -x behind the head; a post 0.175 m to its right, 0.775 m behind
    # the head (a cell's centre), is where the body swings out when it bends into a left
    # turn. Going straight 1.65 - 0.775 + 0.1 m first leaves it behind the tail by then.
    nav = make_nav()
    nav.on_map(room((-0.775, -0.175)), 0.0)
    nav.set_goal(1.0, 1.0, None, 0.0)
    _answer(nav, arc_plan(), 0.1)
    assert nav.mode is Mode.PLANNING and nav.path is None
    events = nav.drain_events()
    assert any("m behind the head on the body's right" in e.message for e in events)
    assert any("straight ahead first" in e.message for e in events), events
    req = nav.take_plan_request()
    assert req is not None and req.lead_out is not None
    assert (req.start.x_m, req.start.y_m, req.start.yaw_rad) == pytest.approx((0.975, 0.0, 0.0))
    nav.on_plan_result(req.request_id, arc_plan(0.975), 0.2)
    assert nav.mode is Mode.TRACKING and nav.path is not None
    curve = nav.path.curve
    assert tuple(curve[0]) == pytest.approx((0.0, 0.0))
    assert tuple(curve[-1]) == pytest.approx((1.975, 1.0))
    straight = curve[curve[:, 0] <= 0.975]
    assert np.abs(straight[:, 1]).max() < 1e-12  # straight ahead to the lead-out's end
    assert np.all(np.diff(curve[:, 0]) > -1e-12)  # one curve, no step back at the joint
    assert nav.path.curvature_per_m is not None
    assert np.all(nav.path.curvature_per_m[: straight.shape[0] - 1] == 0.0)
    planned = [e.message for e in nav.drain_events() if e.kind == "path_planned"]
    assert planned and planned[0].endswith("after 0.97 m straight ahead")
    assert nav.take_plan_request() is None


def test_a_lead_out_without_a_plan_from_its_end_takes_the_first_plan() -> None:
    nav = make_nav()
    nav.on_map(room((-0.8, -0.2)), 0.0)
    nav.set_goal(1.0, 1.0, None, 0.0)
    first = arc_plan()
    _answer(nav, first, 0.1)
    _answer(nav, PlanResult(PlanStatus.NO_ROUTE), 0.2)
    assert nav.mode is Mode.TRACKING and nav.path is first.path
    events = [e.message for e in nav.drain_events()]
    assert any("no path from the end of the straight lead-out" in m for m in events), events


def test_after_a_fault_the_body_goes_on_from_the_held_posture() -> None:
    """A 3 s fault, resume and a new plan: no tick changes a joint more than the wave itself
    does while tracking (the body is not straightened and re-formed at the step limit)."""
    nav = make_nav()
    t = to_tracking(nav)
    t, before = run_ticks(nav, t, 300)
    wave_step = np.max(np.abs(np.diff(np.array(before[-100:]), axis=0)))
    nav.set_faults(Fault.LIDAR_STALE, t)
    t, held = run_ticks(nav, t, 150)
    nav.set_faults(Fault.NONE, t)
    nav.resume(t)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, plan_ok(straight_path()), t)
    assert nav.mode is Mode.TRACKING
    t, after = run_ticks(nav, t, 150)
    seq = np.array([held[-1], *after])
    assert np.max(np.abs(np.diff(seq, axis=0))) <= 1.05 * wave_step


def test_an_fpga_back_holding_its_angles_keeps_the_wave() -> None:
    nav = make_nav()
    t = to_tracking(nav)
    t, _ = run_ticks(nav, t, 300)
    nav.set_faults(Fault.FPGA_LINK, t)
    t, held = run_ticks(nav, t, 50)
    measured = held[-1] + math.radians(0.5)
    nav.hold_posture(measured, t)
    t, still = run_ticks(nav, t, 10)
    assert all(np.array_equal(s, measured) for s in still)
    nav.set_faults(Fault.NONE, t)
    nav.resume(t)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, plan_ok(straight_path()), t)
    t, after = run_ticks(nav, t, 5)
    assert np.max(np.abs(after[0] - measured)) <= math.radians(3.0) + 1e-9
    assert np.ptp(np.array(after)[:, 2::2], axis=0).max() > 0.0  # the wave still runs


def test_a_robot_swung_round_to_a_path_it_could_not_leave_along_plans_again() -> None:
    # The planner's last resort: a curve that does not leave along the heading (the robot
    # faces away from it). The robot swings round to it off the curve; once it points along
    # it, the rest is planned again from where it is, once.
    nav = make_nav()
    nav.on_pose(Pose2D(0.0, 0.0, math.pi), 0.0)
    path = _four_metres_along_x()
    nav.set_goal(4.0, 0.0, None, 0.0)
    req = nav.take_plan_request()
    assert req is not None
    nav.on_plan_result(req.request_id, PlanResult(PlanStatus.OK, path=path), 0.1)
    assert nav.mode is Mode.TRACKING
    t = 0.1
    for yaw_deg in (180.0, 120.0, 60.0, 35.0):  # still turning
        nav.on_pose(Pose2D(0.1, 0.2, math.radians(yaw_deg)), t)
        t, _ = run_ticks(nav, t, 60)
        assert nav.take_plan_request() is None, yaw_deg
    nav.on_pose(Pose2D(0.1, 0.3, math.radians(25.0)), t)
    t, _ = run_ticks(nav, t, 1)
    req = nav.take_plan_request()
    assert req is not None and req.reason is PlanReason.TURNED_ROUND
    assert (req.start.x_m, req.start.y_m) == (0.1, 0.3) and req.commit_index is None
    assert any("turned round" in e.message for e in nav.drain_events())
    nav.on_plan_result(req.request_id, plan_ok(path), t)
    for _ in range(5):  # the new curve leaves along the heading: no more such replans
        t, _ = run_ticks(nav, t, 60)
        assert nav.take_plan_request() is None


def test_a_path_that_leaves_along_the_heading_is_not_planned_again_as_the_robot_turns() -> None:
    nav, t, _ = _on_a_long_path()
    for yaw_deg in (40.0, 10.0, 0.0):
        nav.on_pose(Pose2D(0.6, 0.0, math.radians(yaw_deg)), t)
        t, _ = run_ticks(nav, t, 60)
        assert nav.take_plan_request() is None
