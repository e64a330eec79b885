"""An analytic 2D world for SLAM tests: segments and circles, exact ray casting, known poses.

Used by the SLAM tests and by bench/slam.py. Units are metres and radians in the world frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from onboard.datatypes import LaserScan, Pose2D

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True)
class World:
    """Walls as segments (k, 4: x0, y0, x1, y1) and pillars as circles (m, 3: cx, cy, radius)."""

    segments: FloatArray
    circles: FloatArray

    def cast(self, x: float, y: float, angles_world: FloatArray, max_range: float) -> FloatArray:
        """Distance along each world-frame ray from (x, y) to the nearest surface (inf if none)."""
        dx, dy = np.cos(angles_world)[:, None], np.sin(angles_world)[:, None]
        best = np.full(angles_world.shape[0], np.inf)
        if self.segments.size:
            s = self.segments
            ex, ey = (s[:, 2] - s[:, 0])[None, :], (s[:, 3] - s[:, 1])[None, :]
            wx, wy = (s[:, 0] - x)[None, :], (s[:, 1] - y)[None, :]
            den = dx * ey - dy * ex
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (wx * ey - wy * ex) / den
                u = (wx * dy - wy * dx) / den
            hit = (np.abs(den) > 1e-12) & (t > 1e-9) & (u >= 0.0) & (u <= 1.0)
            best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
        if self.circles.size:
            c = self.circles
            ox, oy = (x - c[:, 0])[None, :], (y - c[:, 1])[None, :]
            b = dx * ox + dy * oy
            disc = b * b - (ox * ox + oy * oy - c[:, 2][None, :] ** 2)
            with np.errstate(invalid="ignore"):
                t = -b - np.sqrt(disc)
            hit = (disc >= 0.0) & (t > 1e-9)
            best = np.minimum(best, np.where(hit, t, np.inf).min(axis=1))
        best[best >= max_range] = np.inf
        return best


def box(x0: float, y0: float, x1: float, y1: float) -> list[tuple[float, float, float, float]]:
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def office_world() -> World:
    """A 16 m × 12 m room with boxes, an inner wall with a door and round pillars."""
    segs = box(-4.0, -4.0, 12.0, 8.0)
    segs += box(1.0, 1.0, 2.0, 1.6)
    segs += box(6.0, 4.5, 7.5, 5.2)
    segs += box(9.5, -2.5, 10.3, -1.0)
    segs += [(4.0, -4.0, 4.0, -1.0), (4.0, 0.5, 4.0, 2.0), (-4.0, 5.0, -1.5, 5.0)]
    segs += [(8.0, 8.0, 9.5, 6.5), (-2.5, -4.0, -4.0, -2.5)]
    circles = [(3.0, 5.0, 0.25), (9.3, 1.5, 0.3), (-1.5, 2.5, 0.2), (10.5, 5.5, 0.35)]
    return World(np.array(segs, dtype=np.float64), np.array(circles, dtype=np.float64))


def loop_path(length_m: float, step_m: float) -> list[Pose2D]:
    """Laser poses every ``step_m`` along an ellipse through ``office_world``, heading along it.

    The ellipse (centre (4, 2) m, semi-axes 4.5 m and 2.2 m, about 21.7 m round) starts at its
    lowest point (4, -0.2) heading +x, passes the inner wall's door and goes on round (repeating)
    until ``length_m`` is covered.
    """
    cx, cy, a, b = 4.0, 2.0, 4.5, 2.2
    t = np.linspace(-math.pi / 2, 1.5 * math.pi, 20001)
    x, y = cx + a * np.cos(t), cy + b * np.sin(t)
    cum = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    loop_len = float(cum[-1])
    out: list[Pose2D] = []
    n = math.floor(length_m / step_m + 1e-9) + 1
    for k in range(n):
        s = (k * step_m) % loop_len
        tk = float(np.interp(s, cum, t))
        heading = math.atan2(b * math.cos(tk), -a * math.sin(tk))
        out.append(Pose2D(cx + a * math.cos(tk), cy + b * math.sin(tk), heading))
    return out


def make_scan(
    world: World,
    pose: Pose2D,
    stamp_s: float,
    rng: np.random.Generator,
    *,
    beams: int = 1600,
    noise_m: float = 0.01,
    range_max_m: float = 25.0,
) -> LaserScan:
    """A 360° scan from ``pose`` with Gaussian range noise; beams without a hit are nan."""
    angles = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    ranges = world.cast(pose.x_m, pose.y_m, angles + pose.yaw_rad, range_max_m)
    ranges = ranges + rng.normal(0.0, noise_m, beams)
    ranges[~np.isfinite(ranges)] = np.nan
    return LaserScan(stamp_s=stamp_s, angles_rad=angles, ranges_m=ranges, range_max_m=range_max_m)


def make_tilted_scan(
    world: World,
    pose: Pose2D,
    stamp_s: float,
    rng: np.random.Generator,
    *,
    roll_rad: float,
    pitch_rad: float,
    lidar_height_m: float = 0.15,
    beams: int = 1600,
    noise_m: float = 0.01,
    range_max_m: float = 25.0,
) -> LaserScan:
    """What a LiDAR tilted by (roll, pitch) measures among vertical walls over a flat floor:
    each beam leaves along Ry(pitch)·Rx(roll)·(cos a, sin a, 0) and ends on a wall or, when it
    points down, on the floor ``lidar_height_m`` below, whichever comes first."""
    a = np.linspace(-math.pi, math.pi, beams, endpoint=False)
    cr, sr, cp, sp = (
        math.cos(roll_rad),
        math.sin(roll_rad),
        math.cos(pitch_rad),
        math.sin(pitch_rad),
    )
    vx = cp * np.cos(a) + sp * sr * np.sin(a)
    vy = cr * np.sin(a)
    vz = -sp * np.cos(a) + cp * sr * np.sin(a)
    vh = np.hypot(vx, vy)
    wall = world.cast(pose.x_m, pose.y_m, np.arctan2(vy, vx) + pose.yaw_rad, range_max_m) / vh
    with np.errstate(divide="ignore"):
        floor = np.where(vz < 0.0, lidar_height_m / np.maximum(-vz, 1e-12), np.inf)
    ranges = np.minimum(wall, floor) + rng.normal(0.0, noise_m, beams)
    ranges[~np.isfinite(ranges) | (ranges >= range_max_m)] = np.nan
    return LaserScan(stamp_s=stamp_s, angles_rad=a, ranges_m=ranges, range_max_m=range_max_m)
