"""SLAM accuracy in pybullet: the creeping snake's own LiDAR and IMU, through their emulators.

:class:`simbackend.tracking.ClosedLoop` drives the snake along a course on ground truth (the
pipeline of :mod:`onboard.control.pipeline`). After every physics step (240 Hz) the RPLIDAR and
WIT IMU emulators (:mod:`simbackend.devices`) measure, the beams of each step cast from the head's
pose at that step, so the gait's head motion distorts a revolution as on the robot. Their bytes
are read from the ptys with pyserial and decoded as the service decodes them: ``protocol.rplidar``
revolutions become scans with :func:`onboard.drivers.lidar.revolution_to_scan` (per-beam times
from the measured revolution period) and ``protocol.imu`` frames become :class:`ImuSample` s
stamped when read (the driver's rule). Every scan goes to :class:`onboard.slam.HectorSlam` as it
completes; its pose (the LiDAR origin on the floor, at the scan's stamp) is compared with the
truth at that instant (:meth:`SimWorld.head_pose_2d`, recorded every step, interpolated).

The SLAM starts at the true pose, so its map frame is the world frame and the absolute
trajectory error (ATE) needs no alignment: it is the distance between estimated and true LiDAR
positions, RMSE and maximum over all scans. Units: metres, radians, seconds (simulated).
"""

from __future__ import annotations

import math
import os
import select
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import serial
from pydantic import BaseModel, ConfigDict, Field

from onboard.control.gait import GaitParams
from onboard.datatypes import FloatArray, ImuSample, Pose2D, wrap_angle
from onboard.drivers.health import RateMeter
from onboard.drivers.lidar import LidarParams, revolution_end_s, revolution_to_scan
from onboard.slam import HectorSlam, SlamParams
from protocol import imu as wit
from protocol import rplidar
from simbackend.devices.imu import ImuEmulator, ImuEmuParams
from simbackend.devices.lidar import LidarEmulator, LidarEmuParams
from simbackend.lidarcast import open_caster
from simbackend.scenes import Scene, load_scene
from simbackend.tracking import ClosedLoop, Course, HarnessParams, _arcs, head_pose
from simbackend.world import SimWorld

__all__ = ["SlamEvalParams", "SlamEvalResult", "open_arena", "run_slam_eval", "spiral_course"]


class SlamEvalParams(BaseModel):
    """One evaluation run: the scene, the devices, the SLAM and the gait."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    scene: Scene | str = "open"
    seed: int = Field(0, ge=0)
    slam: SlamParams = SlamParams()
    lidar: LidarEmuParams = LidarEmuParams()
    # read at 115200 baud without the onboard driver: a unit already configured
    imu: ImuEmuParams = ImuEmuParams.configured()
    gait: GaitParams = GaitParams()
    harness: HarnessParams = HarnessParams()


@dataclass(slots=True)
class SlamEvalResult:
    """Per scan: stamp (s), estimated and true pose (x_m, y_m, yaw_rad; world frame), whether
    the match was accepted, and the SLAM's CPU time (ms, ``time.thread_time``)."""

    stamps_s: FloatArray
    estimate: FloatArray
    truth: FloatArray
    match_ok: np.ndarray
    map_updates: int
    slam_cpu_ms: FloatArray
    arrived: bool
    reasons: list[str] = field(default_factory=list)

    @property
    def errors_m(self) -> FloatArray:
        """Distance between estimated and true LiDAR positions per scan, m."""
        d: FloatArray = np.hypot(*(self.estimate[:, :2] - self.truth[:, :2]).T)
        return d

    @property
    def ate_rmse_m(self) -> float:
        e = self.errors_m
        return math.sqrt(float(np.mean(e**2))) if e.size else math.nan

    @property
    def ate_max_m(self) -> float:
        e = self.errors_m
        return float(e.max()) if e.size else math.nan

    @property
    def yaw_error_max_rad(self) -> float:
        if not self.stamps_s.size:
            return math.nan
        d = np.array([wrap_angle(float(v)) for v in self.estimate[:, 2] - self.truth[:, 2]])
        return float(np.abs(d).max())

    @property
    def path_length_m(self) -> float:
        """Length of the true LiDAR path over the scans, m."""
        steps = np.diff(self.truth[:, :2], axis=0)
        return float(np.hypot(steps[:, 0], steps[:, 1]).sum()) if steps.size else 0.0


def spiral_course(
    length_m: float,
    *,
    first_side_m: float = 6.0,
    shrink_m: float = 1.0,
    radius_m: float = 1.0,
    speed_mps: float = 0.015,
) -> Course:
    """An inward square spiral of left turns in the start frame, cut at ``length_m``.

    Straights of ``first_side_m``, ``first_side_m``, then ``shrink_m`` shorter every second
    side, joined by 90° arcs of ``radius_m``; the path never comes back near itself, so the
    tracker cannot arrive early. The time limit assumes ``speed_mps``.
    """
    if not (math.isfinite(length_m) and length_m > 0.0):
        raise ValueError(f"length_m must be positive, got {length_m!r}")
    quarter = radius_m * math.pi / 2.0
    pieces: list[tuple[float, float]] = []
    left, side = length_m, 0
    while left > 1e-9:
        straight = first_side_m - shrink_m * (side // 2)
        if straight <= 0.0:
            raise ValueError("the spiral closes before length_m is covered")
        for length, curvature in ((straight, 0.0), (quarter, 1.0 / radius_m)):
            take = min(length, left)
            if take > 1e-9:
                pieces.append((take, curvature))
            left -= take
        side += 1
    curve, kap = _arcs(pieces)
    return Course("slam-spiral", curve, kap, length_m / speed_mps + 60.0)


def open_arena(size_m: float, start_xy_m: tuple[float, float]) -> Scene:
    """The shipped open arena resized to ``size_m`` × ``size_m``, the head starting at
    ``start_xy_m`` facing +x (one goal at the centre: the run follows its course, not goals)."""
    base = load_scene("open")
    data = base.model_dump()
    data["arena"]["size_m"] = (size_m, size_m)
    data["start"].update({"x": start_xy_m[0], "y": start_xy_m[1], "yaw_deg": 0.0})
    data["goals"] = [{"x": size_m / 2.0, "y": size_m / 2.0}]
    data["name"] = f"open-{size_m:g}m"
    return Scene.model_validate(data)


class _SteppedWorld(SimWorld):
    """A SimWorld that calls ``after_step(now_s)`` after every physics step."""

    def __init__(self, scene: Scene, *, seed: int) -> None:
        super().__init__(scene, seed=seed)
        self.after_step: list[Callable[[float], None]] = []

    def step(self) -> None:
        super().step()
        for hook in self.after_step:
            hook(self.time_s)


def _read_ready(port: serial.Serial) -> bytes:
    """Everything the port holds now. ``poll`` first: a tty's poll flushes the line
    discipline's queue, so bytes written in this step are seen in this step (DESIGN §4)."""
    poller = select.poll()
    poller.register(port.fileno(), select.POLLIN)
    data = b""
    while poller.poll(0):
        chunk = os.read(port.fileno(), 65536)
        if not chunk:
            break
        data += chunk
    return data


class _Host:
    """The robot side of the two serial links, decoding as the drivers do, feeding the SLAM."""

    def __init__(
        self,
        world: SimWorld,
        lidar: LidarEmulator,
        imu: ImuEmulator,
        slam: HectorSlam,
        lidar_params: LidarParams,
    ) -> None:
        self._world = world
        self._lidar, self._imu, self.slam = lidar, imu, slam
        self._lidar_params = lidar_params
        self._lidar_port = serial.Serial(lidar.port, 256000, timeout=0)
        self._imu_port = serial.Serial(imu.port, 115200, timeout=0)
        self._lidar_decoder = rplidar.ResponseDecoder()
        self._imu_decoder = wit.FrameDecoder()
        self._rate = RateMeter()
        self._gyro: tuple[float, float, float] = (0.0, 0.0, 0.0)
        self._accel: tuple[float, float, float] = (0.0, 0.0, 9.80665)
        self._truth_t: list[float] = []
        self._truth: list[tuple[float, float, float]] = []
        self.stamps: list[float] = []
        self.estimates: list[tuple[float, float, float]] = []
        self.ok: list[bool] = []
        self.reasons: list[str] = []
        self.cpu_ms: list[float] = []
        self.map_updates = 0
        self._record_truth()
        # the A3's typical mode (Sensitivity: ultra capsules, 63 µs a sample)
        self._lidar_port.write(rplidar.encode_express_scan(3))

    def close(self) -> None:
        self._lidar_port.close()
        self._imu_port.close()

    def _record_truth(self) -> None:
        p = self._world.head_pose_2d()
        self._truth_t.append(self._world.time_s)
        self._truth.append((p.x_m, p.y_m, p.yaw_rad))

    def __call__(self, now_s: float) -> None:
        self._record_truth()
        self._lidar.on_step(now_s)
        self._imu.on_step(now_s)
        for frame in self._imu_decoder.feed(_read_ready(self._imu_port)):
            self._imu_frame(frame, now_s)
        for event in self._lidar_decoder.feed(_read_ready(self._lidar_port)):
            if isinstance(event, rplidar.Revolution) and event.angles_rad.size:
                self._revolution(event, now_s)

    def _imu_frame(self, frame: wit.ImuFrame, now_s: float) -> None:
        if isinstance(frame, wit.AngularRate):
            self._gyro = (frame.wx_radps, frame.wy_radps, frame.wz_radps)
        elif isinstance(frame, wit.Acceleration):
            self._accel = (frame.ax_mps2, frame.ay_mps2, frame.az_mps2)
        elif isinstance(frame, wit.Angles):
            self.slam.add_imu(
                ImuSample(
                    stamp_s=now_s,
                    roll_rad=frame.roll_rad,
                    pitch_rad=frame.pitch_rad,
                    yaw_rad=frame.yaw_rad,
                    rate_radps=self._gyro,
                    accel_mps2=self._accel,
                )
            )

    def _revolution(self, rev: rplidar.Revolution, now_s: float) -> None:
        nominal_s = 1.0 / self._lidar_params.nominal_rate_hz
        self._rate.tick(now_s)
        period_s = self._rate.interval_s
        if not (0.25 * nominal_s <= period_s <= 4.0 * nominal_s):
            period_s = nominal_s
        end_s = revolution_end_s(rev, now_s, self._lidar.mode, 256000)
        scan = revolution_to_scan(rev, end_s, period_s, self._lidar_params)
        c0 = time.thread_time()
        update = self.slam.process_scan(scan)
        self.cpu_ms.append((time.thread_time() - c0) * 1e3)
        self.map_updates += int(update.map_updated)
        self.stamps.append(update.stamp_s)
        self.estimates.append((update.pose.x_m, update.pose.y_m, update.pose.yaw_rad))
        self.ok.append(update.match_ok)
        if update.reason:
            self.reasons.append(f"{update.stamp_s:.2f} s: {update.reason}")

    def truth_at(self, stamps_s: FloatArray) -> FloatArray:
        """True (x, y, yaw) at the given times, linear between steps (yaw unwrapped)."""
        t = np.asarray(self._truth_t)
        tr = np.asarray(self._truth).reshape(-1, 3)
        yaw = np.unwrap(tr[:, 2])
        out = np.stack([np.interp(stamps_s, t, tr[:, 0]), np.interp(stamps_s, t, tr[:, 1])], axis=1)
        yaw_at = np.interp(stamps_s, t, yaw)
        return np.column_stack([out, np.angle(np.exp(1j * yaw_at))])


def run_slam_eval(course: Course, params: SlamEvalParams | None = None) -> SlamEvalResult:
    """Creep along ``course`` (start frame) in ``params.scene`` and run the SLAM on the way."""
    p = params if params is not None else SlamEvalParams()
    lidar_rng, imu_rng = (np.random.default_rng(s) for s in np.random.SeedSequence(p.seed).spawn(2))
    scene = p.scene if isinstance(p.scene, Scene) else load_scene(p.scene)
    world = _SteppedWorld(scene, seed=p.seed)
    with tempfile.TemporaryDirectory(prefix="snake-slam-eval-") as link_dir, world:
        lidar = LidarEmulator(
            open_caster("analytic", world), p.lidar, rng=lidar_rng, link_dir=link_dir
        )
        imu = ImuEmulator(world, p.imu, rng=imu_rng, link_dir=link_dir)
        start = world.head_pose_2d()
        slam = HectorSlam(p.slam, Pose2D(start.x_m, start.y_m, start.yaw_rad))
        lidar_params = LidarParams(port=lidar.port, range_min_m=p.lidar.blind_zone_m)
        host = _Host(world, lidar, imu, slam, lidar_params)
        try:
            world.after_step.append(host)
            loop = ClosedLoop(world, gait=p.gait, harness=p.harness)
            path = course.in_world(head_pose(world))
            tracker = loop.control.tracker
            tracker.set_path(path)
            arrived = [False]

            def step(t: float, pose: Pose2D) -> tuple[float, bool]:
                u, out = tracker.step(t, pose)
                arrived[0] = out.arrived
                return (0.0, True) if out.arrived else (u, False)

            loop.run(step, course.time_limit_s)
        finally:
            host.close()
            lidar.close()
            imu.close()
    stamps = np.asarray(host.stamps, dtype=np.float64)
    return SlamEvalResult(
        stamps_s=stamps,
        estimate=np.asarray(host.estimates, dtype=np.float64).reshape(-1, 3),
        truth=host.truth_at(stamps).reshape(-1, 3),
        match_ok=np.asarray(host.ok, dtype=bool),
        map_updates=host.map_updates,
        slam_cpu_ms=np.asarray(host.cpu_ms, dtype=np.float64),
        arrived=arrived[0],
        reasons=host.reasons,
    )
