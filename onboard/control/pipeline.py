"""The control pipeline: steering -> creeping gait -> roll guard -> head stabiliser -> joints.

One control tick turns the steering value into the 16 joint targets the FPGA gets::

    u = tracker.step(t, pose)        (LOS + PD, paper eq. 3-4, 7-8)   while tracking a path
      | follower.step(t, scan)       (eq. 6 + the speed law)          while following a target
    theta = gait.targets(t, u, imu)  (paper eq. 5; the roll guard inside ramps the wave down
                                      while the head rolls past its trip angle)
    theta[0] = head.neck_target(t, theta[0], imu)   (the neck levels the LiDAR)

The caller picks the steering stage (the navigator by its mode; the simulation harness by the
course it runs) and hands u to :meth:`ControlPipeline.step`, which runs the rest in that order,
once per tick, with one IMU sample for both the roll guard and the head. A held tick (the
robot in e-stop or fault) repeats the last targets and leaves the gait where it is.
:meth:`ControlPipeline.follow_speed` applies the follower's speed command (creep at a fraction
of the wave speed, pause, back away tail first) to the gait.

Pure and synchronous: time (seconds, the service clock) is passed in; targets are radians,
joint 1 (the neck) at index 0; u > 0 turns left (DESIGN §5).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.control.gait import CreepingGait, GaitParams
from onboard.control.head import HeadParams, HeadStabiliser
from onboard.control.los import LosParams
from onboard.control.steering import SteeringParams
from onboard.control.target import FollowOutput, Speed, TargetFollower, TargetParams
from onboard.control.tracker import PathTracker
from onboard.datatypes import FloatArray, ImuSample


@dataclass(frozen=True, slots=True)
class JointTargets:
    """One tick's output: the joint targets (rad, neck first), whether they are the held
    ones, and whether the roll guard tripped in this tick (worth an event)."""

    targets_rad: FloatArray
    held: bool
    roll_tripped: bool


class ControlPipeline:
    """The steering stages, the gait with its roll guard and the head stabiliser, run in one
    order; the stages are public so the caller can command them (start, stop, set a path)."""

    def __init__(
        self,
        *,
        gait: GaitParams | None = None,
        head: HeadParams | None = None,
        los: LosParams | None = None,
        steering: SteeringParams | None = None,
        target: TargetParams | None = None,
    ) -> None:
        self.tracker = PathTracker(los, steering)
        self.follower = TargetFollower(target if target is not None else TargetParams(), steering)
        self.gait = CreepingGait(gait if gait is not None else GaitParams())
        self.head = HeadStabiliser(head)
        self._last: FloatArray | None = None

    @property
    def last_targets(self) -> FloatArray | None:
        """A copy of the last targets (rad), None before the first tick."""
        return None if self._last is None else self._last.copy()

    def hold_posture(self, t_s: float, angles_rad: FloatArray) -> None:
        """The joints are at ``angles_rad`` (rad, neck first; checked by the caller): held
        ticks repeat them, and the held wave goes on from them (step-limited) once running
        (``CreepingGait.rebase``: the phase and amplitude are kept, the body not straightened)."""
        angles = np.asarray(angles_rad, dtype=np.float64)
        self._last = angles.copy()
        self.gait.rebase(angles)

    def follow_speed(self, t_s: float, out: FollowOutput, *, back_away: bool) -> None:
        """Apply the follower's speed command at ``t_s``: creep at ``out.speed_scale`` of the
        wave speed, head first, or tail first when it asks to back away and ``back_away``
        (the strip behind is clear) allows it; otherwise pause (the wave ramps down)."""
        back = back_away and out.speed is Speed.BACK
        if out.hold or (out.speed is Speed.BACK and not back):
            self.gait.pause(t_s)
            return
        if back != self.gait.reverse:
            self.gait.set_reverse(back, t_s)
        self.gait.set_speed_scale(out.speed_scale, t_s)
        self.gait.unpause(t_s)

    def step(
        self, t_s: float, steering_rad: float, imu: ImuSample | None, *, hold: bool = False
    ) -> JointTargets:
        """The joint targets at ``t_s`` for steering ``u = steering_rad``.

        ``imu`` is the latest head IMU sample (None: no roll guard update and the gait's own
        neck value). With ``hold`` the last targets are repeated unchanged (the gait does not
        advance); before any tick there is nothing to hold and the gait runs.
        """
        if hold and self._last is not None:
            return JointTargets(self._last.copy(), held=True, roll_tripped=False)
        guard = self.gait.roll_guard
        trips = guard.trip_count
        # the roll guard ramps the wave down while the head rolls too far (the LiDAR would
        # lose the plane and the body is close to rolling over)
        targets = self.gait.targets(t_s, steering_rad, imu)
        if imu is not None:
            targets[0] = self.head.neck_target(t_s, float(targets[0]), imu)
        self._last = targets.copy()
        return JointTargets(targets, held=False, roll_tripped=guard.trip_count != trips)
