"""Head stabilisation: the neck joint keeps the LiDAR level against the gait's pitch wave.

After Bao et al. 2023 (Appl. Sci. 13(7) 4477): the neck (joint 1, pitch) is driven from the
IMU's head pitch so the 2D LiDAR's plane stays within about ±1.5° of horizontal. With the neck's
measured angle q1 the law is ``neck = q1 + s * (pitch + lead * pitch_rate)`` (DESIGN §7: ±1.25°
at 50 Hz with a perfect IMU); without it the command integrates the pitch,
``neck_k = neck_{k-1} + s * min(1, rate * dt) * pitch``. ``s = neck_sign`` says which way a
positive neck angle tilts the head (pinned by the closed-loop test).

IMU pitch follows :class:`~onboard.datatypes.ImuSample`: ZYX Euler pitch of the head in the world
frame, radians (positive = nose down about the left-pointing y axis). The correction is bounded,
rate limited per call and falls back to the gait's own neck value when the IMU is stale or
non-finite. :meth:`HeadStabiliser.head_level` tells the SLAM whether a scan may be used.
"""

from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from onboard.datatypes import ImuSample


class HeadParams(BaseModel):
    """Head stabiliser parameters (degrees at this edge, radians inside)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    limit_deg: float = Field(1.5, gt=0.0, description="|head pitch| allowed for a usable scan")
    roll_limit_deg: float | None = Field(
        None, gt=0.0, description="|head roll| allowed for a usable scan; None = roll not gated"
    )
    neck_sign: Literal[-1, 1] = Field(
        1, description="neck angle change per unit of head pitch to be removed"
    )
    rate_lead_s: float = Field(
        0.02,
        ge=0.0,
        description="predict the pitch this far ahead with the gyro, seconds (one 50 Hz "
        "control period: the FPGA reaches a neck target over the commanded time)",
    )
    integral_rate_per_s: float = Field(
        100.0, gt=0.0, description="without the neck's measured angle: integral gain, 1/s"
    )
    max_correction_deg: float = Field(
        45.0, gt=0.0, description="largest |neck - gait neck| the stabiliser may command"
    )
    joint_limit_deg: float = Field(80.0, gt=0.0, description="|neck target| limit")
    max_step_deg: float = Field(3.0, gt=0.0, description="largest neck change between calls")
    roll_fade_deg: tuple[float, float] = Field(
        (20.0, 35.0),
        description="the correction fades out between these |roll| values (the neck's pitch "
        "axis is tilted then and would twist the head further)",
    )
    stale_after_s: float = Field(
        0.1, gt=0.0, description="an IMU sample older than this is not used, seconds"
    )


class HeadStabiliser:
    """Neck target from the IMU's head pitch; pure, time passed in (seconds)."""

    def __init__(self, params: HeadParams | None = None) -> None:
        self.params = params if params is not None else HeadParams()
        self._last_cmd_rad: float | None = None
        self._last_t_s: float | None = None

    def reset(self) -> None:
        self._last_cmd_rad = None
        self._last_t_s = None

    def head_level(self, imu: ImuSample) -> bool:
        """True when the head's pitch (and roll, if gated) is within the limit."""
        p = self.params
        if not (math.isfinite(imu.pitch_rad) and math.isfinite(imu.roll_rad)):
            return False
        if abs(imu.pitch_rad) > math.radians(p.limit_deg):
            return False
        return p.roll_limit_deg is None or abs(imu.roll_rad) <= math.radians(p.roll_limit_deg)

    def neck_target(
        self,
        t_s: float,
        gait_neck_rad: float,
        imu: ImuSample,
        *,
        neck_angle_rad: float | None = None,
    ) -> float:
        """The neck (joint 1) target, radians, at ``t_s``.

        ``gait_neck_rad`` is the gait's own neck value (used when disabled or without a usable
        IMU sample); ``neck_angle_rad`` the neck's measured angle, if known.
        """
        p = self.params
        base_fallback = gait_neck_rad if math.isfinite(gait_neck_rad) else 0.0
        dt = 0.0
        if self._last_t_s is not None and math.isfinite(t_s):
            dt = max(t_s - self._last_t_s, 0.0)
        if math.isfinite(t_s):
            self._last_t_s = t_s
        usable = (
            p.enabled
            and math.isfinite(imu.pitch_rad)
            and all(math.isfinite(v) for v in (imu.roll_rad, *imu.rate_radps))
            and math.isfinite(t_s)
            and t_s - imu.stamp_s <= p.stale_after_s
        )
        if not usable:
            wanted = base_fallback
        else:
            pitch = imu.pitch_rad + p.rate_lead_s * _pitch_rate(imu)
            if neck_angle_rad is not None and math.isfinite(neck_angle_rad):
                wanted = neck_angle_rad + p.neck_sign * pitch
            else:
                prev = self._last_cmd_rad if self._last_cmd_rad is not None else base_fallback
                wanted = prev + p.neck_sign * min(1.0, p.integral_rate_per_s * dt) * pitch
            lo, hi = (math.radians(v) for v in p.roll_fade_deg)
            fade = min(max((hi - abs(imu.roll_rad)) / max(hi - lo, 1e-9), 0.0), 1.0)
            wanted = base_fallback + fade * (wanted - base_fallback)
            corr = math.radians(p.max_correction_deg)
            wanted = min(max(wanted, base_fallback - corr), base_fallback + corr)
        limit = math.radians(p.joint_limit_deg)
        wanted = min(max(wanted, -limit), limit)
        if self._last_cmd_rad is not None:
            step = math.radians(p.max_step_deg)
            wanted = min(max(wanted, self._last_cmd_rad - step), self._last_cmd_rad + step)
        self._last_cmd_rad = wanted
        return wanted


def _pitch_rate(imu: ImuSample) -> float:
    """Rate of the Euler pitch from the body rates (ZYX: theta_dot = q cos(phi) - r sin(phi))."""
    _, q, r = imu.rate_radps
    return q * math.cos(imu.roll_rad) - r * math.sin(imu.roll_rad)
