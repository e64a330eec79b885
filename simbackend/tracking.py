"""Closed-loop harness: our guidance and control laws driving a :class:`SimWorld` directly.

No service and no devices: every control tick (``control_rate_hz``, 50 Hz by default) reads the
ground-truth head pose (standing in for the SLAM) and runs the robot's control pipeline
(:mod:`onboard.control.pipeline`): LOS + PD or the target follower, the creeping gait with its
roll guard, the head stabiliser's neck target, all fed one IMU sample made from
:meth:`SimWorld.head_state` plus seeded Gaussian noise. The targets are applied at once (no FPGA
interpolation) and the physics (240 Hz) steps up to the next tick.

Courses are defined in the robot's start frame (head at the origin, facing +x) and placed in
the world at the head's start pose. The cross-track error is the distance from the head's true
centre to the path curve, counted from the moment it first comes within ``converge_m`` (5 cm)
of the path until arrival (:class:`simbackend.metrics.TrackingRecorder`).

Units: metres, radians, seconds (degrees only in parameter names that say so).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.control.los import LosOutput, LosParams
from onboard.control.pipeline import ControlPipeline
from onboard.control.steering import SteeringParams
from onboard.control.target import FollowOutput, TargetParams
from onboard.datatypes import FloatArray, ImuSample, LaserScan, Path, Pose2D
from simbackend.lidarcast import open_caster
from simbackend.metrics import Summary, TrackingRecorder
from simbackend.scenes import Scene, TargetSpec, load_scene
from simbackend.world import SimWorld


class HarnessParams(BaseModel):
    """How the harness runs the loop and what the simulated sensors add."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    control_rate_hz: float = Field(50.0, gt=0.0, le=240.0)
    imu_tilt_noise_deg: float = Field(0.1, ge=0.0, description="sigma on roll and pitch")
    imu_rate_noise_dps: float = Field(0.1, ge=0.0, description="sigma on the gyro, deg/s")
    lidar_rate_hz: float = Field(10.0, gt=0.0)
    lidar_beams: int = Field(720, ge=8)
    lidar_max_range_m: float = Field(6.0, gt=0.0)
    pose_noise_m: float = Field(
        0.0, ge=0.0, description="sigma on x and y of the pose the tracker gets (a SLAM's error)"
    )
    pose_noise_yaw_deg: float = Field(0.0, ge=0.0, description="sigma on its yaw, degrees")
    pose_rate_hz: float | None = Field(
        None,
        gt=0.0,
        description="the tracker's pose is renewed at this rate and held between "
        "(a SLAM's scan rate); None: every control tick",
    )
    converge_m: float = Field(0.05, gt=0.0)
    settle_m: float = Field(0.01, gt=0.0, description="CourseResult.settled_max_m from here")
    seed: int = 0


@dataclass(frozen=True, slots=True)
class Course:
    """A path in the robot's start frame (m) and how long it may take (s)."""

    name: str
    curve: FloatArray
    curvature_per_m: FloatArray
    time_limit_s: float

    def in_world(self, start: Pose2D) -> Path:
        """The course placed at the head's start pose."""
        c, s = math.cos(start.yaw_rad), math.sin(start.yaw_rad)
        rot = np.array([[c, -s], [s, c]])
        pts = self.curve @ rot.T + np.array([start.x_m, start.y_m])
        return Path(waypoints=pts[[0, -1]], curve=pts, curvature_per_m=self.curvature_per_m)


def _arcs(
    pieces: list[tuple[float, float]], spacing_m: float = 0.02
) -> tuple[FloatArray, FloatArray]:
    """Concatenate pieces (length m, curvature 1/m) from the origin heading +x."""
    x, y, th = 0.0, 0.0, 0.0
    pts = [(x, y)]
    kap = [pieces[0][1]]
    for length, k in pieces:
        n = max(math.ceil(length / spacing_m), 1)
        ds = length / n
        for _ in range(n):
            if abs(k) < 1e-12:
                x += ds * math.cos(th)
                y += ds * math.sin(th)
            else:
                nth = th + k * ds
                x += (math.sin(nth) - math.sin(th)) / k
                y -= (math.cos(nth) - math.cos(th)) / k
                th = nth
            pts.append((x, y))
            kap.append(k)
    return np.array(pts, dtype=np.float64), np.array(kap, dtype=np.float64)


def straight_course(
    offset_m: float = 0.3, length_m: float = 2.0, time_s: float = 130.0, heading_deg: float = 0.0
) -> Course:
    """A straight line ``offset_m`` to the right of the head, turned ``heading_deg`` (> 0 to the
    right) from the start heading about the point nearest the head: the head starts with a
    heading error of ``heading_deg``."""
    curve, kap = _arcs([(length_m, 0.0)])
    a = -math.radians(heading_deg)
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    curve = curve @ rot.T + np.array([0.0, -offset_m])
    name = "straight" if heading_deg == 0.0 else f"straight-{heading_deg:g}deg"
    return Course(name, curve, kap, time_s)


def arc_course(radius_m: float = 1.5, angle_deg: float = 60.0, time_s: float = 100.0) -> Course:
    """A short lead-in, then a left arc of ``radius_m`` (starts on the path)."""
    curve, kap = _arcs([(0.2, 0.0), (radius_m * math.radians(angle_deg), 1.0 / radius_m)])
    return Course("arc", curve, kap, time_s)


def s_curve_course(radius_m: float = 1.5, angle_deg: float = 35.0, time_s: float = 110.0) -> Course:
    """A lead-in, a left arc and a right arc of ``radius_m`` (starts on the path)."""
    arc = radius_m * math.radians(angle_deg)
    curve, kap = _arcs([(0.2, 0.0), (arc, 1.0 / radius_m), (arc, -1.0 / radius_m)])
    return Course("s-curve", curve, kap, time_s)


def turn_course(
    radius_m: float = 1.0,
    angle_deg: float = 90.0,
    lead_m: float = 0.6,
    exit_m: float = 0.4,
    *,
    left: bool = True,
    time_s: float = 160.0,
) -> Course:
    """A straight ``lead_m``, then an arc of ``radius_m`` turning left (or right) by
    ``angle_deg``, then a straight ``exit_m`` (starts on the path): the planner's
    straight-to-arc and arc-to-straight transitions (DESIGN §6)."""
    k = (1.0 if left else -1.0) / radius_m
    curve, kap = _arcs([(lead_m, 0.0), (radius_m * math.radians(angle_deg), k), (exit_m, 0.0)])
    return Course(f"turn-{'left' if left else 'right'}-r{radius_m:g}", curve, kap, time_s)


def standard_courses() -> list[Course]:
    return [straight_course(), arc_course(), s_curve_course()]


@dataclass(slots=True)
class CourseResult:
    """What one closed-loop run measured (metres, degrees, seconds)."""

    name: str
    cross_track: Summary
    arrived: bool
    time_s: float
    head_pitch_abs_deg: Summary
    head_roll_abs_deg: Summary = field(default_factory=lambda: Summary.of(np.zeros(0)))
    settled_max_m: float = math.nan
    """max cross-track error after the head first comes within ``settle_m`` (1 cm) of the path:
    the overshoot after an approach, beside ``cross_track.max`` that includes the approach"""
    head_xy: list[tuple[float, float]] = field(default_factory=list)
    yaw_rate_dps: float = math.nan
    contacts: int = 0


class _Sensors:
    """The harness's simulated IMU: ground truth plus seeded Gaussian noise."""

    def __init__(self, world: SimWorld, params: HarnessParams) -> None:
        self._world = world
        self._rng = np.random.default_rng(params.seed)
        self._tilt = math.radians(params.imu_tilt_noise_deg)
        self._rate = math.radians(params.imu_rate_noise_dps)

    def imu(self, t_s: float) -> ImuSample:
        hs = self._world.head_state()
        roll, pitch, yaw = (float(v) for v in hs.rpy_rad)
        n = self._rng.normal(size=5)
        gyro = hs.angular_velocity_body_radps + self._rate * n[2:5]
        acc = hs.specific_force_body_mps2
        return ImuSample(
            stamp_s=t_s,
            roll_rad=roll + self._tilt * float(n[0]),
            pitch_rad=pitch + self._tilt * float(n[1]),
            yaw_rad=yaw,
            rate_radps=(float(gyro[0]), float(gyro[1]), float(gyro[2])),
            accel_mps2=(float(acc[0]), float(acc[1]), float(acc[2])),
        )


class _PoseSource:
    """What stands in for the SLAM: the true head pose, optionally noisy and held between
    updates at ``pose_rate_hz`` (seeded apart from the IMU's noise)."""

    def __init__(self, params: HarnessParams) -> None:
        self._p = params
        self._rng = np.random.default_rng([params.seed, 1])
        self._held: Pose2D | None = None
        self._next_s = -math.inf

    def pose(self, t_s: float, true: Pose2D) -> Pose2D:
        p = self._p
        if p.pose_rate_hz is not None and self._held is not None and t_s < self._next_s - 1e-9:
            return self._held
        if p.pose_rate_hz is not None:
            self._next_s = t_s + 1.0 / p.pose_rate_hz
        if p.pose_noise_m > 0.0 or p.pose_noise_yaw_deg > 0.0:
            n = self._rng.normal(size=3)
            true = Pose2D(
                true.x_m + p.pose_noise_m * float(n[0]),
                true.y_m + p.pose_noise_m * float(n[1]),
                true.yaw_rad + math.radians(p.pose_noise_yaw_deg) * float(n[2]),
            )
        self._held = true
        return true


StepFn = Callable[[float, Pose2D], tuple[float, bool]]
"""Per control tick: (t_s, head pose) -> (steering u, done)."""


class ClosedLoop:
    """The robot's control pipeline around one :class:`SimWorld`; a step function supplies
    the steering value each tick (from ``control.tracker``, ``control.follower`` or a fixed
    value)."""

    def __init__(
        self,
        world: SimWorld,
        *,
        gait: GaitParams | None = None,
        head: HeadParams | None = None,
        los: LosParams | None = None,
        steering: SteeringParams | None = None,
        target: TargetParams | None = None,
        harness: HarnessParams | None = None,
    ) -> None:
        self.world = world
        self.params = harness if harness is not None else HarnessParams()
        self.control = ControlPipeline(
            gait=gait, head=head, los=los, steering=steering, target=target
        )
        self.sensors = _Sensors(world, self.params)
        self.pitch_deg: list[float] = []
        self.roll_deg: list[float] = []

    def run(self, step: StepFn, duration_s: float) -> float:
        """Run ticks until ``step`` says done or ``duration_s`` passes; returns the end time."""
        w = self.world
        period = 1.0 / self.params.control_rate_hz
        t0 = w.time_s
        self.control.gait.start(t0)
        k = 0
        while True:
            t = t0 + k * period
            if t - t0 > duration_s:
                return t
            u, done = step(t, head_pose(w))
            if done:
                return t
            joints = self.control.step(t, u, self.sensors.imu(w.time_s))
            w.set_joint_targets(joints.targets_rad.tolist())
            t_next = t0 + (k + 1) * period
            while w.time_s < t_next - 1e-9:
                w.step()
                rpy = w.head_state().rpy_rad
                self.roll_deg.append(math.degrees(float(rpy[0])))
                self.pitch_deg.append(math.degrees(float(rpy[1])))
            k += 1


def head_pose(world: SimWorld) -> Pose2D:
    """The ground-truth stand-in for the SLAM pose: the head centre on the floor, its yaw.

    The head centre rather than the LiDAR origin: the LiDAR sits 0.12 m above it, so the head's
    roll in turns (8-16 degrees, DESIGN §7) would swing the origin sideways by 2-3 cm.
    """
    p = world.head_state().position_m
    return Pose2D(float(p[0]), float(p[1]), world.head_pose_2d().yaw_rad)


def _scene() -> Scene:
    return load_scene("open")


def run_course(
    course: Course,
    *,
    gait: GaitParams | None = None,
    los: LosParams | None = None,
    steering: SteeringParams | None = None,
    head: HeadParams | None = None,
    harness: HarnessParams | None = None,
    scene: Scene | None = None,
) -> CourseResult:
    """Track ``course`` in closed loop and measure the cross-track error of the head."""
    hp = harness if harness is not None else HarnessParams()
    with SimWorld(scene if scene is not None else _scene(), seed=hp.seed) as world:
        loop = ClosedLoop(world, gait=gait, head=head, los=los, steering=steering, harness=hp)
        path = course.in_world(head_pose(world))
        tracker = loop.control.tracker
        tracker.set_path(path)
        rec = TrackingRecorder(converge_m=hp.converge_m)
        xy: list[tuple[float, float]] = []
        last: list[LosOutput] = []
        yaw0 = world.head_pose_2d().yaw_rad
        slam = _PoseSource(hp)

        def step(t: float, pose: Pose2D) -> tuple[float, bool]:
            u, out = tracker.step(t, slam.pose(t, pose))
            last[:] = [out]
            p = world.head_state().position_m
            xy.append((float(p[0]), float(p[1])))
            if out.arrived:
                return 0.0, True
            rec.add(t, 0, (float(p[0]), float(p[1])), path.curve)
            return u, False

        t_end = loop.run(step, course.time_limit_s)
        arrived = bool(last and last[0].arrived)
        errors = np.asarray(rec.errors_m)
        settled = np.flatnonzero(errors <= hp.settle_m)
        settled_max = float(errors[settled[0] :].max()) if settled.size else math.nan
        yaw_rate = math.degrees(
            (world.head_pose_2d().yaw_rad - yaw0) / max(t_end - world.dt_s, 1e-9)
        )
        return CourseResult(
            name=course.name,
            cross_track=rec.summary(),
            arrived=arrived,
            time_s=t_end,
            head_pitch_abs_deg=Summary.of(
                np.abs(np.asarray(loop.pitch_deg[len(loop.pitch_deg) // 5 :]))
            ),
            head_roll_abs_deg=Summary.of(np.abs(np.asarray(loop.roll_deg))),
            settled_max_m=settled_max,
            head_xy=xy,
            yaw_rate_dps=yaw_rate,
            contacts=world.contact_count(),
        )


def run_open_loop(
    steering_rad: float,
    duration_s: float,
    *,
    gait: GaitParams | None = None,
    head: HeadParams | None = None,
    harness: HarnessParams | None = None,
    slew_dps: float | None = None,
) -> CourseResult:
    """Creep with a constant steering value; reports the head pitch and roll and the mean
    yaw rate. ``slew_dps`` ramps u in from 0 at that rate (deg/s) as the steering law's slew
    limit would; None applies it from the start (the gait's step limit only)."""
    hp = harness if harness is not None else HarnessParams()
    with SimWorld(_scene(), seed=hp.seed) as world:
        loop = ClosedLoop(world, gait=gait, head=head, harness=hp)
        start = world.head_pose_2d()
        xy: list[tuple[float, float]] = []
        t0 = world.time_s

        def step(t: float, pose: Pose2D) -> tuple[float, bool]:
            xy.append((pose.x_m, pose.y_m))
            if slew_dps is None:
                return steering_rad, False
            ramp = math.radians(slew_dps) * (t - t0)
            return math.copysign(min(abs(steering_rad), ramp), steering_rad), False

        t_end = loop.run(step, duration_s)
        yaw = _unwrapped_yaw_change(world, start)
        pitch = np.abs(np.asarray(loop.pitch_deg))
        settle = int(len(pitch) * 0.2)  # skip the start-up ramp
        return CourseResult(
            name=f"open-loop u={math.degrees(steering_rad):.1f} deg",
            cross_track=Summary.of(np.zeros(0)),
            arrived=False,
            time_s=t_end,
            head_pitch_abs_deg=Summary.of(pitch[settle:]),
            head_roll_abs_deg=Summary.of(np.abs(np.asarray(loop.roll_deg))),
            head_xy=xy,
            yaw_rate_dps=math.degrees(yaw) / max(t_end, 1e-9),
            contacts=world.contact_count(),
        )


def _unwrapped_yaw_change(world: SimWorld, start: Pose2D) -> float:
    end = world.head_pose_2d()
    return math.atan2(math.sin(end.yaw_rad - start.yaw_rad), math.cos(end.yaw_rad - start.yaw_rad))


def follow_scene(
    lead_m: float = 0.9,
    straight_m: float = 0.5,
    bend_deg: float = 60.0,
    bend_radius_m: float = 1.0,
    speed_mps: float = 0.02,
    start_delay_s: float = 3.0,
) -> Scene:
    """The open arena with a round target ``lead_m`` ahead of the head that moves at
    ``speed_mps`` straight on for ``straight_m``, then along a left bend."""
    base = _scene()
    x0, y0, yaw = base.start.x, base.start.y, base.start.yaw_rad
    curve, _ = _arcs(
        [
            (lead_m, 0.0),
            (straight_m, 0.0),
            (bend_radius_m * math.radians(bend_deg), 1.0 / bend_radius_m),
        ],
        spacing_m=0.05,
    )
    c, s = math.cos(yaw), math.sin(yaw)
    pts = [(x0 + c * x - s * y, y0 + s * x + c * y) for x, y in curve[round(lead_m / 0.05) :]]
    target = TargetSpec(
        radius=0.12, height=0.5, speed_mps=speed_mps, waypoints=pts, start_delay_s=start_delay_s
    )
    return Scene.model_validate(
        {**base.model_dump(), "name": "follow", "target": target.model_dump(), "goals": []}
    )


@dataclass(slots=True)
class FollowResult:
    """A target-following run: distances (m) to the target centre, contacts, loss report."""

    distances_m: list[float]
    times_s: list[float]
    target_contacts: int
    lost_reported_at_s: float | None
    moved_after_loss_m: float
    outputs: list[FollowOutput]


def run_follow(
    scene: Scene,
    duration_s: float,
    *,
    hide_target_after_s: float | None = None,
    gait: GaitParams | None = None,
    target: TargetParams | None = None,
    steering: SteeringParams | None = None,
    head: HeadParams | None = None,
    harness: HarnessParams | None = None,
) -> FollowResult:
    """Follow the scene's moving target with scans cast at the LiDAR pose.

    After ``hide_target_after_s`` the beams that hit the target are blanked (the target has
    vanished for the LiDAR); the run then continues so the stop can be measured.
    """
    hp = harness if harness is not None else HarnessParams()
    tp = target if target is not None else TargetParams()
    with SimWorld(scene, seed=hp.seed) as world:
        loop = ClosedLoop(world, gait=gait, head=head, steering=steering, target=tp, harness=hp)
        caster = open_caster("analytic", world)
        follower = loop.control.follower
        follower.reset(world.time_s)
        beams = np.linspace(-math.pi, math.pi, hp.lidar_beams, endpoint=False)
        scan_period = 1.0 / hp.lidar_rate_hz
        next_scan = [0.0]
        res = FollowResult([], [], 0, None, 0.0, [])
        lost_xy: list[tuple[float, float]] = []
        last_u = [0.0]

        def step(t: float, pose: Pose2D) -> tuple[float, bool]:
            scan = None
            if t >= next_scan[0] - 1e-9:
                next_scan[0] = t + scan_period
                ranges = caster.cast(beams, hp.lidar_max_range_m)
                if hide_target_after_s is not None and t >= hide_target_after_s:
                    ranges = _blank_target(world, beams, ranges)
                scan = LaserScan(stamp_s=t, angles_rad=beams.copy(), ranges_m=ranges)
            out = follower.step(t, scan)
            res.outputs.append(out)
            tgt = world.target_position()
            if tgt is not None:
                res.distances_m.append(math.dist((pose.x_m, pose.y_m), tgt))
                res.times_s.append(t)
            if out.lost:
                # as the navigator does: the wave ramps down, the yaw joints keep the bend
                if res.lost_reported_at_s is None:
                    res.lost_reported_at_s = t
                    loop.control.gait.stop(t)
                lost_xy.append((pose.x_m, pose.y_m))
                return last_u[0], False
            # this harness has no map to check the strip behind on: it holds instead of
            # backing away from a target that came too near
            loop.control.follow_speed(t, out, back_away=False)
            last_u[0] = out.steering_rad
            return out.steering_rad, False

        loop.run(step, duration_s)
        res.target_contacts = world.target_contact_count()
        if len(lost_xy) > 1:
            res.moved_after_loss_m = math.dist(lost_xy[0], lost_xy[-1])
        return res


def _blank_target(world: SimWorld, beams: FloatArray, ranges: FloatArray) -> FloatArray:
    """Ranges with the beams that end on the target set to inf."""
    tgt = world.target_position()
    spec = world.scene.target
    if tgt is None or spec is None:
        return ranges
    origin, rot = world.lidar_pose()
    local = np.column_stack([np.cos(beams), np.sin(beams), np.zeros_like(beams)])
    with np.errstate(invalid="ignore"):
        hits = origin + (np.where(np.isfinite(ranges), ranges, 0.0)[:, None] * local) @ rot.T
    d = np.hypot(hits[:, 0] - tgt[0], hits[:, 1] - tgt[1])
    out = ranges.copy()
    out[np.isfinite(ranges) & (d <= spec.radius + 0.05)] = np.inf
    return out
