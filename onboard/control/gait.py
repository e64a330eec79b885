"""The creeping gait: 16 joint targets from a travelling pitch wave and the steering value.

Paper eq. 5 (Bao, Sun & Xie, Robotica 42, 2024)::

    theta_n = A sin(w_t t + w_n n)   for odd n   (pitch joints; n = 1 is the neck)
    theta_n = u_k                    for even n  (yaw joints)

Joints are numbered n = 1..16 from the head; the returned array holds joint n at index n - 1.
With ``w_n > 0`` and joint 1 at the head the wave travels tail-wards and the robot creeps head
first (DESIGN §7).

Run-time behaviour beyond the paper:

* the wave phase ``w_t t`` is integrated (``phase += w_t dt``), so changing ``w_t`` never makes a
  joint target jump; the amplitude and the spatial frequency ``w_n`` slew to new values at
  bounded rates;
* ``start``/``stop`` (and ``pause``/``unpause``) ramp the amplitude up or down over
  ``ramp_time_s``; ``hold`` freezes the wave while the joints are held (e-stop, fault) until
  the next ``start``, which goes on from the held posture;
* ``set_reverse(True)`` runs the wave the other way (the phase integrates ``-w_t dt``): the
  wave travels head-wards and the robot creeps tail first, as fast as forwards (measured in
  pybullet, ``tests/simbackend/test_body.py``); the targets stay continuous;
* every target is clamped to ``joint_limit_deg`` and no target moves by more than
  ``max_step_deg`` between two consecutive calls of :meth:`CreepingGait.targets`, whatever the
  input (steering steps, parameter changes, time going backwards, non-finite values);
* given the IMU sample, a roll guard (:mod:`onboard.control.rollguard`) ramps the wave down
  while the head rolls past ``roll_guard.trip_deg`` and lets it resume once the roll is small.

Spatial frequency: the default ``w_n = 1.0 rad`` (not the pi/4 of DESIGN §7) is what keeps the
head upright in turns. Measured in pybullet (A = 30°, w_t = 2, constant u slewed in at 2°/s,
head stabilised; ``docs/control.md``): max |head roll| 44° at u = 5° and 35° at u = 15° with
w_n = pi/4, 14° / 11° with w_n = 0.9, 3.5° / 3.3° with w_n = 1.0 (3.3-3.5° for every
|u| <= 20°), 4.4° / 3.2° with pi/3, 9° / 6° with 1.1; the yaw rate per degree of u is the same
(about 0.26 °/s), the straight speed 0.89 times that of pi/4.

Sign mapping (DESIGN §5): the steering value ``u > 0`` turns the robot left (counter-clockwise).
In our pybullet body a positive yaw-joint angle turns the snake clockwise, so the yaw joints get
``yaw_joint_sign * u`` with ``yaw_joint_sign = -1``; this is the one place the mapping lives,
and ``tests/simbackend/test_tracking.py`` pins it in closed loop.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.control.rollguard import RollGuard, RollGuardParams
from onboard.datatypes import FloatArray, ImuSample


class GaitParams(BaseModel):
    """Creeping-gait parameters (angles in degrees at this edge, radians inside)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    amplitude_deg: float = Field(30.0, ge=0.0, le=90.0, description="pitch wave amplitude A")
    temporal_freq_radps: float = Field(
        2.0, ge=0.0, le=20.0, description="temporal frequency w_t, rad/s"
    )
    spatial_freq_rad: float = Field(
        1.0, ge=-math.pi, le=math.pi, description="phase step between joints w_n, rad"
    )
    joint_count: int = Field(16, ge=2, le=64, description="number of joints (neck first)")
    joint_limit_deg: float = Field(80.0, gt=0.0, le=180.0, description="|target| limit")
    ramp_time_s: float = Field(
        2.0, ge=0.0, description="time to ramp the amplitude from 0 to A on start (and back)"
    )
    spatial_freq_rate_radps: float = Field(
        0.1, gt=0.0, description="slew rate of w_n on a parameter change, rad/s"
    )
    max_step_deg: float = Field(
        3.0, gt=0.0, description="largest change of any joint target between two calls"
    )
    yaw_joint_sign: Literal[-1, 1] = Field(
        -1, description="yaw joint angle = yaw_joint_sign * u (u > 0 turns left)"
    )
    roll_guard: RollGuardParams = Field(
        default_factory=RollGuardParams, description="wave down while the head rolls too far"
    )

    @model_validator(mode="after")
    def _amplitude_within_limit(self) -> GaitParams:
        if self.amplitude_deg > self.joint_limit_deg:
            raise ValueError("amplitude_deg must not exceed joint_limit_deg")
        return self


def _approach(value: float, target: float, max_change: float) -> float:
    """Move ``value`` toward ``target`` by at most ``max_change`` (>= 0)."""
    if target > value:
        return min(target, value + max_change)
    return max(target, value - max_change)


class CreepingGait:
    """Paper eq. 5 with a phase-continuous wave, amplitude ramps and per-call step limits.

    Pure and synchronous: every method takes the service-clock time ``t_s`` (seconds).
    """

    def __init__(self, params: GaitParams) -> None:
        self._params = params
        self._phase_rad = 0.0
        self._amplitude_rad = 0.0
        self._spatial_rad = params.spatial_freq_rad
        self._last_t_s: float | None = None
        self._running = False
        self._paused = False
        self._reverse = False
        self._steering_rad = 0.0
        self._speed_scale = 1.0
        self._last: FloatArray = np.zeros(params.joint_count)
        self._guard = RollGuard(params.roll_guard)
        self._held = False

    # ----------------------------------------------------------------- state
    @property
    def params(self) -> GaitParams:
        return self._params

    @property
    def running(self) -> bool:
        """True between :meth:`start` and :meth:`stop` (also while paused or ramping)."""
        return self._running

    @property
    def paused(self) -> bool:
        return self._paused

    @property
    def reverse(self) -> bool:
        """True while the wave runs head-wards (the robot creeps tail first)."""
        return self._reverse

    @property
    def stopped(self) -> bool:
        """True when the wave has fully ramped down (amplitude 0) and is not asked to move."""
        return not self._moving() and self._amplitude_rad == 0.0

    @property
    def roll_guard(self) -> RollGuard:
        """The roll guard (``tripped`` while the wave is held down for the head's roll)."""
        return self._guard

    @property
    def amplitude_rad(self) -> float:
        """The amplitude currently applied (ramping), radians."""
        return self._amplitude_rad

    @property
    def phase_rad(self) -> float:
        """The integrated wave phase, radians (wrapped to [0, 2 pi))."""
        return self._phase_rad

    def last_targets(self) -> FloatArray:
        """A copy of the most recent output, radians."""
        return self._last.copy()

    # -------------------------------------------------------------- commands
    def start(self, t_s: float) -> None:
        """Ramp the amplitude up to ``amplitude_deg`` from ``t_s`` on (a held wave goes on from
        where it was held)."""
        self._advance(t_s)
        self._held = False
        self._running = True
        self._paused = False

    def stop(self, t_s: float) -> None:
        """Ramp the amplitude down to zero from ``t_s`` on (the yaw joints keep the steering)."""
        self._advance(t_s)
        self._running = False
        self._paused = False

    def hold(self, t_s: float) -> None:
        """Freeze the wave at ``t_s`` while the joints are held where they stand (e-stop, a
        fault): until :meth:`start`, no time passes for it, so the targets stay the held
        posture (a robot released from an e-stop stays as it stood), and once started the
        phase, amplitude and ramps go on from there instead of jumping (a jump the step limit
        turns into a fast reshaping of the whole body)."""
        self._advance(t_s)
        self._held = True

    def rebase(self, angles_rad: FloatArray) -> None:
        """The joints stand at ``angles_rad`` (e.g. what an FPGA reports after a reconnect):
        the next targets are step-limited from them; the wave's phase and amplitude are kept,
        so it goes on from about where it was held. Non-finite angles count as 0."""
        n = self._params.joint_count
        angles = np.asarray(angles_rad, dtype=np.float64)
        if angles.shape != (n,):
            raise ValueError(f"angles_rad must have shape ({n},)")
        self._last = np.where(np.isfinite(angles), angles, 0.0)

    def pause(self, t_s: float) -> None:
        """Ramp down but stay running (e.g. holding a stand-off distance)."""
        self._advance(t_s)
        self._paused = True

    def unpause(self, t_s: float) -> None:
        self._advance(t_s)
        self._paused = False

    @property
    def speed_scale(self) -> float:
        """The fraction of ``temporal_freq_radps`` the wave runs at (1 unless slowed)."""
        return self._speed_scale

    def set_speed_scale(self, scale: float, t_s: float) -> None:
        """Run the wave at ``scale`` (0..1) times ``temporal_freq_radps`` from ``t_s`` on: the
        creeping speed is proportional to w_t (DESIGN §7), so this sets the speed; the phase
        is kept. A non-finite value is ignored; others are clipped to [0, 1]."""
        self._advance(t_s)
        if math.isfinite(scale):
            self._speed_scale = min(1.0, max(0.0, float(scale)))

    def set_reverse(self, reverse: bool, t_s: float) -> None:
        """Run the wave head-wards (tail first) or tail-wards (head first) from ``t_s`` on;
        the phase is kept, so no target jumps."""
        self._advance(t_s)
        self._reverse = bool(reverse)

    def set_params(self, params: GaitParams, t_s: float) -> None:
        """Change the gait at ``t_s``; the phase is kept, A and w_n slew to the new values."""
        if params.joint_count != self._params.joint_count:
            raise ValueError("joint_count cannot change while the gait exists")
        self._advance(t_s)
        self._params = params
        self._guard.set_params(params.roll_guard)

    def reset(self, t_s: float, angles_rad: FloatArray | None = None) -> None:
        """Forget the wave state; ``angles_rad`` are the joints' present angles (default 0)."""
        n = self._params.joint_count
        last = np.zeros(n) if angles_rad is None else np.asarray(angles_rad, dtype=np.float64)
        if last.shape != (n,):
            raise ValueError(f"angles_rad must have shape ({n},)")
        self._last = np.where(np.isfinite(last), last, 0.0)
        self._phase_rad = 0.0
        self._amplitude_rad = 0.0
        self._spatial_rad = self._params.spatial_freq_rad
        self._running = False
        self._paused = False
        self._reverse = False
        self._steering_rad = 0.0
        self._speed_scale = 1.0
        self._guard.reset()
        self._last_t_s = t_s if math.isfinite(t_s) else None
        self._held = False

    # ---------------------------------------------------------------- output
    def targets(self, t_s: float, steering_rad: float, imu: ImuSample | None = None) -> FloatArray:
        """The joint targets at ``t_s`` for steering ``u = steering_rad`` (u > 0 turns left).

        Returns a (joint_count,) array of radians, joint 1 (the neck) at index 0. A non-finite
        steering value keeps the previous one; time going backwards does not move the wave.
        ``imu`` is the latest head IMU sample (its roll feeds the roll guard; None = no guard
        update this call).
        """
        p = self._params
        # the guard first: a trip lowers the amplitude already in this call's advance
        self._guard.update(t_s, imu)
        self._advance(t_s)
        if math.isfinite(steering_rad):
            self._steering_rad = steering_rad
        limit = math.radians(p.joint_limit_deg)
        n = np.arange(1, p.joint_count + 1)
        wave = self._amplitude_rad * np.sin(self._phase_rad + self._spatial_rad * n)
        yaw = np.full(p.joint_count, float(p.yaw_joint_sign) * self._steering_rad)
        raw = np.where(n % 2 == 1, wave, yaw)
        raw = np.clip(raw, -limit, limit)
        step = math.radians(p.max_step_deg)
        out: FloatArray = np.clip(np.clip(raw, self._last - step, self._last + step), -limit, limit)
        self._last = out
        return out.copy()

    # -------------------------------------------------------------- internal
    def _moving(self) -> bool:
        return self._running and not self._paused

    def _advance(self, t_s: float) -> None:
        """Integrate the phase and slew A and w_n up to ``t_s`` (no-op if time went back)."""
        if not math.isfinite(t_s):
            return
        if self._last_t_s is None or self._held:
            # no time passes for a held wave until it is started again
            if self._last_t_s is None or t_s > self._last_t_s:
                self._last_t_s = t_s
            return
        dt = t_s - self._last_t_s
        if dt <= 0.0:
            return
        self._last_t_s = t_s
        p = self._params
        w_t = p.temporal_freq_radps * self._speed_scale
        if self._reverse:
            w_t = -w_t
        self._phase_rad = (self._phase_rad + w_t * dt) % (2.0 * math.pi)
        full_a = max(math.radians(p.amplitude_deg), self._amplitude_rad, 1e-9)
        if self._guard.tripped:
            target_a = 0.0
            ramp_s = min(p.ramp_time_s, p.roll_guard.ramp_down_s)
        else:
            target_a = math.radians(p.amplitude_deg) if self._moving() else 0.0
            ramp_s = p.ramp_time_s
        rate = math.inf if ramp_s == 0.0 else full_a / ramp_s
        self._amplitude_rad = _approach(self._amplitude_rad, target_a, rate * dt)
        self._spatial_rad = _approach(
            self._spatial_rad, p.spatial_freq_rad, p.spatial_freq_rate_radps * dt
        )
