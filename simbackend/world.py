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
from typing import Literal, NamedTuple, get_args

import numpy as np
import numpy.typing as npt
import pybullet as pb

from onboard.datatypes import Pose2D
from simbackend.body import ROBOT_COLLISION_GROUP, BodyParams, SnakeBody
from simbackend.raycast import LidarPose, LidarShot, SceneCaster
from simbackend.scenes import BoxObstacle, Scene, SceneError, layout_problems

FloatArray = npt.NDArray[np.float64]
LidarCaster = Literal["analytic", "bullet"]

GRAVITY_MPS2 = 9.81
_RAY_MASK = ~ROBOT_COLLISION_GROUP  # rays see every collision group but the robot's
_RAY_BATCH_MAX = 16384  # pybullet's MAX_RAY_INTERSECTION_BATCH_SIZE
_HINT_MARGIN_M = 0.3  # a hinted beam's first cast reaches this far past its hint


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


def _beam_dirs(angles: FloatArray, rot: FloatArray) -> FloatArray:
    """Unit beam directions (N, 3), world: rot @ (cos a, sin a, 0), the LiDAR's x and y axes."""
    dirs = np.multiply.outer(np.cos(angles), rot[:, 0])
    dirs += np.multiply.outer(np.sin(angles), rot[:, 1])
    return dirs


class SimWorld:
    """A scene in pybullet with the snake in it; see the module docstring for frames.

    ``lidar_caster`` chooses how :meth:`cast_lidar` finds ranges: ``"analytic"`` intersects
    the rays with the scene's exact geometry (:class:`simbackend.raycast.SceneCaster`: the
    floor, the boxes, the cylinders, the target where it is now), several times cheaper, the
    default; ``"bullet"`` asks pybullet's
    ``rayTestBatch`` on the collision shapes (GJK ray casts, hit points within 1 mm of the
    surface). The two agree on which beams hit but for beams within ~2 mm of an edge, and on
    ranges within Bullet's tolerance (tests/simbackend/test_raycast.py).
    """

    def __init__(
        self,
        scene: Scene,
        *,
        body: BodyParams | None = None,
        seed: int = 0,
        lidar_caster: LidarCaster = "analytic",
    ) -> None:
        if lidar_caster not in get_args(LidarCaster):
            raise ValueError(f"lidar_caster must be 'analytic' or 'bullet', got {lidar_caster!r}")
        params = body if body is not None else scene.body
        if body is not None:
            problems = layout_problems(scene.model_copy(update={"body": params}))
            if problems:
                raise SceneError(f"{scene.name}: " + f"\n{scene.name}: ".join(problems))
        self.scene = scene
        self.body_params = params
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.lidar_caster: LidarCaster = lidar_caster
        self._caster = SceneCaster(scene) if lidar_caster == "analytic" else None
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
        # The LiDAR's centre (3,) and rotation (3, 3) as arrays, made from it when asked.
        self._origin_cache: tuple[int, FloatArray, FloatArray] | None = None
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
        origin, rot = self._lidar_origin()
        return origin.copy(), rot.copy()

    def _lidar_origin(self) -> tuple[FloatArray, FloatArray]:
        """The LiDAR optical centre and rotation after the last step, shared until the next
        one (callers copy before handing them out)."""
        cache = self._origin_cache
        if cache is None or cache[0] != self._steps:
            r = self._pose()[3]
            cache = (
                self._steps,
                np.array(self._lidar_centre(), dtype=np.float64),
                np.array(r, dtype=np.float64).reshape(3, 3),
            )
            self._origin_cache = cache
        return cache[1], cache[2]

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

    def cast_lidar(
        self,
        angles_rad: npt.ArrayLike,
        max_range_m: float = 25.0,
        range_hint_m: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """True ranges (m) from the current LiDAR pose for beams at ``angles_rad``.

        Angles are counter-clockwise in the LiDAR's own x-y plane (a tilted head tilts the
        beams, which may then hit the floor); ``inf`` where nothing lies within
        ``max_range_m``. Rays never hit the robot's own body (collision-group mask).
        ``range_hint_m`` (one per beam, m; ``inf`` or nan for no guess) is the caller's guess
        of each range, e.g. the last revolution's at that angle: with Bullet's caster it
        changes only the cost, never which beams hit (see :meth:`_cast`); the analytic one
        ignores it. Raises ``ValueError`` for non-finite angles, a non-positive range or a
        hint of the wrong length. The same as :meth:`capture_lidar` then :meth:`resolve_lidar`.
        """
        shot = self.capture_lidar(angles_rad, max_range_m, range_hint_m)
        self.resolve_lidar([shot])
        assert shot.ranges is not None
        return shot.ranges

    @property
    def uses_range_hints(self) -> bool:
        """Whether ``range_hint_m`` can save cost (Bullet's caster) or is ignored (analytic)."""
        return self._caster is None

    def capture_lidar(
        self,
        angles_rad: npt.ArrayLike,
        max_range_m: float = 25.0,
        range_hint_m: npt.ArrayLike | None = None,
    ) -> LidarShot:
        """The beams at ``angles_rad`` from the LiDAR pose of now, as :meth:`cast_lidar`
        casts them (same arguments and errors), to be cast now or later.

        With Bullet's caster they are cast at once (its world moves on: the target); with
        the analytic one the pose and the target's position are kept and
        :meth:`resolve_lidar` casts many shots in one go: the same ranges, bit for bit, at a
        fraction of the cost of one call per physics step.
        """
        self._check_open()
        angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
        if not (math.isfinite(max_range_m) and max_range_m > 0.0):
            raise ValueError("max_range_m must be a positive finite number")
        # A finite sum means every angle is finite (inf and nan survive a sum), one reduction
        # instead of two on the every-step path; an overflowing sum gets the full check.
        if not math.isfinite(float(np.add.reduce(angles))) and not np.isfinite(angles).all():
            raise ValueError("angles_rad must be finite")
        hint = None
        if range_hint_m is not None:
            hint = np.asarray(range_hint_m, dtype=np.float64).reshape(-1)
            if hint.shape != angles.shape:
                raise ValueError(f"range_hint_m has {hint.size} values for {angles.size} beams")
        origin, rot = self._lidar_origin()  # arrays of this step: replaced, never changed
        shot = LidarShot(angles, origin, rot, max_range_m, self._target_xy)
        if angles.size == 0:
            shot.ranges = np.full(angles.shape, np.inf)
        elif self._caster is None:
            shot.ranges = self._cast(shot, hint)
        return shot

    def resolve_lidar(self, shots: Sequence[LidarShot]) -> None:
        """Cast every shot of ``shots`` not cast yet (sets its ``ranges``), all in one go."""
        todo = [shot for shot in shots if shot.ranges is None]
        if not todo:
            return
        counts = [shot.angles_rad.size for shot in todo]
        angles = np.concatenate([shot.angles_rad for shot in todo])
        reach: float | FloatArray = todo[0].max_range_m
        if any(shot.max_range_m != reach for shot in todo):
            reach = np.repeat([shot.max_range_m for shot in todo], counts)
        origins = np.stack([shot.origin_m for shot in todo])
        rotations = np.stack([shot.rotation for shot in todo])
        targets = [shot.target_xy_m for shot in todo]
        ranges = self._cast_from(angles, origins, rotations, targets, counts, reach)
        lo = 0
        for shot, n in zip(todo, counts, strict=True):
            shot.ranges = ranges[lo : lo + n]
            lo += n

    @property
    def casts_later(self) -> bool:
        """Whether beams can be cast after their instant (the analytic caster: keep the pose
        with :meth:`capture_lidar_pose`, cast with :meth:`cast_lidar_poses`) or only from the
        pose of now (Bullet's, whose world moves on: :meth:`capture_lidar`)."""
        return self._caster is not None

    def capture_lidar_pose(self) -> LidarPose:
        """The LiDAR's pose after the last step and where the target is, for
        :meth:`cast_lidar_poses` (cheap: the pose is queried once per step anyway)."""
        self._check_open()
        return LidarPose(self._lidar_centre(), self._pose()[3], self._target_xy)

    def cast_lidar_poses(
        self,
        angles_rad: npt.ArrayLike,
        poses: Sequence[LidarPose],
        counts: Sequence[int],
        max_range_m: float = 25.0,
    ) -> FloatArray:
        """True ranges (m, ``inf`` for no hit within ``max_range_m``) of beams that left at
        several instants, in one go: the first ``counts[0]`` angles (counter-clockwise, as
        :meth:`cast_lidar`) from ``poses[0]``, the next ``counts[1]`` from ``poses[1]``, and
        so on. Each beam gets the range :meth:`cast_lidar` gave it at its instant, bit for
        bit. Only with the analytic caster (``casts_later``): Bullet's raises RuntimeError.
        ValueError for non-finite angles, a non-positive range, or counts that do not match
        the poses and the angles.
        """
        self._check_open()
        if self._caster is None:
            raise RuntimeError("Bullet's caster casts from the pose of now only: capture_lidar")
        angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
        if not (math.isfinite(max_range_m) and max_range_m > 0.0):
            raise ValueError("max_range_m must be a positive finite number")
        if not np.isfinite(angles).all():
            raise ValueError("angles_rad must be finite")
        if len(counts) != len(poses) or sum(counts) != angles.size or min(counts, default=0) < 0:
            raise ValueError(
                f"counts {list(counts)} do not split {angles.size} beams over {len(poses)} poses"
            )
        if angles.size == 0:
            return np.full(0, np.inf)
        origins = np.array([pose.origin_m for pose in poses], dtype=np.float64).reshape(-1, 3)
        rotations = np.array([pose.rotation for pose in poses], dtype=np.float64).reshape(-1, 3, 3)
        targets = [pose.target_xy_m for pose in poses]
        return self._cast_from(angles, origins, rotations, targets, counts, max_range_m)

    def _cast_from(
        self,
        angles: FloatArray,
        origins: FloatArray,
        rotations: FloatArray,
        targets: Sequence[tuple[float, float] | None],
        counts: Sequence[int],
        reach: float | FloatArray,
    ) -> FloatArray:
        """The analytic caster's ranges of ``counts[i]`` beams from the LiDAR at
        ``origins[i]`` (S, 3), turned by ``rotations[i]`` (S, 3, 3), the target at
        ``targets[i]``."""
        assert self._caster is not None  # only the analytic caster casts past poses
        if len(counts) == 1:
            return self._caster.cast(
                origins[0], _beam_dirs(angles, rotations[0]), reach, targets[0]
            )
        # Each beam's pose, gathered in the (3, N) layout the caster works in (handed over as
        # transposed views: no copy on its side).
        pose_of = np.repeat(np.arange(len(counts)), counts)
        x_axis = rotations[:, :, 0].T[:, pose_of]
        y_axis = rotations[:, :, 1].T[:, pose_of]
        origin = origins.T[:, pose_of]
        target = None
        if targets[0] is not None:
            target = np.array(targets)[pose_of]
        dirs = np.cos(angles) * x_axis + np.sin(angles) * y_axis
        return self._caster.cast(origin.T, dirs.T, reach, target)

    def _cast(self, shot: LidarShot, hint: FloatArray | None) -> FloatArray:
        """Bullet's ranges for ``shot`` (cast now: its pose is the current one).

        Bullet's closest-hit ray test does not stop at the first hit: every obstacle whose
        bounding box the segment crosses, up to its end, costs a narrow-phase test (masked or
        not; measured: a 25 m diagonal ray in the cluttered scene costs ~7x a ray that meets
        nothing but a wall). With a hint, each beam is cast first up to its hint plus
        :data:`_HINT_MARGIN_M`, and only the beams that meet nothing there are cast again
        from that point to ``max_range_m``. The closest hit on [0, L] is the closest on
        [0, l] if there is one, else the closest on [l, L], so the beams hit what one
        full-length cast hits, at the same range up to Bullet's own tolerance (its GJK ray
        cast: < 1 mm on boxes, up to 4 mm on cylinders, measured; tests/simbackend/test_world.py).
        """
        angles, origin, max_range_m = shot.angles_rad, shot.origin_m, shot.max_range_m
        dirs = _beam_dirs(angles, shot.rotation)
        if hint is None:
            first = np.full(angles.shape, max_range_m)
        else:
            first = np.minimum(np.where(hint >= 0.0, hint, np.inf) + _HINT_MARGIN_M, max_range_m)
        start = origin.tolist()
        ranges: FloatArray = first * self._ray_fractions(
            [start] * angles.size, dirs * first[:, None] + origin
        )
        again = np.flatnonzero(np.isinf(ranges) & (first < max_range_m))
        if again.size:
            near = first[again]
            starts = dirs[again] * near[:, None] + origin
            ends = dirs[again] * max_range_m + origin
            ranges[again] = near + (max_range_m - near) * self._ray_fractions(starts.tolist(), ends)
        return ranges

    def _ray_fractions(self, starts: list[list[float]], ends: FloatArray) -> FloatArray:
        """Hit fraction along each segment (``inf`` for no hit), robot excluded."""
        inf = math.inf
        out: list[float] = []
        for lo in range(0, len(ends), _RAY_BATCH_MAX):
            hits = pb.rayTestBatch(
                starts[lo : lo + _RAY_BATCH_MAX],
                ends[lo : lo + _RAY_BATCH_MAX].tolist(),
                numThreads=1,
                collisionFilterMask=_RAY_MASK,
                physicsClientId=self._client,
            )
            out += [hit[2] if hit[0] >= 0 else inf for hit in hits]
        return np.array(out, dtype=np.float64)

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
