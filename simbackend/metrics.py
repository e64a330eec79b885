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


def point_to_polyline_distance(points: FloatArray, polyline: FloatArray) -> FloatArray:
    """Distance (m) from each point (N × 2) to the polyline (M × 2, M ≥ 1)."""
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    line = np.asarray(polyline, dtype=np.float64).reshape(-1, 2)
    if line.shape[0] == 1:
        return np.asarray(np.hypot(*(pts - line[0]).T), dtype=np.float64)
    a = line[:-1]
    ab = line[1:] - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    best = np.full(pts.shape[0], np.inf)
    # chunk over points so a long run against a dense curve stays small in memory
    for start in range(0, pts.shape[0], 512):
        p = pts[start : start + 512, None, :]
        t = np.clip(np.einsum("nmj,mj->nm", p - a[None], ab) / denom[None], 0.0, 1.0)
        proj = a[None] + t[..., None] * ab[None]
        d = np.hypot(p[..., 0] - proj[..., 0], p[..., 1] - proj[..., 1])
        best[start : start + 512] = d.min(axis=1)
    return best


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
    _path_cache: dict[int, FloatArray] = field(default_factory=dict)

    def add(self, t_s: float, leg: int, head_xy: tuple[float, float], curve: FloatArray) -> None:
        d = float(point_to_polyline_distance(np.array([head_xy]), curve)[0])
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
