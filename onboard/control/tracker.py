"""Path tracking: LOS guidance (paper eq. 3-4) feeding the PD steering law (paper eq. 7-8).

One call per control tick: the head pose (world frame, from the SLAM) in, the steering value u
(radians, > 0 turns left) and the LOS report out. Once the goal is reached u is 0.
"""

from __future__ import annotations

from onboard.control.los import LosGuidance, LosOutput, LosParams
from onboard.control.steering import PdSteering, SteeringParams
from onboard.datatypes import Path, Pose2D


class PathTracker:
    """LOS + PD on one path; pure and synchronous, time passed in (seconds)."""

    def __init__(
        self, los: LosParams | None = None, steering: SteeringParams | None = None
    ) -> None:
        self._los = LosGuidance(los)
        self._pd = PdSteering(steering)

    @property
    def los_params(self) -> LosParams:
        return self._los.params

    @property
    def steering_params(self) -> SteeringParams:
        return self._pd.params

    @property
    def has_path(self) -> bool:
        return self._los.has_path

    @property
    def progress_index(self) -> int:
        """Index into ``Path.curve`` of the segment the head is on (never decreases)."""
        return self._los.projection_index

    @property
    def progress_m(self) -> float:
        return self._los.progress_m

    def set_params(self, los: LosParams, steering: SteeringParams) -> None:
        """New parameters mid-run; the path, progress and u are kept."""
        self._los.set_params(los)
        self._pd.set_params(steering)

    def set_path(self, path: Path) -> None:
        """Follow ``path`` from now on (a replan mid-run keeps u, so the steering is smooth)."""
        self._los.set_path(path)

    def reset(self, u_rad: float = 0.0) -> None:
        """Forget the steering history; u starts again from ``u_rad`` (default 0)."""
        self._pd.reset(u_rad)

    def step(self, t_s: float, pose: Pose2D) -> tuple[float, LosOutput]:
        """The steering value u (rad) and the LOS report for the head at ``pose``.

        On arrival u is held where it is (the history is forgotten): the body keeps its bend
        while the wave ramps down, and the next path's steering starts from it. Snapping u to
        0 reshapes the whole body at once (the gait's step limit allows 150 deg/s) and swings
        the head several centimetres off the spot the next path is planned from.
        """
        out = self._los.step((pose.x_m, pose.y_m), pose.yaw_rad)
        if out.arrived:
            held = self._pd.u_rad
            self._pd.reset(held)
            return held, out
        u = self._pd.step(
            t_s,
            out.heading_error_rad,
            curvature_per_m=out.curvature_ahead_per_m,
            cross_track_m=out.cross_track_m,
        )
        return u, out
