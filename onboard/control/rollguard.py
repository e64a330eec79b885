"""Roll guard: stop the creeping wave while the head rolls too far, before the body tips over.

A body lying flat on the floor (wave amplitude 0, only the yaw joints bent) cannot roll; the
lifted humps of the pitch wave are what a turning snake tips over on (DESIGN §7 and
``docs/control.md``: at w_n = pi/4 the head rolled 7 -> 90 degrees within 0.5 s in a turn). So
the guard watches the IMU's head roll and, once ``|roll|`` exceeds ``trip_deg``, tells the gait
to ramp its amplitude down (over ``ramp_down_s``); it releases once ``|roll|`` has stayed below
``release_deg`` for ``hold_s``, and the gait ramps back up as after a pause.

It is a last resort, not the roll control: with the default gait (w_n = 1.0 rad) the head's
roll stays under about 8 degrees in every turn we measured and the guard never trips.

Roll follows :class:`~onboard.datatypes.ImuSample`: ZYX Euler roll of the head in the world
frame, radians. A stale (older than ``stale_after_s``) or non-finite sample is ignored: the
guard keeps its state (it neither trips nor releases on data it cannot trust).
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.datatypes import ImuSample


class RollGuardParams(BaseModel):
    """Roll guard thresholds (degrees at this edge, radians inside) and times (seconds)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    trip_deg: float = Field(
        15.0, gt=0.0, le=90.0, description="|head roll| that stops the wave, degrees"
    )
    release_deg: float = Field(
        6.0, ge=0.0, le=90.0, description="|head roll| below which the wave may resume, degrees"
    )
    hold_s: float = Field(
        1.0, ge=0.0, description="the roll must stay below release_deg this long, seconds"
    )
    ramp_down_s: float = Field(
        0.5, ge=0.0, description="time to ramp the full amplitude down once tripped, seconds"
    )
    stale_after_s: float = Field(
        0.2, gt=0.0, description="an IMU sample older than this is not used, seconds"
    )

    @model_validator(mode="after")
    def _hysteresis(self) -> RollGuardParams:
        if self.release_deg > self.trip_deg:
            raise ValueError("release_deg must not exceed trip_deg")
        return self


class RollGuard:
    """Trips on a large head roll and releases after it has stayed small; time passed in (s)."""

    def __init__(self, params: RollGuardParams | None = None) -> None:
        self.params = params if params is not None else RollGuardParams()
        self._tripped = False
        self._calm_since_s: float | None = None
        self._trips = 0

    @property
    def tripped(self) -> bool:
        """True while the wave must stay down."""
        return self._tripped

    @property
    def trip_count(self) -> int:
        """How many times the guard has tripped since construction or :meth:`reset`."""
        return self._trips

    def reset(self) -> None:
        self._tripped = False
        self._calm_since_s = None
        self._trips = 0

    def set_params(self, params: RollGuardParams) -> None:
        self.params = params
        if not params.enabled:
            self._tripped = False
            self._calm_since_s = None

    def update(self, t_s: float, imu: ImuSample | None) -> bool:
        """Feed the latest IMU sample at ``t_s``; returns :attr:`tripped`."""
        p = self.params
        if not p.enabled or imu is None or not math.isfinite(t_s):
            return self._tripped
        if not math.isfinite(imu.roll_rad) or t_s - imu.stamp_s > p.stale_after_s:
            return self._tripped
        roll = abs(imu.roll_rad)
        if roll > math.radians(p.trip_deg):
            if not self._tripped:
                self._trips += 1
            self._tripped = True
            self._calm_since_s = None
        elif self._tripped:
            if roll >= math.radians(p.release_deg):
                self._calm_since_s = None
            elif self._calm_since_s is None:
                self._calm_since_s = t_s
            if self._calm_since_s is not None and t_s - self._calm_since_s >= p.hold_s:
                self._tripped = False
                self._calm_since_s = None
        return self._tripped
