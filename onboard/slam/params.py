"""Parameters of the grid SLAM, gathered in one frozen model.

Defaults follow the reference implementation (hector_slam's hector_mapping, DESIGN §6): 0.025 m
cells (hector_mapping's node default; its launch file uses 0.05 m, but at 0.05 m the matched
pose of the slowly creeping snake lags by about a centimetre, which the map accumulates: 16 cm
ATE over a 20 m pybullet run against 1.5 cm at 0.025 m, bench/slam_sim.py), three resolution
levels, 5 Gauss-Newton iterations on the finest level
and 3 on coarser ones plus one before the loop, rotation steps clamped to ±0.2 rad, log-odds
updates of p=0.4 (free) and p=0.9 (occupied), map updates after 0.4 m or 0.06 rad of motion,
points nearer than 0.4 m not matched (but mapped down to 0.2 m, the LiDAR's blind zone). The IMU
limit of 1.5° is the LiDAR's tolerance to tilt.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator


class SlamParams(BaseModel):
    """Everything the SLAM front-end can be tuned with; units are in the field names."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    # The map.
    map_resolution_m: float = Field(0.025, gt=0.0, le=1.0)
    map_size_m: tuple[float, float] = (50.0, 50.0)
    map_grows: bool = True
    map_max_size_m: float = Field(400.0, gt=0.0)
    map_growth_step_m: float = Field(10.0, gt=0.0)
    levels: int = Field(3, ge=1, le=6)

    # Occupancy updates (probabilities of the inverse sensor model).
    free_probability: float = Field(0.4, gt=0.0, lt=0.5)
    occupied_probability: float = Field(0.9, gt=0.5, lt=1.0)
    log_odds_limit: float = Field(8.0, gt=0.0)
    update_distance_m: float = Field(0.4, ge=0.0)
    update_angle_rad: float = Field(0.06, ge=0.0)

    # Scan points. Matching uses the end points farther than min_range_m (hector_mapping's
    # laser_min_dist); the map is updated with those farther than map_min_range_m, so that an
    # obstacle right in front of the robot (a start facing a wall, a tight door) is mapped and
    # planned round. Both are also cut at the scan's own range_min_m (the LiDAR's blind zone).
    # A robot whose own body can reach the scan plane needs map_min_range_m beyond it.
    min_range_m: float = Field(0.4, ge=0.0)
    map_min_range_m: float = Field(0.2, ge=0.0)
    min_points: int = Field(20, ge=3)

    # Gauss-Newton scan matching.
    iterations_fine: int = Field(5, ge=0, le=50)
    iterations_coarse: int = Field(3, ge=0, le=50)
    max_rotation_step_rad: float = Field(0.2, gt=0.0)
    convergence_translation_m: float = Field(1e-4, ge=0.0)
    convergence_rotation_rad: float = Field(1e-4, ge=0.0)
    # A direction of the pose is stepped along only where the scan constrains it as much as
    # this many end points on a wall edge would (H's eigenvalue, rotation as arc length at
    # the points' RMS range, times the cell size squared; onboard.slam.matcher). Below it the
    # direction is degenerate (a saturated, flat coarse wall) and the step along it is noise.
    min_constraint_points: float = Field(0.01, ge=0.0)

    # Match acceptance: a match is rejected when it moves the pose further than these from the
    # prediction, or when too few end points that land on known cells land near walls.
    # The snake creeps at a few cm/s, so between two scans (0.1 s) the gyro-seeded prediction
    # is off by millimetres: a match that moves it by decimetres is a bad scan (a rolled head
    # in a turn), not motion. Wheeled robots want more (slam-replay uses 0.5 m / 0.5 rad).
    max_correction_m: float = Field(0.15, gt=0.0)
    max_correction_rad: float = Field(0.3, gt=0.0)
    min_inlier_share: float = Field(0.5, ge=0.0, le=1.0)
    min_known_share: float = Field(0.3, ge=0.0, le=1.0)
    # After this many rejections in a row the inlier test relaxes to ``relaxed_inlier_share``,
    # so that a scene that changed (people, doors) cannot lock the SLAM out for good.
    max_consecutive_rejections: int = Field(6, ge=0)
    relaxed_inlier_share: float = Field(0.0, ge=0.0, le=1.0)

    # Motion prediction between scans.
    predict_velocity: bool = True
    max_speed_mps: float = Field(0.5, gt=0.0)
    max_yaw_rate_radps: float = Field(3.0, gt=0.0)
    # The last velocity is extrapolated only over gaps up to this long, and for at most this
    # long after the last accepted match (bad scans in between are dead-reckoned).
    max_prediction_gap_s: float = Field(0.5, gt=0.0)
    max_dead_reckoning_s: float = Field(1.0, ge=0.0)

    # IMU fusion.
    tilt_limit_deg: float = Field(1.5, gt=0.0, le=90.0)
    # Level each beam with the IMU's roll and pitch before matching, dropping floor hits
    # (onboard.slam.tilt); the LiDAR's optical centre is lidar_height_m above the floor.
    tilt_compensation: bool = True
    lidar_height_m: float = Field(0.15, gt=0.0, le=5.0)
    floor_margin_m: float = Field(0.04, ge=0.0)
    imu_max_gap_s: float = Field(0.5, gt=0.0)
    imu_history_s: float = Field(3.0, gt=0.0)

    # Uncertainty: the pose covariance is sigma² · H⁻¹ with sigma the residual spread, floored.
    covariance_floor_m2: float = Field(1e-6, gt=0.0)
    covariance_floor_rad2: float = Field(1e-6, gt=0.0)

    @model_validator(mode="after")
    def _check(self) -> SlamParams:
        w, h = self.map_size_m
        if not (w > 0.0 and h > 0.0 and math.isfinite(w) and math.isfinite(h)):
            raise ValueError("map_size_m must be two positive finite lengths")
        if max(w, h) > self.map_max_size_m:
            raise ValueError("map_size_m exceeds map_max_size_m")
        cells = (w / self.map_resolution_m) * (h / self.map_resolution_m)
        if cells > 4.0e8:
            raise ValueError("map_size_m / map_resolution_m gives an unreasonably large grid")
        return self

    @property
    def log_odds_free(self) -> float:
        """Log-odds added to a cell a beam passed through (negative)."""
        p = self.free_probability
        return math.log(p / (1.0 - p))

    @property
    def log_odds_occupied(self) -> float:
        """Log-odds added to the cell a beam ended in (positive)."""
        p = self.occupied_probability
        return math.log(p / (1.0 - p))

    @property
    def tilt_limit_rad(self) -> float:
        return math.radians(self.tilt_limit_deg)
