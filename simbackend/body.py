"""The 16-joint snake body built in pybullet (DESIGN §7).

Layout, head first (the head is the multibody's base)::

    head (0.12 m, LiDAR + IMU) -J1- module 1 -J2- module 2 - ... -J16- module 16 = tail battery

Joint n sits between body n-1 (the head for n = 1) and module n; odd joints pitch (axis = the
module's y axis, pointing left), even joints yaw (axis = the module's z axis, pointing up), so
joint 1, the neck, pitches (DESIGN §5). The tail battery is fixed to module 16. Every link frame
sits on the link's front face (its joint), its box and centre of mass half a length behind; the
head's frame is its centre. Frames: x forward along the body (towards the head), y left, z up.

Sign conventions, measured (``tests/simbackend/test_body.py`` pins them): a positive angle on a
yaw joint rotates the module behind it counter-clockwise about +z, so the rear of the body swings
to the right of the part in front; a positive angle on a pitch joint lifts the module behind it.
Under the creeping gait (DESIGN eq. 5) a **positive yaw offset u on the yaw joints turns the snake
clockwise** (its heading decreases): at A = 30°, ω_t = 2 rad/s, ω_n = π/4, u = +10° the heading
changes by about -1.6 °/s, u = -10° gives +1.6 °/s (mirror-symmetric), as DESIGN §5 says. The
steering mapping (u > 0 turns left) therefore belongs to the gait, which must command -u here.

Pybullet traps handled here (DESIGN §7): the head's inertial frame equals its link frame, so
``getBasePositionAndOrientation`` returns the head centre; the robot's links are in collision
group 4 (group 2 is the static filter and would let the snake fall through the floor), which is
also what the LiDAR rays exclude to never hit the robot.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pybullet as pb
from pydantic import BaseModel, ConfigDict, Field

FloatArray = npt.NDArray[np.float64]

JOINT_COUNT = 16
ROBOT_COLLISION_GROUP = 4
"""Collision filter group of every robot link; rays cast with mask ``~ROBOT_COLLISION_GROUP``."""


class BodyParams(BaseModel):
    """Geometry, mass, friction and joint drive of the snake (defaults from DESIGN §7).

    Lengths in metres along the body axis, masses in kg, angles in radians, torques in N·m.
    ``friction`` is the body's lateral friction coefficient; pybullet multiplies it with the
    floor's (the scene's ``arena.friction``). ``time_step_s`` and ``solver_iterations`` set the
    physics engine (the world steps at ``1 / time_step_s`` Hz). ``solver_iterations`` is 20, not
    DESIGN's 50: measured against 50 (A = 30°, ω_t = 2 rad/s, ω_n = π/4), creeping speeds stay
    within 3 % over the DESIGN §7 table, the yaw rate per degree of u within 8 %, head roll in
    turns, stabilised head pitch and joint torques alike, for about 30 % less engine time per
    step (bench/sim.py; docs/results/2026-12-24-scenes.md). ``lidar_height_m`` is the LiDAR
    optical centre's height above the head's centre, ``lidar_forward_m`` its offset forward.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    module_count: int = Field(default=JOINT_COUNT, ge=JOINT_COUNT, le=JOINT_COUNT)
    module_length_m: float = Field(default=0.09, gt=0.0, le=0.5)
    module_width_m: float = Field(default=0.065, gt=0.0, le=0.5)
    module_height_m: float = Field(default=0.065, gt=0.0, le=0.5)
    module_mass_kg: float = Field(default=0.35, gt=0.0)
    head_length_m: float = Field(default=0.12, gt=0.0, le=0.5)
    head_mass_kg: float = Field(default=0.5, gt=0.0)
    tail_length_m: float = Field(default=0.12, gt=0.0, le=0.5)
    tail_mass_kg: float = Field(default=0.6, gt=0.0)
    friction: float = Field(default=0.9, ge=0.0, le=5.0)
    lidar_height_m: float = Field(default=0.12, ge=0.0, le=0.5)
    lidar_forward_m: float = Field(default=0.0, ge=-0.2, le=0.2)
    position_gain: float = Field(default=0.3, gt=0.0, le=1.0)
    velocity_gain: float = Field(default=1.0, ge=0.0, le=10.0)
    max_torque_nm: float = Field(default=20.0, gt=0.0)
    joint_limit_rad: float = Field(default=math.pi / 2.0, gt=0.0, le=math.pi)
    time_step_s: float = Field(default=1.0 / 240.0, gt=0.0, le=0.05)
    solver_iterations: int = Field(default=20, ge=1, le=1000)

    @property
    def length_m(self) -> float:
        """Total length from the head's nose to the tail's end, metres."""
        return self.head_length_m + self.module_count * self.module_length_m + self.tail_length_m

    @property
    def mass_kg(self) -> float:
        """Total mass, kg."""
        return self.head_mass_kg + self.module_count * self.module_mass_kg + self.tail_mass_kg

    @property
    def nose_to_lidar_m(self) -> float:
        """Distance from the head's nose back to the LiDAR's foot point, metres."""
        return self.head_length_m / 2.0 - self.lidar_forward_m


def is_yaw_joint(index: int) -> bool:
    """Whether the joint at 0-based ``index`` yaws (joint n = index + 1; even n yaw)."""
    return index % 2 == 1


class SnakeBody:
    """The snake as one pybullet multibody in the client ``client_id``.

    ``start_xy_m`` is where the head's centre is placed on the floor (world frame, metres) and
    ``start_yaw_rad`` the head's heading (counter-clockwise from world x); the body extends
    straight behind the head. Joint indices 0..15 are joints 1..16.
    """

    def __init__(
        self,
        client_id: int,
        params: BodyParams,
        start_xy_m: tuple[float, float],
        start_yaw_rad: float,
    ) -> None:
        self.params = params
        self._client = client_id
        self.body_id = self._build(start_xy_m, start_yaw_rad)
        self._joints = list(range(JOINT_COUNT))
        self._targets = [0.0] * JOINT_COUNT
        self._forces = [params.max_torque_nm] * JOINT_COUNT
        self._position_gains = [params.position_gain] * JOINT_COUNT
        self._velocity_gains = [params.velocity_gain] * JOINT_COUNT
        self._apply_targets()

    def _build(self, start_xy_m: tuple[float, float], start_yaw_rad: float) -> int:
        p = self.params
        c = self._client
        half_w, half_h = p.module_width_m / 2.0, p.module_height_m / 2.0
        head_shape = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=[p.head_length_m / 2.0, half_w, half_h], physicsClientId=c
        )
        module_shape = pb.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[p.module_length_m / 2.0, half_w, half_h],
            collisionFramePosition=[-p.module_length_m / 2.0, 0.0, 0.0],
            physicsClientId=c,
        )
        tail_shape = pb.createCollisionShape(
            pb.GEOM_BOX,
            halfExtents=[p.tail_length_m / 2.0, half_w, half_h],
            collisionFramePosition=[-p.tail_length_m / 2.0, 0.0, 0.0],
            physicsClientId=c,
        )
        n = p.module_count
        masses = [p.module_mass_kg] * n + [p.tail_mass_kg]
        shapes = [module_shape] * n + [tail_shape]
        positions = [[-p.head_length_m / 2.0, 0.0, 0.0]] + [[-p.module_length_m, 0.0, 0.0]] * n
        inertial = [[-p.module_length_m / 2.0, 0.0, 0.0]] * n + [[-p.tail_length_m / 2.0, 0, 0]]
        joint_types = [pb.JOINT_REVOLUTE] * n + [pb.JOINT_FIXED]
        axes = [[0.0, 0.0, 1.0] if is_yaw_joint(i) else [0.0, 1.0, 0.0] for i in range(n)]
        axes.append([0.0, 0.0, 1.0])
        identity = [0.0, 0.0, 0.0, 1.0]
        body = pb.createMultiBody(
            baseMass=p.head_mass_kg,
            baseCollisionShapeIndex=head_shape,
            basePosition=[start_xy_m[0], start_xy_m[1], half_h + 1e-3],
            baseOrientation=pb.getQuaternionFromEuler([0.0, 0.0, start_yaw_rad]),
            linkMasses=masses,
            linkCollisionShapeIndices=shapes,
            linkVisualShapeIndices=[-1] * (n + 1),
            linkPositions=positions,
            linkOrientations=[identity] * (n + 1),
            linkInertialFramePositions=inertial,
            linkInertialFrameOrientations=[identity] * (n + 1),
            linkParentIndices=list(range(n + 1)),
            linkJointTypes=joint_types,
            linkJointAxis=axes,
            physicsClientId=c,
        )
        for link in range(-1, n + 1):
            pb.changeDynamics(
                body,
                link,
                lateralFriction=p.friction,
                rollingFriction=0.0,
                spinningFriction=0.0,
                linearDamping=0.0,
                angularDamping=0.0,
                physicsClientId=c,
            )
            # The body has no self-collision; masking its own group out also spares the
            # broadphase the always-overlapping pairs of neighbouring links.
            pb.setCollisionFilterGroupMask(
                body, link, ROBOT_COLLISION_GROUP, ~ROBOT_COLLISION_GROUP, physicsClientId=c
            )
        for j in range(n):
            pb.changeDynamics(body, j, jointDamping=0.0, physicsClientId=c)
        return int(body)

    def set_joint_targets(self, angles_rad: Sequence[float]) -> None:
        """Set the 16 position targets (rad, joint 1 = neck first), clamped to the joint limit.

        Raises ``ValueError`` for a wrong count or a non-finite angle (the previous targets stay).
        """
        # Called every physics step with the FPGA emulator's 16 Python floats: those already
        # within the limit (nearly always) are checked in one plain-Python pass and taken as
        # they are (within [lo, hi] means finite; clamping would change nothing), several
        # times cheaper than numpy's per-call overhead. Anything else is checked and clamped.
        hi = self.params.joint_limit_rad
        lo = -hi
        if (
            isinstance(angles_rad, list | tuple)
            and len(angles_rad) == JOINT_COUNT
            and all(type(a) is float and lo <= a <= hi for a in angles_rad)
        ):
            targets = list(angles_rad)
        else:
            array = np.asarray(angles_rad, dtype=np.float64)
            if array.shape != (JOINT_COUNT,):
                raise ValueError(f"expected {JOINT_COUNT} joint targets, got {array.size}")
            values: list[float] = array.tolist()
            if not all(map(math.isfinite, values)):
                raise ValueError("joint targets must be finite")
            targets = [hi if a > hi else lo if a < lo else a for a in values]
        if targets != self._targets:  # the motors keep their settings: same targets, no call
            self._targets = targets
            self._apply_targets()

    @property
    def joint_targets(self) -> tuple[float, ...]:
        """The current position targets, rad (after clamping)."""
        return tuple(self._targets)

    def _apply_targets(self) -> None:
        pb.setJointMotorControlArray(
            self.body_id,
            self._joints,
            pb.POSITION_CONTROL,
            targetPositions=self._targets,
            forces=self._forces,
            positionGains=self._position_gains,
            velocityGains=self._velocity_gains,
            physicsClientId=self._client,
        )

    def joint_angles(self) -> FloatArray:
        """The 16 actual joint angles, rad, joint 1 first."""
        return self.joint_states()[0]

    def joint_torques(self) -> FloatArray:
        """The 16 motor torques applied in the last step, N·m."""
        return self.joint_states()[1]

    def joint_states(self) -> tuple[FloatArray, FloatArray]:
        """The 16 joint angles (rad) and motor torques of the last step (N·m), from one query."""
        states = pb.getJointStates(self.body_id, self._joints, physicsClientId=self._client)
        angles, _, _, torques = zip(*states, strict=True)
        return np.array(angles, dtype=np.float64), np.array(torques, dtype=np.float64)

    def link_positions(self) -> FloatArray:
        """Centres of mass of the head, the 16 modules and the tail, (18, 3) world, metres."""
        head = pb.getBasePositionAndOrientation(self.body_id, physicsClientId=self._client)[0]
        links = pb.getLinkStates(
            self.body_id, list(range(JOINT_COUNT + 1)), physicsClientId=self._client
        )
        return np.array([head, *(s[0] for s in links)], dtype=np.float64)
