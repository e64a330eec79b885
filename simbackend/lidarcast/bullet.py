"""Bullet's LiDAR caster: pybullet's ``rayTestBatch`` on the world's collision shapes.

Rays carry a collision mask that leaves out the robot's group, so they never hit the body.
Bullet's world moves on (the target), so beams are cast from the pose of now only.

Bullet's closest-hit ray test does not stop at the first hit: every obstacle whose bounding
box the segment crosses, up to its end, costs a narrow-phase test (masked or not; measured:
a 25 m diagonal ray in the cluttered scene costs ~7x a ray that meets nothing but a wall).
With a hint, each beam is cast first up to its hint plus :data:`HINT_MARGIN_M`, and only the
beams that meet nothing there are cast again from that point to ``max_range_m``. The closest
hit on [0, L] is the closest on [0, l] if there is one, else the closest on [l, L], so the
beams hit what one full-length cast hits, at the same range up to Bullet's own tolerance
(its GJK ray cast: < 1 mm on boxes, up to 4 mm on cylinders, measured;
tests/simbackend/test_lidarcast.py).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import numpy.typing as npt
import pybullet as pb

from simbackend.body import ROBOT_COLLISION_GROUP
from simbackend.lidarcast import FloatArray, LidarPose, beam_dirs, checked_beams, pose_arrays
from simbackend.world import SimWorld

__all__ = ["HINT_MARGIN_M", "BulletCaster"]

_RAY_MASK = ~ROBOT_COLLISION_GROUP  # rays see every collision group but the robot's
_RAY_BATCH_MAX = 16384  # pybullet's MAX_RAY_INTERSECTION_BATCH_SIZE
HINT_MARGIN_M = 0.3  # a hinted beam's first cast reaches this far past its hint


class BulletCaster:
    """:class:`simbackend.lidarcast.LidarCaster` on pybullet's ``rayTestBatch``."""

    name = "bullet"
    casts_later = False
    uses_range_hints = True

    def __init__(self, world: SimWorld) -> None:
        self._world = world

    def pose(self) -> LidarPose:
        return self._world.capture_lidar_pose()

    def cast(
        self,
        angles_rad: npt.ArrayLike,
        max_range_m: float = 25.0,
        range_hint_m: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """See :meth:`simbackend.lidarcast.LidarCaster.cast` and the module docstring."""
        pose = self.pose()
        angles, hint = checked_beams(angles_rad, max_range_m, range_hint_m)
        if angles.size == 0:
            return np.full(angles.shape, np.inf)
        origin, rot = pose_arrays(pose)
        dirs = beam_dirs(angles, rot)
        if hint is None:
            first = np.full(angles.shape, max_range_m)
        else:
            first = np.minimum(np.where(hint >= 0.0, hint, np.inf) + HINT_MARGIN_M, max_range_m)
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

    def cast_poses(
        self,
        angles_rad: npt.ArrayLike,
        poses: Sequence[LidarPose],
        counts: Sequence[int],
        max_range_m: float = 25.0,
    ) -> FloatArray:
        """Refused: Bullet's world has moved on since a kept pose (``RuntimeError``)."""
        raise RuntimeError("Bullet's caster casts from the pose of now only: use cast")

    def _ray_fractions(self, starts: list[list[float]], ends: FloatArray) -> FloatArray:
        """Hit fraction along each segment (``inf`` for no hit), robot excluded."""
        inf = math.inf
        out: list[float] = []
        client = self._world.client_id
        for lo in range(0, len(ends), _RAY_BATCH_MAX):
            hits = pb.rayTestBatch(
                starts[lo : lo + _RAY_BATCH_MAX],
                ends[lo : lo + _RAY_BATCH_MAX].tolist(),
                numThreads=1,
                collisionFilterMask=_RAY_MASK,
                physicsClientId=client,
            )
            out += [hit[2] if hit[0] >= 0 else inf for hit in hits]
        return np.array(out, dtype=np.float64)
