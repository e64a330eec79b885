"""The simulated world: a scene built in pybullet with the snake, and its ground truth.

One :class:`SimWorld` owns one pybullet client in DIRECT mode (no GUI, no global pybullet
state), so several worlds in a process do not interfere. The physics steps at 240 Hz
(``BodyParams.time_step_s``) and is deterministic: two worlds built from the same scene, body
and seed and driven by the same joint targets produce identical trajectories. Nothing in the
physics is random; ``seed`` feeds :attr:`SimWorld.rng`, the generator that simulated devices
draw their noise from.

Frames: world x/y/z in metres (z up, the floor at z = 0); the head frame x forward along the
head, y left, z up; the LiDAR frame is the head frame moved ``lidar_height_m`` up (and
``lidar_forward_m`` forward). Angles in radians; roll, pitch, yaw are ZYX Euler angles of the
head in the world frame (a positive pitch is nose-down, the right-hand rotation about y-left).

Sources: DESIGN §7 (the pybullet facts), the body in :mod:`simbackend.body`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import NamedTuple

import numpy as np
import numpy.typing as npt
import pybullet as pb

from onboard.datatypes import Pose2D
from simbackend.body import BodyParams, SnakeBody
from simbackend.scenes import BoxObstacle, Scene, SceneError, layout_problems

FloatArray = npt.NDArray[np.float64]

GRAVITY_MPS2 = 9.81


@dataclass(frozen=True, slots=True)
class HeadState:
    """Ground truth of the head link at one instant.

    ``position_m`` (3,) head centre, world; ``rpy_rad`` (3,) roll, pitch, yaw (ZYX);
    ``quaternion_xyzw`` (4,) head-to-world rotation; ``linear_velocity_mps`` (3,) world;
    ``angular_velocity_body_radps`` (3,) in the head frame (what a gyro reads);
    ``specific_force_body_mps2`` (3,) in the head frame, a - g from finite differences of the
    head velocity over the last physics step (what an accelerometer reads; about (0, 0, +9.81)
    at rest).
    """

    position_m: FloatArray
    rpy_rad: FloatArray
    quaternion_xyzw: FloatArray
    linear_velocity_mps: FloatArray
    angular_velocity_body_radps: FloatArray
    specific_force_body_mps2: FloatArray


# (step count, head position (x, y, z), quaternion (x, y, z, w) and rotation (nine floats,
# row-major) as pybullet gives them), world frame
_PoseCache = tuple[int, tuple[float, ...], tuple[float, ...], tuple[float, ...]]


class HeadMotion(NamedTuple):
    """What an IMU on the head measures, as plain floats (:meth:`SimWorld.head_motion`):
    roll, pitch, yaw (rad, ZYX), the body rates (rad/s, head frame) and the specific force
    (m/s², head frame), the same numbers as :class:`HeadState`'s."""

    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    wx_radps: float
    wy_radps: float
    wz_radps: float
    fx_mps2: float
    fy_mps2: float
    fz_mps2: float


class LidarPose(NamedTuple):
    """Where the LiDAR was at one instant (:meth:`SimWorld.capture_lidar_pose`), as plain
    floats: ``origin_m`` its optical centre (x, y, z), ``rotation`` the nine entries of its
    rotation row-major (LiDAR to world), ``target_xy_m`` the moving target's centre then
    (None without one), all world frame. (A named tuple: the emulated LiDAR keeps one per
    physics step; the casters of :mod:`simbackend.lidarcast` cast from it.)"""

    origin_m: tuple[float, ...]
    rotation: tuple[float, ...]
    target_xy_m: tuple[float, float] | None


class SimWorld:
    """A scene in pybullet with the snake in it; see the module docstring for frames.

    The world hands out the LiDAR's pose (:meth:`capture_lidar_pose`, :meth:`lidar_pose`);
    what the LiDAR sees from it is a caster's (:mod:`simbackend.lidarcast`).
    """

    def __init__(
        self,
        scene: Scene,
        *,
        body: BodyParams | None = None,
        seed: int = 0,
    ) -> None:
        params = body if body is not None else scene.body
        if body is not None:
            problems = layout_problems(scene.model_copy(update={"body": params}))
            if problems:
                raise SceneError(f"{scene.name}: " + f"\n{scene.name}: ".join(problems))
        self.scene = scene
        self.body_params = params
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.dt_s = params.time_step_s
        self._steps = 0
        self._closed = False
        c = pb.connect(pb.DIRECT)
        if c < 0:
            raise RuntimeError("pybullet could not start a DIRECT physics client")
        self._client = int(c)
        pb.setGravity(0.0, 0.0, -GRAVITY_MPS2, physicsClientId=c)
        pb.setTimeStep(self.dt_s, physicsClientId=c)
        pb.setPhysicsEngineParameter(
            numSolverIterations=params.solver_iterations,
            deterministicOverlappingPairs=1,
            physicsClientId=c,
        )
        self._target_xy: tuple[float, float] | None = None  # where the target is now, m
        self._target_route = scene.target.route() if scene.target is not None else None
        self._floor_id = self._build_floor()
        self._obstacle_ids = frozenset(self._build_walls() + self._build_obstacles())
        self._target_id = self._build_target()
        self._body = SnakeBody(
            c, params, (scene.start.x, scene.start.y), math.radians(scene.start.yaw_deg)
        )
        self.robot_id = self._body.body_id
        lin, ang = pb.getBaseVelocity(self.robot_id, physicsClientId=c)
        self._vel: tuple[float, float, float] = tuple(lin)
        self._vel_prev = self._vel
        self._ang_vel: tuple[float, float, float] = tuple(ang)
        self._lidar_offset = (params.lidar_forward_m, 0.0, params.lidar_height_m)
        # The head's pose after the last step, kept until the next one (see _PoseCache).
        self._pose_cache: _PoseCache | None = None
        self._motion_cache: tuple[int, HeadMotion] | None = None
        self._joint_cache: tuple[int, FloatArray, FloatArray] | None = None
        # Contacts need the full query only when a box around the body meets other bodies.
        self._reach_m = params.length_m + 0.5
        # The other bodies' broadphase boxes, kept here: they never change but for the
        # target's, which only moves (its box relative to its centre). Testing them in numpy
        # saves a pybullet command (~10 µs) every step.
        self._static_ids = tuple(sorted(self._obstacle_ids))
        statics = [pb.getAABB(uid, -1, physicsClientId=c) for uid in self._static_ids]
        self._static_lo = np.array([lo for lo, _ in statics], dtype=np.float64).reshape(-1, 3)
        self._static_hi = np.array([hi for _, hi in statics], dtype=np.float64).reshape(-1, 3)
        self._target_box: tuple[FloatArray, FloatArray] | None = None
        if self._target_id is not None and self._target_xy is not None:
            lo, hi = pb.getAABB(self._target_id, -1, physicsClientId=c)
            centre = np.array([*self._target_xy, 0.0])
            self._target_box = (np.array(lo) - centre, np.array(hi) - centre)
        # The last test of the robot's box against the other bodies' boxes: (head x, y, z,
        # target x, y, gap m, the bodies found near), or None. Until the head and the target
        # together have moved less than the gap (the smallest over the bodies found apart),
        # no other body can come near and the test need not run.
        self._near_at: tuple[float, float, float, float, float, float, tuple[int, ...]] | None = (
            None
        )
        self._pairs: set[tuple[int, int, int]] = set()
        self._contact_events = 0
        self._target_contact_events = 0

    # -- construction -------------------------------------------------------------------

    def _static_box(
        self, center: Sequence[float], half: Sequence[float], yaw_rad: float, friction: float
    ) -> int:
        c = self._client
        shape = pb.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half), physicsClientId=c)
        body = pb.createMultiBody(
            0.0,
            shape,
            basePosition=list(center),
            baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, yaw_rad]),
            physicsClientId=c,
        )
        pb.changeDynamics(body, -1, lateralFriction=friction, physicsClientId=c)
        return int(body)

    def _build_floor(self) -> int:
        c = self._client
        shape = pb.createCollisionShape(pb.GEOM_PLANE, physicsClientId=c)
        floor = pb.createMultiBody(0.0, shape, physicsClientId=c)
        pb.changeDynamics(floor, -1, lateralFriction=self.scene.arena.friction, physicsClientId=c)
        return int(floor)

    def _build_walls(self) -> list[int]:
        f = self.scene.arena.obstacle_friction
        return [
            self._static_box((cx, cy, h / 2.0), (hx, hy, h / 2.0), 0.0, f)
            for cx, cy, hx, hy, h in self.scene.arena.wall_boxes()
        ]

    def _build_obstacles(self) -> list[int]:
        c = self._client
        f = self.scene.arena.obstacle_friction
        ids: list[int] = []
        for obs in self.scene.obstacles:
            if isinstance(obs, BoxObstacle):
                sx, sy, sz = obs.size
                center = (obs.center[0], obs.center[1], sz / 2.0)
                half = (sx / 2.0, sy / 2.0, sz / 2.0)
                ids.append(self._static_box(center, half, math.radians(obs.yaw_deg), f))
                continue
            shape = pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=obs.radius, height=obs.height, physicsClientId=c
            )
            body = pb.createMultiBody(
                0.0,
                shape,
                basePosition=[obs.center[0], obs.center[1], obs.height / 2.0],
                physicsClientId=c,
            )
            pb.changeDynamics(body, -1, lateralFriction=f, physicsClientId=c)
            ids.append(int(body))
        return ids

    def _build_target(self) -> int | None:
        spec = self.scene.target
        if spec is None:
            return None
        c = self._client
        shape = pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=spec.radius, height=spec.height, physicsClientId=c
        )
        x, y = spec.position_at(0.0)
        self._target_xy = (x, y)
        body = pb.createMultiBody(
            0.0, shape, basePosition=[x, y, spec.height / 2.0], physicsClientId=c
        )
        pb.changeDynamics(
            body, -1, lateralFriction=self.scene.arena.obstacle_friction, physicsClientId=c
        )
        return int(body)

    # -- stepping -----------------------------------------------------------------------

    @property
    def time_s(self) -> float:
        """Simulated seconds since the world was built."""
        return self._steps * self.dt_s

    @property
    def step_count(self) -> int:
        """Physics steps taken so far."""
        return self._steps

    @property
    def client_id(self) -> int:
        """The pybullet physics client id of this world."""
        return self._client

    def _check_open(self) -> None:
        if self._closed:
            raise RuntimeError("SimWorld is closed")

    def step(self) -> None:
        """Advance the physics by one step of ``dt_s`` (the target moves first)."""
        self._check_open()
        c = self._client
        route = self._target_route
        if route is not None and self._target_id is not None:
            x, y = route.position_at((self._steps + 1) * self.dt_s)
            pb.resetBasePositionAndOrientation(
                self._target_id,
                [x, y, route.spec.height / 2.0],
                [0.0, 0.0, 0.0, 1.0],
                physicsClientId=c,
            )
            self._target_xy = (x, y)
        pb.stepSimulation(physicsClientId=c)
        self._steps += 1
        lin, ang = pb.getBaseVelocity(self.robot_id, physicsClientId=c)
        self._vel_prev = self._vel
        self._vel = lin
        self._ang_vel = ang
        self._count_contacts()

    def _near_bodies(self) -> tuple[int, ...]:
        """The bodies but the robot and the floor whose bounding boxes (Bullet's, kept from the
        build; the target's moved with it) overlap a box that holds the whole robot: only they
        can touch it. Empty when none does. The answer may hold a body that has since moved
        apart (it is then asked for contacts in vain), never miss one that came near."""
        x, y, z = self._pose()[1]
        tx, ty = self._target_xy if self._target_xy is not None else (0.0, 0.0)
        last = self._near_at
        if last is not None:
            moved = max(abs(x - last[0]), abs(y - last[1]), abs(z - last[2]))
            moved += max(abs(tx - last[3]), abs(ty - last[4]))
            if moved < last[5]:
                return last[6]
        r = self._reach_m
        lo, hi, ids = self._static_lo, self._static_hi, self._static_ids
        if self._target_box is not None and self._target_id is not None:
            shift = np.array([tx, ty, 0.0])
            lo = np.vstack([lo, self._target_box[0] + shift])
            hi = np.vstack([hi, self._target_box[1] + shift])
            ids = (*ids, self._target_id)
        near: tuple[int, ...] = ()
        gap = math.inf
        if ids:
            # Per box and axis, how far apart the two boxes are (<= 0 where they overlap);
            # boxes are apart if they are on some axis, and the nearest decides the gap.
            centre = np.array([x, y, z])
            apart = np.maximum(lo - (centre + r), (centre - r) - hi).max(axis=1)
            overlap = apart <= 0.0
            near = tuple(ids[i] for i in np.flatnonzero(overlap).tolist())
            if len(near) < len(ids):
                gap = float(apart[~overlap].min())
        self._near_at = (x, y, z, tx, ty, gap, near)
        return near

    def _count_contacts(self) -> None:
        near = self._near_bodies()
        if not near:
            self._pairs = set()  # a body out of reach touches nothing
            return
        # One query per body within reach: the robot's contacts with the floor (most of
        # them, ~70 with the body lying flat) are never turned into Python tuples.
        pairs = set()
        for body in near:
            for pt in pb.getContactPoints(
                bodyA=self.robot_id, bodyB=body, physicsClientId=self._client
            ):
                pairs.add((int(pt[3]), int(pt[2]), int(pt[4])))
        for _, other, _ in pairs - self._pairs:
            if other == self._target_id:
                self._target_contact_events += 1
            elif other in self._obstacle_ids:
                self._contact_events += 1
        self._pairs = pairs

    # -- joints -------------------------------------------------------------------------

    def set_joint_targets(self, angles_rad: Sequence[float]) -> None:
        """Set the 16 joint position targets, rad, joint 1 = the neck (pitch), then yaw, ...

        Clamped to ``BodyParams.joint_limit_rad``; a wrong count or a non-finite value raises
        ``ValueError`` and leaves the previous targets in force.
        """
        self._check_open()
        self._body.set_joint_targets(angles_rad)

    def joint_targets(self) -> tuple[float, ...]:
        """The 16 position targets in force, rad (after clamping)."""
        return self._body.joint_targets

    def _joint_states(self) -> tuple[FloatArray, FloatArray]:
        self._check_open()
        cache = self._joint_cache
        if cache is None or cache[0] != self._steps:
            cache = (self._steps, *self._body.joint_states())
            self._joint_cache = cache
        return cache[1], cache[2]

    def joint_angles(self) -> FloatArray:
        """The 16 actual joint angles, rad, joint 1 first."""
        return self._joint_states()[0].copy()

    def joint_torques(self) -> FloatArray:
        """The 16 joint motor torques of the last step, N·m."""
        return self._joint_states()[1].copy()

    def link_positions(self) -> FloatArray:
        """Centres of mass of head, 16 modules and tail, (18, 3) world, metres."""
        self._check_open()
        return self._body.link_positions()

    # -- ground truth -------------------------------------------------------------------

    def _pose(self) -> _PoseCache:
        """The head's pose after the last step, queried once per step (one pybullet command),
        as plain floats: what every step needs (the contact test, the IMU, the LiDAR's
        pose) costs no numpy call."""
        cache = self._pose_cache
        if cache is not None and cache[0] == self._steps:
            return cache
        pos, quat = pb.getBasePositionAndOrientation(self.robot_id, physicsClientId=self._client)
        cache = (self._steps, pos, quat, pb.getMatrixFromQuaternion(quat))
        self._pose_cache = cache
        return cache

    def head_motion(self) -> HeadMotion:
        """The head's attitude, body rates and specific force after the last step (the
        fields of :meth:`head_state` an IMU reads), as floats: cheap enough for every step."""
        self._check_open()
        cached = self._motion_cache
        if cached is not None and cached[0] == self._steps:
            return cached[1]
        r = self._pose()[3]
        dt = self.dt_s
        v, v0 = self._vel, self._vel_prev
        # a - g in the world (finite differences over the last step), then R^T (world to head).
        sx = (v[0] - v0[0]) / dt
        sy = (v[1] - v0[1]) / dt
        sz = (v[2] - v0[2]) / dt + GRAVITY_MPS2
        wx, wy, wz = self._ang_vel
        motion = HeadMotion(
            math.atan2(r[7], r[8]),
            math.asin(max(-1.0, min(1.0, -r[6]))),
            math.atan2(r[3], r[0]),
            r[0] * wx + r[3] * wy + r[6] * wz,
            r[1] * wx + r[4] * wy + r[7] * wz,
            r[2] * wx + r[5] * wy + r[8] * wz,
            r[0] * sx + r[3] * sy + r[6] * sz,
            r[1] * sx + r[4] * sy + r[7] * sz,
            r[2] * sx + r[5] * sy + r[8] * sz,
        )
        self._motion_cache = (self._steps, motion)
        return motion

    def head_state(self) -> HeadState:
        """Ground truth of the head link (see :class:`HeadState` for frames and units)."""
        self._check_open()
        _, pos, quat, *_ = self._pose()
        m = self.head_motion()
        return HeadState(
            position_m=np.array(pos, dtype=np.float64),
            rpy_rad=np.array(m[0:3], dtype=np.float64),
            quaternion_xyzw=np.array(quat, dtype=np.float64),
            linear_velocity_mps=np.array(self._vel, dtype=np.float64),
            angular_velocity_body_radps=np.array(m[3:6], dtype=np.float64),
            specific_force_body_mps2=np.array(m[6:9], dtype=np.float64),
        )

    def lidar_pose(self) -> tuple[FloatArray, FloatArray]:
        """The LiDAR optical centre (3,) world, metres, and its 3x3 LiDAR-to-world rotation."""
        self._check_open()
        centre = np.array(self._lidar_centre(), dtype=np.float64)
        return centre, np.array(self._pose()[3], dtype=np.float64).reshape(3, 3)

    def capture_lidar_pose(self) -> LidarPose:
        """The LiDAR's pose after the last step and where the target is, as floats, for a
        caster of :mod:`simbackend.lidarcast` (cheap: the pose is queried once per step)."""
        self._check_open()
        return LidarPose(self._lidar_centre(), self._pose()[3], self._target_xy)

    def _lidar_centre(self) -> tuple[float, float, float]:
        """The LiDAR optical centre after the last step, world, m, as floats (three numbers:
        numpy's per-call overhead would cost more than the arithmetic)."""
        _, pos, _, r = self._pose()
        ox, oy, oz = self._lidar_offset
        return (
            pos[0] + (r[0] * ox + r[1] * oy + r[2] * oz),
            pos[1] + (r[3] * ox + r[4] * oy + r[5] * oz),
            pos[2] + (r[6] * ox + r[7] * oy + r[8] * oz),
        )

    def head_pose_2d(self) -> Pose2D:
        """The LiDAR origin projected on the floor and the head's heading (rad, CCW from x)."""
        self._check_open()
        x, y, _ = self._lidar_centre()
        r = self._pose()[3]
        return Pose2D(x, y, math.atan2(r[3], r[0]))

    def contact_count(self) -> int:
        """Cumulative robot-obstacle contact events (new link-obstacle pairs), walls included."""
        return self._contact_events

    def target_contact_count(self) -> int:
        """Cumulative robot-target contact events (new link-target pairs)."""
        return self._target_contact_events

    def target_position(self) -> tuple[float, float] | None:
        """The moving target's centre (m, world) now, or ``None`` if the scene has none."""
        return self._target_xy

    # -- lifetime -----------------------------------------------------------------------

    def close(self) -> None:
        """Disconnect the pybullet client; further calls raise ``RuntimeError``. Idempotent."""
        if not self._closed:
            self._closed = True
            pb.disconnect(physicsClientId=self._client)

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()
