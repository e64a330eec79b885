"""The figures a simulated mission is judged by, computed from ground truth.

Pure numpy, no pybullet: the recorder in :mod:`simbackend.mission` collects samples, these
functions turn them into the report's numbers.

- Cross-track error (the paper's Fig. 10): the distance from the true head position to the
  path being tracked, counted for each goal from the first moment the head comes within
  ``converge_m`` (5 cm) of its path until arrival, while the robot steers on its own SLAM pose.
- SLAM absolute trajectory error: the distance between the SLAM's laser pose and the true one
  at the time of each scan. The map frame is the world frame (the SLAM starts at the true start
  pose), so no alignment is fitted: an offset is an error.
- Head pitch: |pitch| of the head link over the run, degrees.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

FloatArray = npt.NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Polyline:
    """A polyline (M × 2, M ≥ 1, metres) with its segments (start ``a``, direction ``ab``, each
    coordinate as its own contiguous array, and squared length) computed once, for measuring
    many points against the same path."""

    points: FloatArray
    a_x: FloatArray
    a_y: FloatArray
    ab_x: FloatArray
    ab_y: FloatArray
    squared_lengths: FloatArray

    @staticmethod
    def of(polyline: FloatArray) -> Polyline:
        line = np.asarray(polyline, dtype=np.float64).reshape(-1, 2)
        a = line[:-1]
        ab = line[1:] - a
        denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
        col = np.ascontiguousarray
        return Polyline(line, col(a[:, 0]), col(a[:, 1]), col(ab[:, 0]), col(ab[:, 1]), denom)

    def distance(self, points: FloatArray) -> FloatArray:
        """Distance (m) from each point (N × 2) to the polyline."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        if self.points.shape[0] == 1:
            return np.asarray(np.hypot(*(pts - self.points[0]).T), dtype=np.float64)
        if pts.shape[0] == 1:  # the recorder's case, with scalars (no broadcasting)
            return np.array([self.nearest(float(pts[0, 0]), float(pts[0, 1]))])
        best = np.full(pts.shape[0], np.inf)
        # chunk over points so a long run against a dense curve stays small in memory
        for start in range(0, pts.shape[0], 512):
            px = pts[start : start + 512, 0:1]
            py = pts[start : start + 512, 1:2]
            t = (px - self.a_x) * self.ab_x
            t += (py - self.a_y) * self.ab_y
            t /= self.squared_lengths
            np.clip(t, 0.0, 1.0, out=t)
            ex = px - (self.a_x + t * self.ab_x)
            ey = py - (self.a_y + t * self.ab_y)
            best[start : start + 512] = np.hypot(ex, ey).min(axis=1)
        return best

    def nearest(self, x: float, y: float) -> float:
        """Distance (m) from the point (x, y) to the polyline (:meth:`distance` of one point)."""
        if self.points.shape[0] == 1:
            return float(np.hypot(x - self.points[0, 0], y - self.points[0, 1]))
        t = (x - self.a_x) * self.ab_x
        t += (y - self.a_y) * self.ab_y
        t /= self.squared_lengths
        np.clip(t, 0.0, 1.0, out=t)
        ex = x - (self.a_x + t * self.ab_x)
        ey = y - (self.a_y + t * self.ab_y)
        return float(np.hypot(ex, ey).min())


def point_to_polyline_distance(points: FloatArray, polyline: FloatArray) -> FloatArray:
    """Distance (m) from each point (N × 2) to the polyline (M × 2, M ≥ 1)."""
    return Polyline.of(polyline).distance(points)


@dataclass(frozen=True, slots=True)
class Summary:
    """mean / p95 / max of a sample, in the sample's unit; zeros with n = 0 when empty."""

    mean: float
    p95: float
    max: float
    n: int

    @staticmethod
    def of(values: FloatArray) -> Summary:
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return Summary(0.0, 0.0, 0.0, 0)
        return Summary(float(v.mean()), float(np.percentile(v, 95)), float(v.max()), int(v.size))

    def as_dict(self) -> dict[str, float]:
        return {"mean": self.mean, "p95": self.p95, "max": self.max}


@dataclass(slots=True)
class TrackingRecorder:
    """Collects (time, true head xy, path id) while tracking and measures cross-track error.

    ``leg`` numbers the goal being driven to; a new path with the same leg (a replan) does
    not restart the convergence wait.
    """

    converge_m: float = 0.05
    times_s: list[float] = field(default_factory=list)
    errors_m: list[float] = field(default_factory=list)
    legs: list[int] = field(default_factory=list)
    _converged: set[int] = field(default_factory=set)
    _last: tuple[FloatArray, Polyline] | None = None  # the curve of the last sample, prepared

    def add(self, t_s: float, leg: int, head_xy: tuple[float, float], curve: FloatArray) -> None:
        # the recorder samples the same path object at every tick until a replan
        if self._last is None or self._last[0] is not curve:
            self._last = (curve, Polyline.of(curve))
        d = self._last[1].nearest(head_xy[0], head_xy[1])
        if leg not in self._converged:
            if d > self.converge_m:
                return
            self._converged.add(leg)
        self.times_s.append(t_s)
        self.errors_m.append(d)
        self.legs.append(leg)

    def summary(self) -> Summary:
        return Summary.of(np.asarray(self.errors_m))


def ate(estimated_xy: FloatArray, true_xy: FloatArray) -> tuple[float, float]:
    """(RMSE, max) of the position error between two N × 2 trajectories, metres."""
    e = np.asarray(estimated_xy, dtype=np.float64).reshape(-1, 2)
    g = np.asarray(true_xy, dtype=np.float64).reshape(-1, 2)
    if e.shape != g.shape:
        raise ValueError("trajectories must have the same length")
    if e.shape[0] == 0:
        return 0.0, 0.0
    d = np.hypot(*(e - g).T)
    return float(np.sqrt(np.mean(d**2))), float(d.max())


def path_length(xy: FloatArray) -> float:
    """Length of a polyline (N × 2), metres."""
    pts = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if pts.shape[0] < 2:
        return 0.0
    return float(np.sum(np.hypot(*np.diff(pts, axis=0).T)))
