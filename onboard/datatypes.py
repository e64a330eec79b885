"""Small value types shared by the onboard core: poses, laser scans and IMU samples.

Frames and units (DESIGN §5): world frame x forward at start, y left, z up; yaw
counter-clockwise positive, radians. Times are seconds on the service's clock (the event
loop's clock, simulated or real), never wall-clock time.

The laser frame is the LiDAR's own: x along the head's axis (forward), y to the left, beam
angles counter-clockwise positive. The driver converts the RPLIDAR's clockwise angles into it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


def wrap_angle(angle_rad: float) -> float:
    """Wrap an angle into [-pi, pi)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A planar pose: position in metres, yaw in radians (counter-clockwise from world x)."""

    x_m: float
    y_m: float
    yaw_rad: float

    def compose(self, other: Pose2D) -> Pose2D:
        """This pose followed by ``other`` expressed in this pose's frame."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return Pose2D(
            self.x_m + c * other.x_m - s * other.y_m,
            self.y_m + s * other.x_m + c * other.y_m,
            wrap_angle(self.yaw_rad + other.yaw_rad),
        )

    def inverse(self) -> Pose2D:
        """The pose that composes with this one to the identity."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        return Pose2D(
            -c * self.x_m - s * self.y_m,
            s * self.x_m - c * self.y_m,
            wrap_angle(-self.yaw_rad),
        )

    def distance_to(self, other: Pose2D) -> float:
        """Euclidean distance between the two positions, metres."""
        return math.hypot(other.x_m - self.x_m, other.y_m - self.y_m)


@dataclass(frozen=True, slots=True)
class LaserScan:
    """One LiDAR revolution in the laser frame.

    ``angles_rad`` counter-clockwise from the laser's x axis; ``ranges_m`` the measured
    distances (``nan`` or ``inf`` where the beam returned nothing); ``quality`` the device's
    quality value per beam (0 = no return), optional; ``point_times_s`` the service-clock time
    at which each beam was measured, optional (used to undo motion distortion);
    ``stamp_s`` the time of the revolution's last beam. ``range_max_m`` is the device's range.
    """

    stamp_s: float
    angles_rad: FloatArray
    ranges_m: FloatArray
    range_min_m: float = 0.2
    range_max_m: float = 25.0
    quality: npt.NDArray[np.uint8] | None = None
    point_times_s: FloatArray | None = None

    def __post_init__(self) -> None:
        if self.angles_rad.shape != self.ranges_m.shape or self.angles_rad.ndim != 1:
            raise ValueError("angles_rad and ranges_m must be 1-D arrays of the same length")
        if self.point_times_s is not None and self.point_times_s.shape != self.ranges_m.shape:
            raise ValueError("point_times_s must have one entry per beam")
        if self.quality is not None and self.quality.shape != self.ranges_m.shape:
            raise ValueError("quality must have one entry per beam")

    @property
    def beam_count(self) -> int:
        return int(self.ranges_m.shape[0])

    def valid_mask(self) -> npt.NDArray[np.bool_]:
        """Beams with a finite range inside [range_min_m, range_max_m)."""
        r = self.ranges_m
        with np.errstate(invalid="ignore"):
            return np.isfinite(r) & (r >= self.range_min_m) & (r < self.range_max_m)


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One IMU reading of the head.

    Orientation as roll, pitch, yaw in radians (ZYX Euler angles of the head link in the
    world frame; yaw counter-clockwise positive), angular rate in rad/s and acceleration in
    m/s² in the IMU's body frame (x forward, y left, z up).
    """

    stamp_s: float
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rate_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_mps2: tuple[float, float, float] = (0.0, 0.0, 9.80665)


@dataclass(frozen=True, slots=True)
class JointReading:
    """Joint angles measured by the FPGA, radians, joint 1 (the neck) first."""

    stamp_s: float
    angles_rad: tuple[float, ...]
    status: int = 0
    faults: int = 0
    battery_v: float = math.nan
    extra: dict[str, float] = field(default_factory=dict)


# Cell values of an occupancy view, as in ROS's nav_msgs/OccupancyGrid.
CELL_UNKNOWN = -1
CELL_FREE = 0
CELL_OCCUPIED = 100


@dataclass(frozen=True, slots=True, eq=False)
class MapChanges:
    """Where a map changed, as of one view: the map version at which each block last changed.

    ``block_version`` is indexed ``[by, bx]``; block ``(bx, by)`` covers the view's cells
    ``[by * block_cells, (by + 1) * block_cells)`` × ``[bx * block_cells, (bx + 1) * block_cells)``
    (the view's shape is a multiple of ``block_cells``). ``source`` names the map the versions
    count on: versions of two different maps (a SLAM restarted, a map loaded elsewhere) are
    not comparable.
    """

    block_version: npt.NDArray[np.int64]
    block_cells: int
    source: object

    def blocks_since(self, version: int) -> tuple[npt.NDArray[np.intp], npt.NDArray[np.intp]]:
        """(rows, columns) of the blocks changed after ``version``."""
        by, bx = np.nonzero(self.block_version > version)
        return by, bx


@dataclass(frozen=True, slots=True)
class OccupancyView:
    """A read-only snapshot of the map for the planner and the uplink.

    ``cells`` is an int8 array indexed ``[iy, ix]`` holding ``CELL_UNKNOWN``, ``CELL_FREE`` or
    ``CELL_OCCUPIED``; cell ``[0, 0]`` has its lower-left corner at world
    ``(origin_x_m, origin_y_m)``; rows go up in world y, columns in world x (so a PGM image is
    this array flipped upside down). ``version`` increases whenever the map changes.
    ``changes`` (the SLAM's views carry it; None: not known) says which blocks of cells changed
    after any earlier version, so that a consumer of successive views can update what it built
    from the last one over the changed region only.
    """

    cells: npt.NDArray[np.int8]
    resolution_m: float
    origin_x_m: float = 0.0
    origin_y_m: float = 0.0
    version: int = 0
    changes: MapChanges | None = field(default=None, compare=False, repr=False)

    def __post_init__(self) -> None:
        if self.cells.ndim != 2:
            raise ValueError("cells must be a 2-D array")
        if not self.resolution_m > 0.0:
            raise ValueError("resolution_m must be positive")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, columns) = (cells along y, cells along x)."""
        return (int(self.cells.shape[0]), int(self.cells.shape[1]))

    def world_to_cell(self, x_m: float, y_m: float) -> tuple[int, int]:
        """The (ix, iy) cell holding a world point; may lie outside the grid."""
        ix = math.floor((x_m - self.origin_x_m) / self.resolution_m)
        iy = math.floor((y_m - self.origin_y_m) / self.resolution_m)
        return ix, iy

    def cell_center(self, ix: int, iy: int) -> tuple[float, float]:
        """World coordinates of a cell's centre, metres."""
        return (
            self.origin_x_m + (ix + 0.5) * self.resolution_m,
            self.origin_y_m + (iy + 0.5) * self.resolution_m,
        )

    def contains(self, x_m: float, y_m: float) -> bool:
        ix, iy = self.world_to_cell(x_m, y_m)
        rows, cols = self.shape
        return 0 <= ix < cols and 0 <= iy < rows

    def occupied(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.cells == CELL_OCCUPIED)

    def unknown(self) -> npt.NDArray[np.bool_]:
        return np.asarray(self.cells == CELL_UNKNOWN)


@dataclass(frozen=True, slots=True)
class Path:
    """A planned path in the world frame.

    ``waypoints`` (N × 2, metres) are the planner's corners from start to goal; ``curve``
    (M × 2, metres) is the smooth curve the tracker follows, sampled densely (spacing of a few
    centimetres) from the start to the goal; ``curvature_per_m`` (M,) its signed curvature at
    each sample (positive = turning left), or ``None`` for a plain polyline.
    """

    waypoints: FloatArray
    curve: FloatArray
    curvature_per_m: FloatArray | None = None

    def __post_init__(self) -> None:
        for name in ("waypoints", "curve"):
            arr = getattr(self, name)
            if arr.ndim != 2 or arr.shape[1] != 2 or arr.shape[0] < 2:
                raise ValueError(f"{name} must be an (N, 2) array with N >= 2")
        if self.curvature_per_m is not None and self.curvature_per_m.shape != (
            self.curve.shape[0],
        ):
            raise ValueError("curvature_per_m must have one entry per curve sample")

    @property
    def goal(self) -> tuple[float, float]:
        return float(self.curve[-1, 0]), float(self.curve[-1, 1])

    def length_m(self) -> float:
        """Length of the smooth curve, metres."""
        return float(np.sum(np.hypot(*np.diff(self.curve, axis=0).T)))

    @staticmethod
    def polyline(points: FloatArray) -> Path:
        """A path whose curve is the waypoint polyline itself (no smoothing)."""
        pts = np.asarray(points, dtype=np.float64)
        return Path(waypoints=pts, curve=pts)
