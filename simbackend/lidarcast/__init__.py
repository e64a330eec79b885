"""The simulated LiDAR's ray casts: one interface, two backends chosen by name.

A :class:`LidarCaster` answers what a LiDAR on the snake's head sees: the true range of each
beam, from the LiDAR's pose (:class:`simbackend.world.LidarPose`, which the world hands out)
and the scene. The world keeps the scene, the physics and the ground truth; a caster only
reads them. Beams are counter-clockwise angles in the LiDAR's own x-y plane (a tilted head
tilts them, and they may then hit the floor); a range is in metres, ``inf`` where nothing
lies within ``max_range_m``; rays never hit the robot's own body.

The backends, chosen by name with :func:`open_caster` (``SimRig(..., lidar_caster=NAME)``):

``"analytic"`` (:mod:`simbackend.lidarcast.analytic`, the default)
    intersects the rays with the scene's exact geometry (:mod:`simbackend.raycast`: the
    floor, the boxes, the cylinders, the target where it was when the beam left), several
    times cheaper than Bullet. It casts later: the emulated LiDAR keeps each physics step's
    pose (:meth:`LidarCaster.pose`) and casts a whole chunk's beams from their poses in one
    call (:meth:`LidarCaster.cast_poses`), bit for bit the ranges of one call per step.
``"bullet"`` (:mod:`simbackend.lidarcast.bullet`)
    asks pybullet's ``rayTestBatch`` on the collision shapes (GJK ray casts that stop within
    1 mm of a surface). Bullet's world moves on (the target), so it casts from the pose of
    now only; a range hint per beam lowers its cost (never which beams hit).

The two agree on which beams hit but for beams within ~2 mm of an edge, and on ranges
within Bullet's tolerance: < 1 mm on boxes, up to ~1 cm on a cylinder's flank at grazing
incidence (tests/simbackend/test_raycast.py, tests/simbackend/test_lidarcast.py).

Errors: an unknown backend name is a ``ValueError`` naming the known ones; non-finite angles,
a non-positive range, a hint of the wrong length or counts that do not split the beams over
the poses are ``ValueError``; casting past poses with Bullet's backend is a ``RuntimeError``;
a closed world raises ``RuntimeError``.
"""

from __future__ import annotations

import importlib
import math
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Literal, Protocol, get_args

import numpy as np
import numpy.typing as npt

from simbackend.world import LidarPose

if TYPE_CHECKING:
    from simbackend.world import SimWorld

__all__ = ["CASTER_NAMES", "CasterName", "LidarCaster", "LidarPose", "open_caster"]

FloatArray = npt.NDArray[np.float64]

#: The backends' names, the first the default.
CasterName = Literal["analytic", "bullet"]
CASTER_NAMES: tuple[str, ...] = get_args(CasterName)

# name -> module:class, imported when asked for (the name picks the backend, nothing else)
_BACKENDS = {
    "analytic": "simbackend.lidarcast.analytic:AnalyticCaster",
    "bullet": "simbackend.lidarcast.bullet:BulletCaster",
}


class LidarCaster(Protocol):
    """True LiDAR ranges in a :class:`simbackend.world.SimWorld` (see the module docstring).

    ``casts_later``: beams can be cast after their instant from a kept pose
    (:meth:`cast_poses`); otherwise only from the pose of now (:meth:`cast`).
    ``uses_range_hints``: :meth:`cast`'s ``range_hint_m`` can save cost (it is ignored
    otherwise; it never changes which beams hit).
    """

    @property
    def name(self) -> str: ...

    @property
    def casts_later(self) -> bool: ...

    @property
    def uses_range_hints(self) -> bool: ...

    def pose(self) -> LidarPose:
        """The LiDAR's pose after the last physics step, and where the target is (the
        world's :meth:`~simbackend.world.SimWorld.capture_lidar_pose`)."""
        ...

    def cast(
        self,
        angles_rad: npt.ArrayLike,
        max_range_m: float = 25.0,
        range_hint_m: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """True ranges (m) of beams at ``angles_rad`` from the LiDAR's pose of now.
        ``range_hint_m`` (one per beam, m; ``inf`` or nan for no guess) is the caller's
        guess of each range, e.g. the last revolution's at that angle."""
        ...

    def cast_poses(
        self,
        angles_rad: npt.ArrayLike,
        poses: Sequence[LidarPose],
        counts: Sequence[int],
        max_range_m: float = 25.0,
    ) -> FloatArray:
        """True ranges (m) of beams that left at several instants, in one go: the first
        ``counts[0]`` angles from ``poses[0]``, the next ``counts[1]`` from ``poses[1]``, and
        so on; each beam gets the range :meth:`cast` gave it at its instant, bit for bit.
        Only where ``casts_later``; otherwise ``RuntimeError``."""
        ...


def open_caster(name: str, world: SimWorld) -> LidarCaster:
    """The backend called ``name`` (:data:`CASTER_NAMES`) casting in ``world``.

    ``ValueError`` (one line) for an unknown name."""
    target = _BACKENDS.get(name)
    if target is None:
        known = ", ".join(repr(n) for n in CASTER_NAMES)
        raise ValueError(f"unknown LiDAR caster {name!r}: choose one of {known}")
    module_name, class_name = target.split(":")
    backend: Callable[[SimWorld], LidarCaster] = getattr(
        importlib.import_module(module_name), class_name
    )
    return backend(world)


def checked_beams(
    angles_rad: npt.ArrayLike, max_range_m: float, range_hint_m: npt.ArrayLike | None = None
) -> tuple[FloatArray, FloatArray | None]:
    """The beams' angles (N,) and hints (N,) or None, as float arrays; ``ValueError`` for
    non-finite angles, a non-positive range or a hint of the wrong length."""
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
    return angles, hint


def check_counts(angles: FloatArray, poses: Sequence[LidarPose], counts: Sequence[int]) -> None:
    """``ValueError`` unless ``counts`` split the ``angles`` over the ``poses``."""
    if len(counts) != len(poses) or sum(counts) != angles.size or min(counts, default=0) < 0:
        raise ValueError(
            f"counts {list(counts)} do not split {angles.size} beams over {len(poses)} poses"
        )


def beam_dirs(angles: FloatArray, rot: FloatArray) -> FloatArray:
    """Unit beam directions (N, 3), world: rot @ (cos a, sin a, 0), the LiDAR's x and y axes."""
    dirs = np.multiply.outer(np.cos(angles), rot[:, 0])
    dirs += np.multiply.outer(np.sin(angles), rot[:, 1])
    return dirs


def pose_arrays(pose: LidarPose) -> tuple[FloatArray, FloatArray]:
    """A pose's optical centre (3,) and LiDAR-to-world rotation (3, 3) as arrays."""
    origin = np.array(pose.origin_m, dtype=np.float64)
    return origin, np.array(pose.rotation, dtype=np.float64).reshape(3, 3)
