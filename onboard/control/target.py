"""Target following: find a round target in a LiDAR scan and steer toward it at a stand-off.

Paper eq. 6 (Bao, Sun & Xie, Robotica 42, 2024): v_t is the unit vector from the LiDAR origin to
the fitted circle's centre, v_h the head axis, and the heading error is
``phi = atan2(det[v_h; v_t], v_h . v_t)``. In our laser frame (x along the head, y left,
DESIGN §5) v_h = (1, 0), so phi is the target's bearing, counter-clockwise positive: phi > 0
means the target is to the left and the PD law (:mod:`onboard.control.steering`) turns left.

Detection: the scan's valid beams are split into clusters wherever two neighbouring points are
farther apart than ``cluster_gap_m`` (plus a margin growing with range), each cluster with
enough points gets an algebraic (Kasa) circle fit refined by Gauss-Newton on the geometric
distances, and it is accepted when the radius is in range, the RMS residual small, and the arc
faces the LiDAR (the centre lies beyond the points). Of several candidates the one nearest the
previous detection wins, else the nearest.

Following: the robot matches the target's speed at the stand-off. While it creeps, a PI law
on the distance error ``e = d - standoff_m`` sets ``speed_scale``, the fraction of the follow
gait's wave speed to run at (creeping speed is proportional to w_t, DESIGN §7)::

    speed_scale = clamp(k_p e + I, 0, 1),   dI/dt = k_i e  (k_i * speed_unwind when e < 0)

I is kept within [0, 1] and not integrated while the output is held at full speed with the
target still running away (anti-windup); at rest inside the stand-off it goes on falling. Far
off the robot creeps at full speed; at the stand-off I holds the wave speed that keeps pace
with the target (zero once it has stopped), so the robot neither trails it nor stops and
starts. The integral unwinds ``speed_unwind`` times faster than it grows, so a target that
stops is overrun by about 1 cm per cm/s of its speed rather than 1.5 (docs/control.md,
"Matching the target's speed"). Once the target has come nearer than ``standoff_m -
standoff_band_m`` (it comes at the robot), ``speed`` is BACK: creep tail first at
``speed_scale = min(1, 2 k_p |e|)``, u held, until the target is at the stand-off again (the
navigator backs away only while the strip behind the tail is clear on its map, else it holds);
with ``back_away`` off it is STOP (``hold``: the caller pauses the gait, which ramps the wave
down) instead, and CREEP again once the target is farther than ``standoff_m +
standoff_band_m``. Without a detection for ``lost_timeout_s`` the follower reports ``lost`` and
STOP.

Units: metres, radians, seconds; positions in the laser frame of the scan.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.control.steering import PdSteering, SteeringParams
from onboard.datatypes import FloatArray, LaserScan

_EPS = float(np.finfo(np.float64).eps)
_MAX_STEP_S = 0.5  # the speed law integrates at most this much time per step (a stalled tick)
# Backing away is proportional only (no integral: the target that came at the robot need not
# keep coming), with twice the gain, which halves its lag behind a target that does.
_BACK_GAIN = 2.0


class TargetParams(BaseModel):
    """Target detector and follower parameters (metres, seconds)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    min_radius_m: float = Field(0.03, gt=0.0, description="smallest accepted target radius")
    max_radius_m: float = Field(0.3, gt=0.0, description="largest accepted target radius")
    max_residual_m: float = Field(0.01, gt=0.0, description="largest RMS circle-fit residual")
    min_points: int = Field(5, ge=3, description="fewest points in a cluster to fit")
    cluster_gap_m: float = Field(0.05, gt=0.0, description="neighbour gap that splits clusters")
    max_range_m: float = Field(4.0, gt=0.0, description="ignore points beyond this range")
    standoff_m: float = Field(0.6, gt=0.0, description="LiDAR-to-target-centre distance to keep")
    standoff_band_m: float = Field(
        0.05,
        ge=0.0,
        description="creep again once farther than standoff + band (and pause once nearer "
        "than standoff - band)",
    )
    lost_timeout_s: float = Field(1.0, gt=0.0, description="no detection this long = lost")
    speed_kp_per_m: float = Field(
        9.0,
        gt=0.0,  # without it the integral alone would rock the robot to and fro, undamped
        description="wave speed (fraction of the follow gait's) per metre beyond the "
        "stand-off: the proportional term of the speed law",
    )
    speed_ki_per_m_s: float = Field(
        1.7,
        ge=0.0,
        description="its integral term, per metre-second: it learns the target's speed, so "
        "the robot matches it at the stand-off instead of trailing behind",
    )
    speed_unwind: float = Field(
        4.0,
        ge=1.0,
        description="the integral falls this many times faster inside the stand-off than it "
        "rises outside: a target that stops is not overrun",
    )
    back_away: bool = Field(
        True,
        description="back away, tail first, from a target nearer than standoff - band (the "
        "navigator does only while the strip behind the body is clear); false: pause",
    )
    association_gate_m: float = Field(
        0.5, gt=0.0, description="a candidate this near the previous detection is preferred"
    )

    @model_validator(mode="after")
    def _consistent(self) -> TargetParams:
        if self.min_radius_m >= self.max_radius_m:
            raise ValueError("min_radius_m must be smaller than max_radius_m")
        return self


@dataclass(frozen=True, slots=True)
class TargetDetection:
    """A round target in the laser frame: centre (m), radius (m), RMS fit residual (m)."""

    stamp_s: float
    x_m: float
    y_m: float
    radius_m: float
    residual_m: float
    point_count: int

    @property
    def distance_m(self) -> float:
        """LiDAR origin to the target's centre, metres."""
        return math.hypot(self.x_m, self.y_m)

    @property
    def bearing_rad(self) -> float:
        """Paper eq. 6 with v_h = (1, 0): atan2(det[v_h; v_t], v_h . v_t), counter-clockwise."""
        return heading_error(1.0, 0.0, self.x_m, self.y_m)


def heading_error(vh_x: float, vh_y: float, vt_x: float, vt_y: float) -> float:
    """Paper eq. 6: the signed angle from v_h to v_t, phi = atan2(det[v_h; v_t], v_h . v_t)."""
    return math.atan2(vh_x * vt_y - vh_y * vt_x, vh_x * vt_x + vh_y * vt_y)


def fit_circle(points: FloatArray) -> tuple[float, float, float, float] | None:
    """Least-squares circle (cx, cy, r, rms residual) through N x 2 points, or None."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[0] < 3 or pts.shape[1] != 2:
        return None
    n = pts.shape[0]
    mean = pts.mean(axis=0)
    q = pts - mean  # centred for conditioning
    x = np.ascontiguousarray(q[:, 0])
    y = np.ascontiguousarray(q[:, 1])
    # Kasa: x^2 + y^2 + D x + E y + F = 0, linear least squares in (D, E, F). The columns x, y
    # of its matrix [x y 1] sum to zero, so the normal equations split into the 2 x 2 scatter
    # for (D, E) and F = -mean(x^2 + y^2); the matrix's singular values are the square roots
    # of the scatter's eigenvalues and of n, and it is rank deficient (collinear points: no
    # circle) by the test numpy's lstsq applies (rcond = eps * max(n, 3)).
    sxx, syy, sxy = float(x @ x), float(y @ y), float(x @ y)
    z = x * x + y * y
    sxz, syz = float(x @ z), float(y @ z)
    det = sxx * syy - sxy * sxy
    half_tr = 0.5 * (sxx + syy)
    lam_max = half_tr + math.sqrt(max(half_tr * half_tr - det, 0.0))
    lam_min = det / lam_max if lam_max > 0.0 else 0.0
    sigma_max = math.sqrt(max(lam_max, float(n)))
    if not (lam_min > 0.0 and math.sqrt(lam_min) > _EPS * max(n, 3) * sigma_max):
        return None
    d = (sxy * syz - syy * sxz) / det
    e = (sxy * sxz - sxx * syz) / det
    f = -float(z.sum()) / n
    cx, cy = -d / 2.0, -e / 2.0
    r2 = cx * cx + cy * cy - f
    if not (math.isfinite(r2) and r2 > 0.0):
        return None
    r = math.sqrt(r2)
    for _ in range(10):  # Gauss-Newton on the geometric distances |p - c| - r
        dx = x - cx
        dy = y - cy
        dist = np.hypot(dx, dy)
        if float(dist.min()) < 1e-12:
            break
        ux = dx / dist
        uy = dy / dist
        res = dist - r
        # J = [-ux, -uy, -1] per point: solve (J^T J) delta = -J^T res, 3 x 3 (Cramer)
        step = _solve_sym3(
            float(ux @ ux),
            float(ux @ uy),
            float(ux.sum()),
            float(uy @ uy),
            float(uy.sum()),
            float(n),
            (float(ux @ res), float(uy @ res), float(res.sum())),
        )
        if step is None:
            break
        dcx, dcy, dr = step
        cx += dcx
        cy += dcy
        r += dr
        if max(abs(dcx), abs(dcy), abs(dr)) < 1e-9:
            break
    if not (math.isfinite(r) and r > 0.0 and math.isfinite(cx) and math.isfinite(cy)):
        return None
    rms = math.sqrt(float(np.mean((np.hypot(x - cx, y - cy) - r) ** 2)))
    return cx + float(mean[0]), cy + float(mean[1]), r, rms


def _solve_sym3(
    a: float, b: float, c: float, d: float, e: float, f: float, rhs: tuple[float, float, float]
) -> tuple[float, float, float] | None:
    """The solution of [[a, b, c], [b, d, e], [c, e, f]] x = rhs, or None when the matrix is
    singular to working precision or the solution is not finite."""
    m00 = d * f - e * e
    m01 = c * e - b * f
    m02 = b * e - c * d
    det = a * m00 + b * m01 + c * m02
    scale = max(abs(a), abs(d), abs(f))
    if not (math.isfinite(det) and abs(det) > _EPS * scale**3):
        return None
    m11 = a * f - c * c
    m12 = b * c - a * e
    m22 = a * d - b * b
    r0, r1, r2 = rhs
    x0 = (m00 * r0 + m01 * r1 + m02 * r2) / det
    x1 = (m01 * r0 + m11 * r1 + m12 * r2) / det
    x2 = (m02 * r0 + m12 * r1 + m22 * r2) / det
    if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(x2)):
        return None
    return x0, x1, x2


def _cluster_starts(
    xy: FloatArray, ranges: FloatArray, gap_m: float, step_rad: float
) -> tuple[npt.NDArray[np.intp], bool]:
    """Where each cluster of consecutive points begins (the first at 0; neighbours farther
    apart than the gap split them), and whether the last joins the first across the scan's
    wrap-around. ``xy`` holds at least one point."""
    jump = np.hypot(*np.diff(xy, axis=0).T)
    allowed = gap_m + 2.0 * ranges[1:] * step_rad  # a beam spacing's worth of margin
    starts = np.concatenate([[0], np.flatnonzero(jump > allowed) + 1])
    wraps = (
        starts.size > 1 and float(np.hypot(*(xy[0] - xy[-1]))) <= gap_m + 2.0 * ranges[0] * step_rad
    )
    return starts, wraps


def detect_targets(
    scan: LaserScan, params: TargetParams, within: tuple[float, float, float] | None = None
) -> list[TargetDetection]:
    """Every round target candidate in ``scan`` that passes the radius and residual tests;
    with ``within = (x, y, r)`` (m, the scan's frame) only those whose centre lies within
    ``r`` of (x, y)."""
    valid = scan.valid_mask() & (np.nan_to_num(scan.ranges_m, nan=np.inf) <= params.max_range_m)
    if np.count_nonzero(valid) < params.min_points:
        return []
    order = np.argsort(np.mod(scan.angles_rad[valid], 2.0 * math.pi))
    ang = scan.angles_rad[valid][order]
    rng = scan.ranges_m[valid][order]
    xy = np.column_stack([rng * np.cos(ang), rng * np.sin(ang)])
    steps = np.diff(np.mod(ang, 2.0 * math.pi))
    step_rad = float(np.median(steps)) if steps.size else 0.0
    # The clusters, their sizes and extents, found for all at once.
    starts, wraps = _cluster_starts(xy, rng, params.cluster_gap_m, step_rad)
    ends = np.append(starts[1:], xy.shape[0])
    counts = ends - starts
    lo = np.minimum.reduceat(xy, starts, axis=0)
    hi = np.maximum.reduceat(xy, starts, axis=0)
    if wraps:  # the last cluster is the first one's beginning
        counts[0] += counts[-1]
        lo[0] = np.minimum(lo[0], lo[-1])
        hi[0] = np.maximum(hi[0], hi[-1])
        counts, lo, hi = counts[:-1], lo[:-1], hi[:-1]
    # A circle that passes the tests (r <= max_radius_m, RMS residual <= max_residual_m)
    # holds every point within r + sqrt(n) * RMS of its centre (no residual exceeds sqrt(n)
    # times the RMS), so a cluster wider than that on either axis (a wall, mostly) cannot
    # pass: only the others are fitted, the same answer at a fraction of the cost.
    reach = params.max_radius_m + np.sqrt(counts) * params.max_residual_m + 1e-9
    fit_it = (counts >= params.min_points) & ((hi - lo).max(axis=1) <= 2.0 * reach)
    if within is not None:
        # For the same reason a cluster none of whose points lies within r + reach of
        # (x, y) cannot hold an accepted centre within r of it: nor is it fitted.
        x, y, r = within
        gap = np.hypot(
            np.maximum(np.maximum(lo[:, 0] - x, x - hi[:, 0]), 0.0),
            np.maximum(np.maximum(lo[:, 1] - y, y - hi[:, 1]), 0.0),
        )
        fit_it &= gap <= r + reach
    found: list[TargetDetection] = []
    for g in np.flatnonzero(fit_it).tolist():
        if g == 0 and wraps:
            group = np.vstack([xy[starts[-1] :], xy[: ends[0]]])
        else:
            group = xy[starts[g] : ends[g]]
        fit = fit_circle(group)
        if fit is None:
            continue
        cx, cy, r, rms = fit
        if not (params.min_radius_m <= r <= params.max_radius_m) or rms > params.max_residual_m:
            continue
        # the visible arc faces the LiDAR: the centre is farther than the points
        if math.hypot(cx, cy) <= float(np.hypot(*group.T).mean()):
            continue
        if within is not None and math.hypot(cx - within[0], cy - within[1]) > within[2]:
            continue
        found.append(TargetDetection(scan.stamp_s, cx, cy, r, rms, int(group.shape[0])))
    return found


def detect_target(
    scan: LaserScan, params: TargetParams, previous: TargetDetection | None = None
) -> TargetDetection | None:
    """The round target in ``scan``: with a ``previous`` detection, the candidate nearest it
    within the association gate, or None (the track is kept, never handed to another round
    object such as a pillar: the follower reports the target lost after its timeout); without
    one, the nearest candidate."""
    if previous is not None:
        gate = (previous.x_m, previous.y_m, params.association_gate_m)
        near = detect_targets(scan, params, gate)
        if not near:
            return None
        return min(near, key=lambda d: math.hypot(d.x_m - previous.x_m, d.y_m - previous.y_m))
    found = detect_targets(scan, params)
    if not found:
        return None
    return min(found, key=lambda d: d.distance_m)


class Speed(Enum):
    """What the follower asks of the gait."""

    STOP = "stop"
    CREEP = "creep"
    BACK = "back"  # creep tail first, away from a target that came too near


@dataclass(frozen=True, slots=True)
class FollowOutput:
    """One follower step: heading error ``phi_rad`` (eq. 6, > 0 = target left), the
    steering value ``steering_rad`` (> 0 turns left), ``distance_m`` to the target's centre
    (nan if never seen), the ``speed`` command (``hold`` = pause the gait), ``lost`` and why,
    and ``speed_scale``, the fraction of the follow gait's wave speed to creep at (0 when
    not creeping)."""

    phi_rad: float
    steering_rad: float
    distance_m: float
    speed: Speed
    lost: bool
    reason: str
    detection: TargetDetection | None
    speed_scale: float = 0.0

    @property
    def hold(self) -> bool:
        return self.speed is Speed.STOP


class TargetFollower:
    """Follows a round target with the PD law at a stand-off distance; time passed in (s)."""

    def __init__(self, params: TargetParams, steering: SteeringParams | None = None) -> None:
        self.params = params
        self._pd = PdSteering(steering)
        self.reset(0.0)

    def reset(self, t_s: float) -> None:
        """Start a new follow at ``t_s``: no target yet (lost after the timeout)."""
        self._pd.reset()
        self._start_t_s = t_s
        self._last: TargetDetection | None = None
        self._last_seen_t_s: float | None = None
        self._speed = Speed.STOP
        self._integral = 0.0
        self._last_step_t_s: float | None = None

    def set_steering(self, steering: SteeringParams) -> None:
        self._pd.set_params(steering)

    def set_params(self, params: TargetParams) -> None:
        self.params = params

    @property
    def last_detection(self) -> TargetDetection | None:
        return self._last

    def observe(self, t_s: float, scan: LaserScan) -> TargetDetection | None:
        """Feed one scan (its laser frame is the head's); returns the detection, if any."""
        det = detect_target(scan, self.params, self._last)
        if det is not None:
            self._last = det
            self._last_seen_t_s = t_s
        return det

    def step(self, t_s: float, scan: LaserScan | None = None) -> FollowOutput:
        """One control tick; ``scan`` (optional) is observed first."""
        if scan is not None:
            self.observe(t_s, scan)
        missing = self._missing(t_s)
        if missing is not None:
            return missing
        p = self.params
        det = self._last
        assert det is not None  # seen implies a detection
        distance = det.distance_m
        err = distance - p.standoff_m
        last_t, self._last_step_t_s = self._last_step_t_s, t_s
        dt = 0.0 if last_t is None else min(max(t_s - last_t, 0.0), _MAX_STEP_S)
        self._switch_speed(err)
        scale = self._speed_scale(err, dt)
        phi = det.bearing_rad
        # steering while creeping, at any wave speed: a bend of the yaw joints turns the head
        # at once even with the wave at rest; none while paused or backing (the body lies flat,
        # or retraces its track)
        u = self._pd.step(t_s, phi) if self._speed is Speed.CREEP else self._pd.u_rad
        return FollowOutput(phi, u, distance, self._speed, False, "following", det, scale)

    def _missing(self, t_s: float) -> FollowOutput | None:
        """The output while no detection is recent enough (searching, then lost), else None."""
        p = self.params
        seen = self._last_seen_t_s
        if seen is not None and not t_s - seen > p.lost_timeout_s:
            return None
        if seen is None and not t_s - self._start_t_s > p.lost_timeout_s:
            return FollowOutput(0.0, 0.0, math.nan, Speed.STOP, False, "searching", None)
        self._speed = Speed.STOP
        self._integral = 0.0
        self._pd.reset()
        why = "target not seen" if seen is None else "target lost"
        reason = f"{why} for more than {p.lost_timeout_s:.1f} s"
        return FollowOutput(0.0, 0.0, math.nan, Speed.STOP, True, reason, None)

    def _switch_speed(self, err: float) -> None:
        """The speed command's hysteresis on the distance error ``err`` (m, > 0 = too far)."""
        p = self.params
        if self._speed is not Speed.BACK and err < -p.standoff_band_m:
            # the target came nearer: back away from it, or pause (the body lies flat)
            self._speed = Speed.BACK if p.back_away else Speed.STOP
            self._integral = 0.0  # it was not going our way
        elif err > p.standoff_band_m or (self._speed is Speed.BACK and err >= 0.0):
            self._speed = Speed.CREEP

    def _speed_scale(self, err: float, dt: float) -> float:
        """The fraction of the follow gait's wave speed for the current speed command: the PI
        law while creeping (integrated over ``dt`` s), proportional while backing, else 0."""
        p = self.params
        if self._speed is Speed.BACK:
            return min(1.0, -_BACK_GAIN * p.speed_kp_per_m * err)
        if self._speed is not Speed.CREEP:
            return 0.0
        raw = p.speed_kp_per_m * err + self._integral
        # anti-windup: no integration while the output is held at full speed with the
        # target still running away; at rest inside the stand-off the integral goes on
        # falling (the target stopped), or its stale value would hold the robot there
        if not (raw >= 1.0 and err > 0.0):
            ki = p.speed_ki_per_m_s * (p.speed_unwind if err < 0.0 else 1.0)
            self._integral = min(1.0, max(0.0, self._integral + ki * err * dt))
        return min(1.0, max(0.0, p.speed_kp_per_m * err + self._integral))
