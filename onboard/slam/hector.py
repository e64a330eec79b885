"""The SLAM front-end: Hector-style scan-to-map matching fused with the IMU (DESIGN §6).

Per scan (Bao et al. 2024 §3.1; Kohlbrecher et al. 2011):

1. predict the laser pose from the previous one: the gyro's yaw change over the interval (or
   the yaw rate of the last matches) and the last velocity, or a motion prior the caller gives
   (wheel odometry in log replay);
2. take the end points of the valid beams farther than ``map_min_range_m``; if the beams
   carry times, undo the motion distortion of the revolution (:mod:`onboard.slam.deskew`);
3. match those farther than ``min_range_m`` against the map coarse to fine by Gauss-Newton
   (:mod:`onboard.slam.matcher`) and accept the result unless it jumps too far from the
   prediction or its end points miss the known walls;
4. update the map with them all (every level, Bresenham rays; an obstacle nearer than
   ``min_range_m`` must still reach the planner) only if the match was accepted, the head was
   level within ``tilt_limit_deg`` during the scan, the map is not fixed (localisation only),
   and the laser moved ``update_distance_m`` or turned ``update_angle_rad`` since the last
   update (or it is the first scan).

Pure and synchronous: no I/O and no clock, every time comes in with the data. The service calls
:meth:`HectorSlam.process_scan` from one worker thread; the heavy parts are numpy array
operations, so the GIL is released inside them and the control loop keeps running.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from onboard.datatypes import FloatArray, ImuSample, LaserScan, OccupancyView, Pose2D, wrap_angle
from onboard.slam.deskew import deskew_points
from onboard.slam.imu import ImuTrack
from onboard.slam.matcher import LevelResult, match_scan
from onboard.slam.multimap import ChangedBlocks, MapTile, MultiLevelMap
from onboard.slam.params import SlamParams
from onboard.slam.tilt import level_points

ORIGIN = Pose2D(0.0, 0.0, 0.0)
"""The default initial pose: the map frame is the world frame."""

_Mask = npt.NDArray[np.bool_]


def _no_covariance() -> FloatArray:
    return np.diag([1e6, 1e6, 1e6])


@dataclass(frozen=True, slots=True)
class SlamUpdate:
    """The outcome of one scan.

    ``pose`` is the laser's pose in the world (= map) frame at the scan's stamp; ``covariance``
    its 3 × 3 covariance over (x_m, y_m, yaw_rad) in m², m·rad, rad²; ``map_updated`` whether the
    scan was written into the map; ``gated`` whether the head's tilt kept it out of the map;
    ``match_ok`` whether ``pose`` comes from an accepted scan match (True also for the scan that
    starts the map); ``reason`` says why a match was rejected or the map not updated ("" when
    neither needs explaining); ``points_used`` the end points matched; ``inlier_share`` the share
    of end points on known cells that landed near walls; ``map_version`` the map's version after
    this scan.
    """

    stamp_s: float
    pose: Pose2D
    covariance: FloatArray = field(default_factory=_no_covariance)
    map_updated: bool = False
    gated: bool = False
    match_ok: bool = False
    reason: str = ""
    points_used: int = 0
    inlier_share: float = math.nan
    map_version: int = 0


def _scan_stamp(stamp: float, times: FloatArray | None) -> float:
    """The scan's time: its latest beam's. A last beam stamped early (an angle that wrapped past
    360°) must not move the whole scan back in time."""
    if times is not None and times.size and math.isfinite(stamp):
        return max(stamp, float(times.max()))
    return stamp


def _selected(points: FloatArray, mask: _Mask | None) -> FloatArray:
    """The points ``mask`` keeps (all of them for None)."""
    return points if mask is None else points[mask]


class HectorSlam:
    """Grid SLAM with one laser and an optional IMU; see the module docstring."""

    def __init__(self, params: SlamParams, initial_pose: Pose2D = ORIGIN) -> None:
        if not all(math.isfinite(v) for v in (initial_pose.x_m, initial_pose.y_m)):
            raise ValueError("initial_pose must be finite")
        if not math.isfinite(initial_pose.yaw_rad):
            raise ValueError("initial_pose must be finite")
        self.params = params
        self._map = MultiLevelMap(params, initial_pose.x_m, initial_pose.y_m)
        self._pose = Pose2D(initial_pose.x_m, initial_pose.y_m, wrap_angle(initial_pose.yaw_rad))
        self._cov = np.diag([params.covariance_floor_m2] * 2 + [params.covariance_floor_rad2])
        self._imu = ImuTrack(params.imu_history_s, params.imu_max_gap_s)
        self._stamp: float | None = None
        self._matched_stamp: float | None = None
        self._rejections = 0
        self._velocity = (0.0, 0.0)
        self._yaw_rate = 0.0
        # (stamp, pose) of the last accepted match of plausible motion: the motion reference.
        self._motion_ref: tuple[float, Pose2D] | None = None
        self._last_update_pose: Pose2D | None = None
        self._localisation_only = False

    # ----- construction from a map ---------------------------------------------------------

    @classmethod
    def from_map(
        cls,
        view: OccupancyView,
        params: SlamParams,
        initial_pose: Pose2D,
        localisation_only: bool = True,
    ) -> HectorSlam:
        """A SLAM that starts from a loaded map (by default matching only, never updating it).

        ``params.map_resolution_m`` is replaced by the map's resolution.
        """
        if abs(view.resolution_m - params.map_resolution_m) > 1e-12:
            params = params.model_copy(update={"map_resolution_m": view.resolution_m})
            params = SlamParams.model_validate(params.model_dump())
        slam = cls(params, initial_pose)
        slam.set_localisation_only(view, enabled=localisation_only)
        return slam

    def set_localisation_only(
        self, view: OccupancyView | None = None, enabled: bool = True
    ) -> None:
        """Fix the map (load ``view`` first if given): scans are matched but never integrated."""
        if view is not None:
            self._map.load_classes(view, self.params.log_odds_occupied)
            self._last_update_pose = self._pose
        self._localisation_only = enabled

    # ----- read-only state -----------------------------------------------------------------

    @property
    def pose(self) -> Pose2D:
        """The laser's latest pose in the world frame."""
        return self._pose

    @property
    def covariance(self) -> FloatArray:
        return self._cov.copy()

    @property
    def localisation_only(self) -> bool:
        return self._localisation_only

    @property
    def map_version(self) -> int:
        return self._map.version

    def occupancy_view(self, resolution_m: float | None = None) -> OccupancyView:
        """The map as occupied / free / unknown cells, at the finest resolution or a multiple."""
        return self._map.view(resolution_m)

    def changed_tiles(self, since_version: int, tile_cells: int = 64) -> list[MapTile]:
        """Tiles of the finest map changed after ``since_version`` (see :class:`MapTile`)."""
        return self._map.changed_tiles(since_version, tile_cells)

    def changed_blocks(self, since_version: int) -> ChangedBlocks:
        """The map's blocks changed after ``since_version`` (see :class:`ChangedBlocks`)."""
        return self._map.changed_blocks(since_version)

    def occupancy_probability(self, level: int = 0) -> FloatArray:
        """A copy of one level's occupancy probabilities (``[iy, ix]``, 0.5 = unknown)."""
        return self._map.levels[level].prob.astype(np.float64)

    @property
    def map_bytes(self) -> int:
        """Bytes of the map's tile storage in use."""
        return self._map.nbytes

    # ----- inputs --------------------------------------------------------------------------

    def add_imu(self, sample: ImuSample) -> None:
        """Feed one IMU sample (any rate; samples out of order or malformed are ignored)."""
        self._imu.add(sample)

    def process_scan(self, scan: LaserScan, motion_prior: Pose2D | None = None) -> SlamUpdate:
        """Match one scan, maybe update the map, and return the new pose.

        ``motion_prior``, if given, is the laser's motion since the previous scan in the previous
        laser frame (e.g. from wheel odometry); it replaces the gyro and velocity prediction.
        """
        p = self.params
        points, times, matchable, mapped = self._scan_points(scan)
        stamp = _scan_stamp(float(scan.stamp_s), times)
        if not math.isfinite(stamp) or (self._stamp is not None and stamp < self._stamp):
            return self._reject(stamp, "scan stamp not finite or earlier than the last one")
        dt = 0.0 if self._stamp is None else stamp - self._stamp
        predicted = self._predict(stamp, dt, motion_prior)
        if p.tilt_compensation and points.shape[0]:
            points, times, matchable, mapped = self._level(points, times, matchable, mapped, stamp)
        matched = points.shape[0] if matchable is None else int(np.count_nonzero(matchable))
        if matched < p.min_points:
            return self._dead_reckon(stamp, predicted, f"too few points ({matched})")
        if times is not None:
            points = self._deskew(points, times, stamp, predicted)
        tilt = self._imu.max_tilt(float(times.min()) if times is not None else stamp, stamp)
        gated = tilt is not None and tilt > p.tilt_limit_rad
        self._grow_for(points, predicted)

        if self._map.is_empty:
            pose, cov, inlier = predicted, self._cov, math.nan
        else:
            outcome = self._match(_selected(points, matchable), predicted)
            if isinstance(outcome, str):
                return self._dead_reckon(stamp, predicted, outcome, matched, gated)
            pose, cov, inlier = outcome

        self._accept(stamp, pose, cov)
        updated, reason = self._update_map(_selected(points, mapped), pose, tilt if gated else None)
        return SlamUpdate(
            stamp_s=stamp,
            pose=pose,
            covariance=cov.copy(),
            map_updated=updated,
            gated=gated,
            match_ok=True,
            reason=reason,
            points_used=matched,
            inlier_share=inlier,
            map_version=self._map.version,
        )

    def _update_map(
        self, points: FloatArray, pose: Pose2D, gated_tilt: float | None
    ) -> tuple[bool, str]:
        """Write the scan into the map unless the head was tilted (``gated_tilt``, rad), the
        map is fixed or the laser has not moved enough; (whether it was written, why not)."""
        if gated_tilt is not None:
            return False, f"head tilted {math.degrees(gated_tilt or 0.0):.1f} deg: map not updated"
        if self._localisation_only or not self._due_for_update(pose):
            return False, ""
        if not self._integrate(points, pose):
            return False, "scan outside the map's maximum size: map not updated"
        return True, ""

    def _level(
        self,
        points: FloatArray,
        times: FloatArray | None,
        matchable: _Mask | None,
        mapped: _Mask | None,
        stamp: float,
    ) -> tuple[FloatArray, FloatArray | None, _Mask | None, _Mask | None]:
        """The end points levelled with the IMU's roll and pitch at each beam's time (floor
        hits dropped, with their times and flags), or as they are without an attitude."""
        p = self.params
        beam_times = times if times is not None else np.full(points.shape[0], stamp)
        attitude = self._imu.attitude_at(beam_times)
        if attitude is None:
            return points, times, matchable, mapped
        points, keep = level_points(
            points,
            *attitude,
            lidar_height_m=p.lidar_height_m,
            floor_margin_m=p.floor_margin_m,
        )
        return (
            points,
            None if times is None else times[keep],
            None if matchable is None else matchable[keep],
            None if mapped is None else mapped[keep],
        )

    def _grow_for(self, points: FloatArray, predicted: Pose2D) -> None:
        """Grow the map (if allowed) to hold the scan at the predicted pose, with a margin for
        the match's correction."""
        world = self._to_world(points, predicted)
        margin = 1.0 + self.params.max_correction_m
        self._map.ensure_contains(
            float(min(world[:, 0].min(), predicted.x_m)) - margin,
            float(min(world[:, 1].min(), predicted.y_m)) - margin,
            float(max(world[:, 0].max(), predicted.x_m)) + margin,
            float(max(world[:, 1].max(), predicted.y_m)) + margin,
        )

    def _integrate(self, points: FloatArray, pose: Pose2D) -> bool:
        """Write the laser-frame end points into the map from ``pose``; False when the laser
        or every end point lies outside the map's maximum size."""
        world = self._to_world(points, pose)
        inside = self._map.contains_mask(world)
        if not (self._map.contains_mask(np.array([[pose.x_m, pose.y_m]]))[0] and inside.any()):
            return False
        self._map.integrate((pose.x_m, pose.y_m), world[inside])
        self._last_update_pose = pose
        return True

    # ----- steps ---------------------------------------------------------------------------

    def _predict(self, stamp: float, dt: float, prior: Pose2D | None) -> Pose2D:
        p = self.params
        last = self._pose
        if prior is not None and all(
            math.isfinite(v) for v in (prior.x_m, prior.y_m, prior.yaw_rad)
        ):
            return last.compose(prior)
        dyaw: float | None = None
        if self._stamp is not None:
            dyaw = self._imu.yaw_change(self._stamp, stamp)
        extrapolate = p.predict_velocity and self._velocity_fresh(stamp)
        if dyaw is None:
            dyaw = self._yaw_rate * dt if extrapolate else 0.0
        vx, vy = self._velocity if extrapolate else (0.0, 0.0)
        return Pose2D(last.x_m + vx * dt, last.y_m + vy * dt, wrap_angle(last.yaw_rad + dyaw))

    def _scan_points(
        self, scan: LaserScan
    ) -> tuple[FloatArray, FloatArray | None, _Mask | None, _Mask | None]:
        """Laser-frame end points (n, 2) of the usable beams (for the map or the match),
        their times if known, which of them are far enough to match and which to map (None:
        all of them)."""
        p = self.params
        r = np.asarray(scan.ranges_m, dtype=np.float64)
        a = np.asarray(scan.angles_rad, dtype=np.float64)
        match_min = max(p.min_range_m, scan.range_min_m)
        map_min = max(p.map_min_range_m, scan.range_min_m)
        with np.errstate(invalid="ignore"):
            ok = (
                np.isfinite(r)
                & np.isfinite(a)
                & (r >= min(match_min, map_min))
                & (r < scan.range_max_m)
            )
        times: FloatArray | None = None
        if scan.point_times_s is not None:
            t = np.asarray(scan.point_times_s, dtype=np.float64)
            ok &= np.isfinite(t)
            times = t[ok]
            if times.size and (
                times.max() > scan.stamp_s + 1.0 or times.min() < scan.stamp_s - 1.0
            ):
                times = None  # implausible beam times: ignore them rather than distort the scan
        r, a = r[ok], a[ok]
        pts = np.empty((r.shape[0], 2), dtype=np.float64)
        pts[:, 0] = r * np.cos(a)
        pts[:, 1] = r * np.sin(a)
        matchable = None if match_min <= map_min else r >= match_min
        mapped = None if map_min <= match_min else r >= map_min
        return pts, times, matchable, mapped

    def _deskew(
        self, points: FloatArray, times: FloatArray, stamp: float, predicted: Pose2D
    ) -> FloatArray:
        dt = times - stamp
        offsets = self._imu.yaw_offsets(times, stamp)
        extrapolate = self.params.predict_velocity and self._velocity_fresh(stamp)
        if offsets is None:
            offsets = self._yaw_rate * dt if extrapolate else np.zeros_like(dt)
        vx, vy = self._velocity if extrapolate else (0.0, 0.0)
        c, s = math.cos(predicted.yaw_rad), math.sin(predicted.yaw_rad)
        v_laser = (c * vx + s * vy, -s * vx + c * vy)
        return deskew_points(points, dt, offsets, v_laser)

    def _velocity_fresh(self, stamp: float) -> bool:
        p = self.params
        if self._stamp is None or self._matched_stamp is None:
            return False
        return (
            stamp - self._stamp <= p.max_prediction_gap_s
            and stamp - self._matched_stamp <= p.max_dead_reckoning_s
        )

    @staticmethod
    def _to_world(points: FloatArray, pose: Pose2D) -> FloatArray:
        c, s = math.cos(pose.yaw_rad), math.sin(pose.yaw_rad)
        out = np.empty_like(points)
        out[:, 0] = c * points[:, 0] - s * points[:, 1] + pose.x_m
        out[:, 1] = s * points[:, 0] + c * points[:, 1] + pose.y_m
        return out

    def _match(
        self, points: FloatArray, predicted: Pose2D
    ) -> tuple[Pose2D, FloatArray, float] | str:
        """The matched pose, its covariance and inlier share; or why the match is rejected."""
        p = self.params
        levels = self._map.levels
        result = match_scan(
            levels,
            [points] * len(levels),
            np.array([predicted.x_m, predicted.y_m, predicted.yaw_rad]),
            iterations_fine=p.iterations_fine,
            iterations_coarse=p.iterations_coarse,
            max_rotation_step_rad=p.max_rotation_step_rad,
            converge_m=p.convergence_translation_m,
            converge_rad=p.convergence_rotation_rad,
            min_constraint_points=p.min_constraint_points,
        )
        if not np.all(np.isfinite(result.pose)):
            return "scan match diverged"
        pose = Pose2D(float(result.pose[0]), float(result.pose[1]), float(result.pose[2]))
        jump = predicted.distance_to(pose)
        turn = abs(wrap_angle(pose.yaw_rad - predicted.yaw_rad))
        if jump > p.max_correction_m or turn > p.max_correction_rad:
            return f"scan match moved {jump:.2f} m / {math.degrees(turn):.0f} deg from prediction"
        known, inlier = self._inliers(points, pose)
        relaxed = self._rejections >= p.max_consecutive_rejections
        needed = p.relaxed_inlier_share if relaxed else p.min_inlier_share
        if known >= p.min_known_share and inlier < needed:
            return f"scan does not fit the map ({100 * inlier:.0f}% of known end points on walls)"
        return pose, self._covariance(result, points.shape[0]), inlier

    def _inliers(self, points: FloatArray, pose: Pose2D) -> tuple[float, float]:
        """(share of end points on known cells, share of those within a cell of a wall)."""
        g = self._map.fine
        world = self._to_world(points, pose)
        ix = np.floor((world[:, 0] - g.origin_x_m) / g.resolution_m).astype(np.intp)
        iy = np.floor((world[:, 1] - g.origin_y_m) / g.resolution_m).astype(np.intp)
        inside = (ix >= 1) & (ix < g.width - 1) & (iy >= 1) & (iy < g.height - 1)
        ix, iy = ix[inside], iy[inside]
        known = g.codes_at(ix, iy) != 0  # code 0 is log-odds 0 (unknown)
        n_known = int(np.count_nonzero(known))
        if n_known == 0:
            return 0.0, math.nan
        ix, iy = ix[known], iy[known]
        near = np.zeros(ix.shape[0], dtype=bool)
        for dx, dy in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
            near |= g.log_odds_at(ix + dx, iy + dy) > 0.0
        return n_known / points.shape[0], float(np.count_nonzero(near)) / n_known

    def _covariance(self, result: LevelResult, n: int) -> FloatArray:
        """σ²·H⁻¹ with σ² the mean squared residual (as hector, the inverse Hessian scaled)."""
        p = self.params
        sigma2 = result.residual_sq_sum / max(1, result.points_inside - 3)
        try:
            cov: FloatArray = np.linalg.inv(result.hessian) * max(sigma2, 1e-6)
        except np.linalg.LinAlgError:
            return _no_covariance()
        if not np.all(np.isfinite(cov)):
            return _no_covariance()
        cov = 0.5 * (cov + cov.T)
        floor = np.array([p.covariance_floor_m2, p.covariance_floor_m2, p.covariance_floor_rad2])
        cov[np.diag_indices(3)] = np.maximum(np.diag(cov), floor)
        return cov

    def _due_for_update(self, pose: Pose2D) -> bool:
        last = self._last_update_pose
        if last is None or self._map.is_empty:
            return True
        p = self.params
        return (
            last.distance_to(pose) >= p.update_distance_m
            or abs(wrap_angle(pose.yaw_rad - last.yaw_rad)) >= p.update_angle_rad
        )

    def _accept(self, stamp: float, pose: Pose2D, cov: FloatArray) -> None:
        """Take a matched pose. The velocity and yaw rate the next prediction extrapolates are
        the motion since the last accepted match whose motion was plausible: a match that
        implies more than ``max_speed_mps`` (a bad match, or the jump back after dead
        reckoning) moves the pose but neither the motion estimate nor its reference. (Taken as
        motion, one tilted scan matched 0.14 m off was 1.4 m/s, clamped to 0.5 m/s: every later
        prediction ran ahead of the robot, too far to match, and the SLAM dead-reckoned away;
        tests/simbackend/test_slam_eval.py.) In the common case the reference is the previous
        scan."""
        p = self.params
        ref = self._motion_ref
        span = stamp - ref[0] if ref is not None else 0.0
        if ref is None:
            self._motion_ref = (stamp, pose)
        elif span > 0.0:
            vx = (pose.x_m - ref[1].x_m) / span
            vy = (pose.y_m - ref[1].y_m) / span
            if math.hypot(vx, vy) <= p.max_speed_mps:
                self._velocity = (vx, vy)
                rate = wrap_angle(pose.yaw_rad - ref[1].yaw_rad) / span
                self._yaw_rate = max(-p.max_yaw_rate_radps, min(p.max_yaw_rate_radps, rate))
                self._motion_ref = (stamp, pose)
        self._pose = pose
        self._cov = cov
        self._stamp = stamp
        self._matched_stamp = stamp
        self._rejections = 0

    def _dead_reckon(
        self, stamp: float, predicted: Pose2D, reason: str, points: int = 0, gated: bool = False
    ) -> SlamUpdate:
        """Take the prediction without a match (the velocity is kept for a short while)."""
        self._pose = predicted
        self._stamp = stamp
        self._rejections += 1
        grown = self._cov + np.diag([1e-4, 1e-4, 1e-4])
        self._cov = grown
        return SlamUpdate(
            stamp_s=stamp,
            pose=predicted,
            covariance=grown.copy(),
            gated=gated,
            match_ok=False,
            reason=reason,
            points_used=points,
            map_version=self._map.version,
        )

    def _reject(self, stamp: float, reason: str) -> SlamUpdate:
        return SlamUpdate(
            stamp_s=stamp,
            pose=self._pose,
            covariance=self._cov.copy(),
            match_ok=False,
            reason=reason,
            map_version=self._map.version,
        )
