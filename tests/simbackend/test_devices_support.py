"""Test doubles shared by the device tests (no tests here): a stepping clock source, fake worlds.

The fakes implement only what each emulator reads (the ``*World`` protocols of
``simbackend.devices``; for the LiDAR, ``simbackend.lidarcast.LidarCaster``), so the device
logic is tested without pybullet; the rig tests use the real world.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import numpy.typing as npt

from simbackend.lidarcast import LidarPose

FloatArray = npt.NDArray[np.float64]
DT_S = 1.0 / 240.0


class Steppable(Protocol):
    def on_step(self, now_s: float) -> None: ...


class Stepper:
    """A SimClockSource stepping devices at 240 Hz; ``step_count`` is shared with fakes."""

    def __init__(self, *devices: Steppable) -> None:
        self.devices = list(devices)
        self.step_count = 0

    def next_event_time(self) -> float:
        return (self.step_count + 1) * DT_S

    def advance_to(self, time_s: float) -> None:
        while self.next_event_time() <= time_s:
            self.step_count += 1
            now = self.step_count * DT_S
            for device in self.devices:
                device.on_step(now)


class FakeLidarCaster:
    """A :class:`simbackend.lidarcast.LidarCaster` whose ranges are a function of the
    counter-clockwise beam angle (in [0, 2π)) and time.

    ``casts_later`` (default) keeps each step's time as its pose and casts when asked, as
    the analytic caster does; otherwise it casts from the pose of now only (Bullet's).
    ``calls`` holds the angles cast from each instant.
    """

    name = "fake"
    uses_range_hints = False

    def __init__(
        self, ranges: Callable[[FloatArray, float], FloatArray], *, casts_later: bool = True
    ) -> None:
        self.ranges = ranges
        self.time_s = 0.0
        self.calls: list[FloatArray] = []
        self.casts_later = casts_later

    def _ranges_at(self, angles_rad: FloatArray, max_range_m: float, time_s: float) -> FloatArray:
        ccw = np.mod(np.asarray(angles_rad, np.float64), 2.0 * math.pi)
        self.calls.append(ccw)
        out = np.asarray(self.ranges(ccw, time_s), np.float64)
        return np.where(out <= max_range_m, out, np.inf)

    def pose(self) -> LidarPose:
        # (the fake keeps its time as the pose's x: the emulator only stores and hands back)
        return LidarPose(
            (self.time_s, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0), None
        )

    def cast(
        self,
        angles_rad: npt.ArrayLike,
        max_range_m: float = 25.0,
        range_hint_m: npt.ArrayLike | None = None,
    ) -> FloatArray:
        """The ranges of now."""
        return self._ranges_at(np.asarray(angles_rad, np.float64), max_range_m, self.time_s)

    def cast_poses(
        self,
        angles_rad: npt.ArrayLike,
        poses: Sequence[LidarPose],
        counts: Sequence[int],
        max_range_m: float = 25.0,
    ) -> FloatArray:
        angles = np.asarray(angles_rad, np.float64)
        assert self.casts_later and sum(counts) == len(angles) == np.size(angles)
        out, lo = [], 0
        for pose, n in zip(poses, counts, strict=True):
            out.append(self._ranges_at(angles[lo : lo + n], max_range_m, pose.origin_m[0]))
            lo += n
        return np.concatenate(out)


@dataclass
class FakeHead:
    rpy_rad: FloatArray = field(default_factory=lambda: np.zeros(3))
    angular_velocity_body_radps: FloatArray = field(default_factory=lambda: np.zeros(3))
    specific_force_body_mps2: FloatArray = field(default_factory=lambda: np.array([0.0, 0.0, 9.81]))


class FakeImuWorld:
    def __init__(self) -> None:
        self.head = FakeHead()

    def head_motion(self) -> tuple[float, ...]:
        h = self.head
        return (
            *np.asarray(h.rpy_rad, np.float64).tolist(),
            *np.asarray(h.angular_velocity_body_radps, np.float64).tolist(),
            *np.asarray(h.specific_force_body_mps2, np.float64).tolist(),
        )


class FakeJointWorld:
    """Joints that follow their targets with a first-order lag each step (``follow``), but
    those held from outside (``pinned``: joint index -> angle, rad)."""

    def __init__(self, joints: int = 16, torque_nm: float = 1.0) -> None:
        self.targets = np.zeros(joints)
        self.angles = np.zeros(joints)
        self.torque_nm = torque_nm
        self.history: list[FloatArray] = []
        self.pinned: dict[int, float] = {}

    def set_joint_targets(self, angles_rad: Sequence[float]) -> None:
        self.targets = np.asarray(angles_rad, np.float64)
        self.history.append(self.targets.copy())

    def joint_angles(self) -> FloatArray:
        return self.angles.copy()

    def joint_torques(self) -> FloatArray:
        return np.full(self.angles.shape, self.torque_nm)

    def follow(self) -> None:
        self.angles = self.angles + 0.5 * (self.targets - self.angles)
        for joint, angle in self.pinned.items():
            self.angles[joint] = angle


async def sim_sleep_until(time_s: float) -> None:
    """Sleep until the loop's clock reads ``time_s``."""
    loop = asyncio.get_running_loop()
    await asyncio.sleep(max(0.0, time_s - loop.time()))
