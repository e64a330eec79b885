"""The analytic LiDAR caster: the scene's exact geometry (:mod:`simbackend.raycast`).

It reads nothing from pybullet: the scene's solids are built into a
:class:`simbackend.raycast.SceneCaster` once, and each pose carries the moving target's
position at its instant, so beams can be cast long after they left (``casts_later``). Many
poses go in one call: each beam's origin and axes are gathered per beam, and the caster's
arithmetic is elementwise, so a beam's range does not depend on the other beams of the call.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from simbackend.lidarcast import (
    FloatArray,
    LidarPose,
    beam_dirs,
    check_counts,
    checked_beams,
    pose_arrays,
)
from simbackend.raycast import SceneCaster
from simbackend.world import SimWorld

__all__ = ["AnalyticCaster"]


class AnalyticCaster:
    """:class:`simbackend.lidarcast.LidarCaster` on the scene's exact geometry."""

    name = "analytic"
    casts_later = True
    uses_range_hints = False

    def __init__(self, world: SimWorld) -> None:
        self._world = world
        self._caster = SceneCaster(world.scene)

    def pose(self) -> LidarPose:
        return self._world.capture_lidar_pose()

    def cast(
        self,
        angles_rad: npt.ArrayLike,
        max_range_m: float = 25.0,
        range_hint_m: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """See :meth:`simbackend.lidarcast.LidarCaster.cast`; the hint is ignored."""
        pose = self.pose()
        angles, _ = checked_beams(angles_rad, max_range_m, range_hint_m)
        if angles.size == 0:
            return np.full(angles.shape, np.inf)
        origin, rot = pose_arrays(pose)
        return self._caster.cast(origin, beam_dirs(angles, rot), max_range_m, pose.target_xy_m)

    def cast_poses(
        self,
        angles_rad: npt.ArrayLike,
        poses: Sequence[LidarPose],
        counts: Sequence[int],
        max_range_m: float = 25.0,
    ) -> FloatArray:
        """See :meth:`simbackend.lidarcast.LidarCaster.cast_poses`."""
        angles, _ = checked_beams(angles_rad, max_range_m)
        check_counts(angles, poses, counts)
        if angles.size == 0:
            return np.full(0, np.inf)
        if len(counts) == 1:
            origin, rot = pose_arrays(poses[0])
            return self._caster.cast(
                origin, beam_dirs(angles, rot), max_range_m, poses[0].target_xy_m
            )
        origins = np.array([pose.origin_m for pose in poses], dtype=np.float64).reshape(-1, 3)
        rotations = np.array([pose.rotation for pose in poses], dtype=np.float64).reshape(-1, 3, 3)
        # Each beam's pose, gathered in the (3, N) layout the caster works in (handed over as
        # transposed views: no copy on its side).
        pose_of = np.repeat(np.arange(len(counts)), counts)
        x_axis = rotations[:, :, 0].T[:, pose_of]
        y_axis = rotations[:, :, 1].T[:, pose_of]
        origin = origins.T[:, pose_of]
        target = None
        if poses[0].target_xy_m is not None:
            target = np.array([pose.target_xy_m for pose in poses])[pose_of]
        dirs = np.cos(angles) * x_axis + np.sin(angles) * y_axis
        return self._caster.cast(origin.T, dirs.T, max_range_m, target)
