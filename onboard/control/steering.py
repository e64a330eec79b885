"""PD steering: the heading error to the steering value u of the creeping gait.

Paper eq. 7-8 (Bao, Sun & Xie, Robotica 42, 2024)::

    du      = -k_p phi - k_d phi_dot
    u_{k+1} = clamp(u_k + du, -u_lim, u_lim)

where the paper's phi is psi_head - psi_LOS. This module takes the heading error the other way
round, ``e = psi_LOS - psi_head = -phi`` (positive when the goal is to the left, as
:class:`~onboard.control.los.LosOutput` reports it), so the same law reads
``du = k_p e + k_d e_dot``. ``u > 0`` turns left. The law is updated at ``rate_hz`` (the
paper's 10 Hz by default: its gains are per update); :meth:`PdSteering.step` may be called
more often and then holds u between updates. ``e_dot`` is the first-order low-pass filtered
finite difference of e (time constant ``derivative_tau_s``).

Improvements, each switchable (0 / None disables it; the defaults are our best configuration
from ``bench/tracking.py``: k_p 0.05, slew limit 2 deg/s, u_lim 30 deg, integral LOS 3; the
paper's own values are k_p 0.05, k_d 0.02 s, 15 deg, 10 Hz with every extension off):

* ``proportional_gain``: a direct term ``k_e * e`` added outside the accumulator (the paper's
  incremental law is a PI on the heading with a weak proportional part k_d / T);
* ``curvature_ff_m``: feed-forward ``u_ff = c * kappa`` from the path curvature at the head's
  projection (the gait turns at a yaw rate of about 0.155 u [1/s] at 2.9 cm/s, DESIGN §7, so
  holding a curvature kappa needs u = v kappa / 0.155 ~ 0.19 m * kappa);
* ``u_rate_limit_dps``: a slew limit on u (a step of u swings the head by about 3.6 times the
  step at once in our pybullet body, and fast swings roll the head over);
* ``cross_track_integral_gain``: integral LOS, the heading error becomes
  ``e - k_i * integral(cross_track dt)``, integrated only within ``cross_track_integral_zone_m``
  of the path (outside it only unwound toward zero, so it cannot freeze a bias in) and bounded
  so that the correction stays within pi/2. Our main cross-track loop:
  at k_i = 3 it holds the head within ~2 cm through 0.35 m arcs where k_i = 0.6 let it drift
  5 cm.

Units: radians, seconds, metres; u in radians.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from onboard.datatypes import wrap_angle

_MAX_CORRECTION_RAD = math.pi / 2  # bound on the integral LOS's heading correction


class SteeringParams(BaseModel):
    """Steering law parameters (the paper's eq. 7-8 gains are per update at ``rate_hz``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    k_p: float = Field(
        0.05, ge=0.0, description="incremental gain on the heading error, per update"
    )
    k_d_s: float = Field(0.02, ge=0.0, description="incremental gain on its rate, seconds")
    # 30 deg: the planner's arcs go down to its 0.35 m floor. Held for long, the body with
    # the default gait turns on a 0.47 m radius at u = 20 deg, 0.34 m at 25 and 0.30 m at
    # 30 (open loop, docs/control.md "Steering limit"): at 20 the steering saturated in a
    # turn-around on a 0.35-0.42 m arc and the head drifted 17-34 cm out. Max head roll
    # 5.7 deg at u = 30 (the roll guard trips at 15)
    u_lim_deg: float = Field(30.0, gt=0.0, le=60.0, description="|u| limit, degrees")
    rate_hz: float = Field(10.0, gt=0.0, le=1000.0, description="update rate of the law")
    u_rate_limit_dps: float | None = Field(
        2.0, gt=0.0, description="|du/dt| limit, deg/s (None = the paper's, unlimited)"
    )
    derivative_tau_s: float = Field(
        0.2, ge=0.0, description="time constant of the derivative's low-pass filter"
    )
    proportional_gain: float = Field(
        0.0, ge=0.0, description="direct term u += k_e * e outside the accumulator, rad/rad"
    )
    curvature_ff_m: float = Field(
        0.0, ge=0.0, description="feed-forward u_ff = c * path curvature, rad per (1/m)"
    )
    # 3 (docs/control.md, "integral LOS gain"): pybullet improves up to 16 with no sign of
    # instability, but a kinematic stand-in of the body (tests/onboard/control/test_tracker.py)
    # oscillates from ~5; at 0.6 the head drifted 3-5 cm in tight turns
    cross_track_integral_gain: float = Field(
        3.0, ge=0.0, description="integral LOS: e -= k_i * int(cross-track dt), rad/(m s)"
    )
    cross_track_integral_limit_ms: float = Field(
        1.0, gt=0.0, description="|int(cross-track dt)| limit, m s (and at most pi/2 / gain)"
    )
    cross_track_integral_zone_m: float = Field(
        0.05, gt=0.0, description="integrate only while |cross-track| is below this (approach)"
    )


class PdSteering:
    """The incremental PD steering law of paper eq. 7-8, with switchable extensions."""

    def __init__(self, params: SteeringParams | None = None) -> None:
        self.params = params if params is not None else SteeringParams()
        self.reset()

    def reset(self, u_rad: float = 0.0) -> None:
        """No derivative or integral history; u starts again from ``u_rad`` (default 0: the
        body straight; the u the body holds, so that it is not reshaped at once)."""
        u = u_rad if math.isfinite(u_rad) else 0.0
        self._acc_rad = u
        self._u_rad = u
        self._last_t_s: float | None = None
        self._last_error_rad: float | None = None
        self._rate_radps = 0.0
        self._xt_integral_ms = 0.0

    def set_params(self, params: SteeringParams) -> None:
        """New parameters; u and the filter state are kept (u is re-clamped on the next step)."""
        self.params = params

    @property
    def u_rad(self) -> float:
        """The current steering value, radians."""
        return self._u_rad

    def _integrate_cross_track(self, cross_track_m: float, dt: float) -> None:
        """The integral LOS state: integrated within the zone, only unwound outside it.

        Within ``cross_track_integral_zone_m`` the integral grows against a steady offset.
        Outside it (an approach from afar, an overshoot, a path that bent away) it must not
        grow, or it winds up during the approach; but it must unwind, toward zero and never
        through it: an integral frozen out there holds a heading bias that keeps the head out
        of the zone for good (seen in a slalom: 34 degrees of bias held the head 23 cm off the
        path for 90 s while the LOS asked for 27 degrees back).
        """
        p = self.params
        # the correction k_i * integral stays within a quarter turn: a larger one would
        # wrap round and steer the wrong way
        lim = min(
            p.cross_track_integral_limit_ms, _MAX_CORRECTION_RAD / p.cross_track_integral_gain
        )
        old = self._xt_integral_ms
        new = old + cross_track_m * dt
        if abs(cross_track_m) >= p.cross_track_integral_zone_m:
            if cross_track_m * old >= 0.0:
                return  # outside the zone and winding up: hold
            new = max(new, 0.0) if old > 0.0 else min(new, 0.0)
        self._xt_integral_ms = min(max(new, -lim), lim)

    def step(
        self,
        t_s: float,
        heading_error_rad: float,
        *,
        curvature_per_m: float = 0.0,
        cross_track_m: float = 0.0,
    ) -> float:
        """The steering value u (rad, > 0 turns left) at ``t_s`` for heading error e (rad).

        ``curvature_per_m`` (path curvature, > 0 turning left) feeds the feed-forward,
        ``cross_track_m`` (> 0 = left of the path) the integral LOS term. Non-finite inputs or
        time going backwards hold the previous u.
        """
        p = self.params
        if not (
            math.isfinite(t_s)
            and math.isfinite(heading_error_rad)
            and math.isfinite(curvature_per_m)
            and math.isfinite(cross_track_m)
        ):
            return self._u_rad
        period = 1.0 / p.rate_hz
        if self._last_t_s is not None:
            dt = t_s - self._last_t_s
            if dt < period * (1.0 - 1e-6):
                return self._u_rad
        else:
            dt = period
        self._last_t_s = t_s

        if p.cross_track_integral_gain > 0.0:
            self._integrate_cross_track(cross_track_m, dt)
        error = wrap_angle(heading_error_rad - p.cross_track_integral_gain * self._xt_integral_ms)

        if self._last_error_rad is None:
            raw_rate = 0.0
        else:
            raw_rate = wrap_angle(error - self._last_error_rad) / dt
        alpha = dt / (p.derivative_tau_s + dt)
        self._rate_radps += alpha * (raw_rate - self._rate_radps)
        self._last_error_rad = error

        u_lim = math.radians(p.u_lim_deg)
        du = p.k_p * error + p.k_d_s * self._rate_radps
        self._acc_rad = min(max(self._acc_rad + du, -u_lim), u_lim)
        extra = p.proportional_gain * error + p.curvature_ff_m * curvature_per_m
        wanted = min(max(self._acc_rad + extra, -u_lim), u_lim)
        if p.u_rate_limit_dps is not None:
            # a fast change of u reshapes the whole body at once: the head swings and rolls
            max_du = math.radians(p.u_rate_limit_dps) * dt
            wanted = min(max(wanted, self._u_rad - max_du), self._u_rad + max_du)
        self._u_rad = wanted
        if self._u_rad != self._acc_rad + extra:
            # anti-windup by back-calculation: the accumulator holds what the limit leaves
            self._acc_rad = min(max(self._u_rad - extra, -u_lim), u_lim)
        return self._u_rad
