"""Line-of-sight (LOS) guidance along a path polyline.

Paper eq. 3-4 (Bao, Sun & Xie, Robotica 42, 2024): a circle of radius R_LOS around the head
position P_s meets the current path segment P_k P_k+1; the intersection nearer P_k+1 is the LOS
point and psi_LOS the direction from P_s to it; the heading error is psi_LOS - psi_head. The
segment switches to the next one when P_k+1 is within R_AC of P_s.

The path is ``Path.curve`` (the dense smoothed curve, or the waypoint polyline itself). What the
paper leaves out, handled here:

* **Progress.** The head is projected on the path, searching forward from the current segment
  within a window of arc length, so a path that passes near itself is never short-cut and the
  progress (arc length of the projection) never decreases.
* **The LOS point** is the first point, searching forward from the current segment, where the
  polyline leaves the circle (works for a coarse polyline and a dense curve alike).
* **Farther than R_LOS from the path** (no intersection): the radius grows to
  ``hypot(d, R_LOS)`` for that step (d = distance to the path), which steers back toward the path
  at about 45 degrees instead of straight at it.
* **The last segment and the goal**: when the goal lies inside the circle the LOS point is the
  goal itself; ``arrived`` latches when the head comes within ``goal_tolerance_m`` of the goal or
  passes the goal's normal line on the last segment.
* **A path replaced mid-run**: :meth:`LosGuidance.set_path` restarts the search at the segment
  nearest the head on its next step.
* **Adaptive look-ahead** (switchable): R = clamp(R_LOS + k |d|, R_LOS, R_max).
* **Tangent guidance** (``guidance="tangent"``, our default): psi_LOS = psi_path(s) -
  atan(d / R) with psi_path the path tangent at the head's projection (the along-track LOS of
  Breivik & Fossen). The paper's circle point on a curve lies on a chord, which points
  asin(kappa R / 2) inside the tangent, so a robot that holds it settles inside an arc (about
  R^2 / (2 rho) for a circle of radius rho); the tangent form has no such bias.

Frames and units: world frame (DESIGN §5), metres, radians; yaw counter-clockwise. The
cross-track error is positive when the head is to the LEFT of the path direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

from onboard.datatypes import FloatArray, Path, wrap_angle

_FRESH_TOLERANCE_M = 0.1  # on a new path, points this close to the nearest count as nearest


class LosParams(BaseModel):
    """LOS guidance parameters (metres)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    guidance: Literal["circle", "tangent"] = Field(
        "tangent",
        description="circle: the paper's circle intersection; tangent: path tangent at the "
        "projection minus atan(cross-track / look-ahead)",
    )
    lookahead_m: float = Field(0.3, gt=0.0, description="R_LOS, the LOS circle radius")
    lookahead_gain: float = Field(
        0.0, ge=0.0, description="adaptive look-ahead: R grows by this many metres per metre of |d|"
    )
    lookahead_max_m: float = Field(2.0, gt=0.0, description="upper bound of the adaptive R")
    acceptance_radius_m: float = Field(
        0.2, gt=0.0, description="R_AC: switch to the next segment when P_k+1 is this close"
    )
    goal_tolerance_m: float = Field(0.1, gt=0.0, description="arrival radius around the goal")
    search_window_m: float = Field(
        1.0, gt=0.0, description="how far ahead of the progress the projection may jump, m"
    )
    curvature_preview_m: float = Field(
        0.0,
        ge=0.0,
        description="curvature_ahead_per_m is the path curvature this far ahead of the "
        "head's projection (the steering's feed-forward), m",
    )

    @model_validator(mode="after")
    def _consistent(self) -> LosParams:
        if self.acceptance_radius_m >= self.lookahead_m:
            raise ValueError("acceptance_radius_m must be smaller than lookahead_m")
        if self.lookahead_max_m < self.lookahead_m:
            raise ValueError("lookahead_max_m must be at least lookahead_m")
        return self


@dataclass(frozen=True, slots=True)
class LosOutput:
    """One LOS step, world frame.

    ``psi_los_rad`` direction from the head to the LOS point; ``heading_error_rad`` =
    wrap(psi_los - yaw), positive when the LOS point is to the left (turn left, u > 0);
    ``cross_track_m`` signed distance from the path (positive = head left of the path);
    ``segment_index`` the active segment k (its start as an index into ``Path.curve``);
    ``progress_m`` arc length of
    the head's projection; ``remaining_m`` arc length from there to the goal;
    ``curvature_per_m`` signed path curvature at the projection (positive = path turns left);
    ``curvature_ahead_per_m`` the same ``curvature_preview_m`` further along the path;
    ``path_heading_rad`` the path tangent there; ``los_point`` the LOS point (x, y) in metres;
    ``lookahead_m`` the radius used this step; ``arrived`` latched arrival at the goal.
    """

    psi_los_rad: float
    heading_error_rad: float
    cross_track_m: float
    segment_index: int
    progress_m: float
    remaining_m: float
    curvature_per_m: float
    curvature_ahead_per_m: float
    path_heading_rad: float
    los_point: tuple[float, float]
    lookahead_m: float
    arrived: bool


def _menger_curvature(points: FloatArray) -> FloatArray:
    """Signed curvature at each vertex from its two neighbours (0 at the ends), 1/m."""
    k = np.zeros(points.shape[0])
    if points.shape[0] < 3:
        return k
    a, b, c = points[:-2], points[1:-1], points[2:]
    ab, bc, ac = b - a, c - b, c - a
    cross = ab[:, 0] * bc[:, 1] - ab[:, 1] * bc[:, 0]
    denom = np.hypot(*ab.T) * np.hypot(*bc.T) * np.hypot(*ac.T)
    with np.errstate(invalid="ignore", divide="ignore"):
        k[1:-1] = np.where(denom > 1e-12, 2.0 * cross / denom, 0.0)
    return k


class _Polyline:
    """The path's curve with duplicate points removed, plus per-vertex arc length and curvature."""

    def __init__(self, path: Path) -> None:
        pts = np.asarray(path.curve, dtype=np.float64)
        if not np.all(np.isfinite(pts)):
            raise ValueError("path curve contains non-finite points")
        keep = np.ones(pts.shape[0], dtype=bool)
        keep[1:] = np.hypot(*np.diff(pts, axis=0).T) > 1e-9
        self.points: FloatArray = pts[keep]
        self.index_map = np.flatnonzero(keep)  # index into path.curve of each kept point
        if path.curvature_per_m is not None:
            curv = np.asarray(path.curvature_per_m, dtype=np.float64)[keep]
            self.curvature: FloatArray = np.where(np.isfinite(curv), curv, 0.0)
        else:
            self.curvature = _menger_curvature(self.points)
        if self.points.shape[0] < 2:
            # a degenerate path (all points equal): one zero-length segment at the goal
            self.points = np.vstack([self.points[0], self.points[0]])
            self.index_map = np.array([0, pts.shape[0] - 1])
            self.curvature = np.zeros(2)
        d = np.diff(self.points, axis=0)
        self.lengths: FloatArray = np.hypot(*d.T)
        self.tangents: FloatArray = d / np.maximum(self.lengths, 1e-12)[:, None]
        self.s: FloatArray = np.concatenate([[0.0], np.cumsum(self.lengths)])

    @property
    def segment_count(self) -> int:
        return int(self.lengths.shape[0])

    @property
    def total_m(self) -> float:
        return float(self.s[-1])

    def project(self, j: int, p: FloatArray) -> tuple[float, FloatArray]:
        """Clamped projection parameter t in [0, 1] of ``p`` on segment j, and the point."""
        a = self.points[j]
        length = self.lengths[j]
        if length <= 0.0:
            return 0.0, a.copy()
        t = float(np.clip(np.dot(p - a, self.tangents[j]) / length, 0.0, 1.0))
        return t, a + t * (self.points[j + 1] - a)

    def project_many(
        self, lo: int, hi: int, p: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`project` on segments lo..hi-1 at once: parameters t, points q, distances."""
        a = self.points[lo:hi]
        length = self.lengths[lo:hi]
        along = np.einsum("ij,ij->i", p - a, self.tangents[lo:hi])
        with np.errstate(invalid="ignore", divide="ignore"):
            t = np.where(length > 0.0, np.clip(along / length, 0.0, 1.0), 0.0)
        q = a + t[:, None] * (self.points[lo + 1 : hi + 1] - a)
        rel = p - q
        return t, q, np.sqrt(np.einsum("ij,ij->i", rel, rel))

    def curvature_at(self, s_m: float) -> float:
        """Curvature interpolated at arc length ``s_m`` (clamped to the path), 1/m."""
        j = min(max(int(np.searchsorted(self.s, s_m, side="right")) - 1, 0), self.segment_count - 1)
        length = float(self.lengths[j])
        t = min(max((s_m - float(self.s[j])) / length, 0.0), 1.0) if length > 0.0 else 0.0
        return float((1.0 - t) * self.curvature[j] + t * self.curvature[j + 1])

    def window_end(self, first: int, s_limit_m: float) -> int:
        """One past the last segment of a forward search from ``first`` that stops at the first
        later segment starting beyond arc length ``s_limit_m`` (at least ``first`` itself)."""
        beyond = int(np.searchsorted(self.s, s_limit_m, side="right"))
        return min(max(beyond, first + 1), self.segment_count)


class LosGuidance:
    """LOS guidance on a :class:`~onboard.datatypes.Path` (paper eq. 3-4, extended)."""

    def __init__(self, params: LosParams | None = None) -> None:
        self.params = params if params is not None else LosParams()
        self._line: _Polyline | None = None
        self._j = 0  # the segment of the head's projection
        self._k = 0  # the active segment of the LOS search (k >= j)
        self._s_m = 0.0
        self._arrived = False
        self._fresh = True

    @property
    def has_path(self) -> bool:
        return self._line is not None

    @property
    def segment_index(self) -> int:
        """The active segment k of the LOS search, as an index into ``Path.curve``."""
        return 0 if self._line is None else int(self._line.index_map[self._k])

    @property
    def projection_index(self) -> int:
        """The segment of the head's projection, as an index into ``Path.curve``."""
        return 0 if self._line is None else int(self._line.index_map[self._j])

    @property
    def progress_m(self) -> float:
        return self._s_m

    def set_params(self, params: LosParams) -> None:
        self.params = params

    def set_path(self, path: Path) -> None:
        """Follow ``path`` from now on; the next step finds the segment nearest the head."""
        self._line = _Polyline(path)
        self._j = 0  # the segment of the head's projection
        self._k = 0  # the active segment of the LOS search (k >= j)
        self._s_m = 0.0
        self._arrived = False
        self._fresh = True

    def step(self, position_xy: tuple[float, float], yaw_rad: float) -> LosOutput:
        """One guidance step for the head at ``position_xy`` (m) with heading ``yaw_rad``."""
        line = self._line
        if line is None:
            raise RuntimeError("LosGuidance.step called before set_path")
        x, y = float(position_xy[0]), float(position_xy[1])
        if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(yaw_rad)):
            raise ValueError("position and yaw must be finite")
        prm = self.params
        p = np.array([x, y])

        # 1. projection: forward search from the current segment, within a window of arc length
        j_best, t_best, q_best, d_best = self._project(line, p)
        s_proj = float(line.s[j_best] + t_best * line.lengths[j_best])
        self._s_m = max(s_proj, self._s_m)
        self._j = j_best
        self._k = max(self._k, j_best)
        tan = line.tangents[j_best]
        rel = p - q_best
        side = float(tan[0] * rel[1] - tan[1] * rel[0])
        cross_track = math.copysign(d_best, side) if d_best > 0.0 else 0.0
        curvature = float(
            (1.0 - t_best) * line.curvature[j_best] + t_best * line.curvature[j_best + 1]
        )

        # 2. the paper's segment switching: P_k+1 within R_AC
        last = line.segment_count - 1
        while self._k < last and math.dist(p, line.points[self._k + 1]) < prm.acceptance_radius_m:
            self._k += 1

        # 3. the LOS point
        radius = min(prm.lookahead_m + prm.lookahead_gain * d_best, prm.lookahead_max_m)
        goal = line.points[-1]
        # the tangent form needs the circle only to know whether the radius grows (no path
        # within reach of the circle); nearer than R it is skipped (the result is the same)
        need_circle = prm.guidance == "circle" or d_best >= radius
        los_point = self._circle_exit(line, p, radius) if need_circle else None
        if los_point is None and d_best >= radius:
            radius = math.hypot(d_best, radius)
            los_point = self._circle_exit(line, p, radius)
        if los_point is None:
            los_point = goal.copy()

        # 4. arrival
        if not self._arrived:
            near_goal = math.dist(p, goal) <= prm.goal_tolerance_m
            beyond = (
                j_best == last
                and float(np.dot(p - goal, line.tangents[last])) >= 0.0
                and d_best <= radius
            )
            self._arrived = near_goal or beyond

        if prm.guidance == "tangent":
            los_point = q_best + radius * tan
        vec = los_point - p
        if float(np.hypot(*vec)) < 1e-9:
            psi = float(math.atan2(tan[1], tan[0]))
        else:
            psi = float(math.atan2(vec[1], vec[0]))
        return LosOutput(
            psi_los_rad=psi,
            heading_error_rad=wrap_angle(psi - yaw_rad),
            cross_track_m=cross_track,
            segment_index=int(line.index_map[self._k]),
            progress_m=self._s_m,
            remaining_m=max(line.total_m - self._s_m, 0.0),
            curvature_per_m=curvature,
            curvature_ahead_per_m=(
                line.curvature_at(s_proj + prm.curvature_preview_m)
                if prm.curvature_preview_m > 0.0
                else curvature
            ),
            path_heading_rad=float(math.atan2(tan[1], tan[0])),
            los_point=(float(los_point[0]), float(los_point[1])),
            lookahead_m=radius,
            arrived=self._arrived,
        )

    # -------------------------------------------------------------- internal
    def _project(self, line: _Polyline, p: FloatArray) -> tuple[int, float, FloatArray, float]:
        """Nearest point on the segments from the current one within the search window.

        Right after :meth:`set_path` the whole path is searched and the earliest near point
        wins (a path that comes back near its start is not entered at its end). Vectorised
        over the window's segments (about 50 at the planner's 0.02 m spacing); the nearest is
        chosen as a forward scan would, an earlier segment kept unless a later one is nearer
        by more than 1e-12 m (so a vertex shared by two segments stays on the earlier one).
        """
        if self._fresh:
            self._fresh = False
            t_all, q_all, d_all = line.project_many(0, line.segment_count, p)
            near = np.flatnonzero(d_all <= float(d_all.min()) + _FRESH_TOLERANCE_M)
            j = int(near[0])
            while j + 1 < line.segment_count and d_all[j + 1] < d_all[j]:
                j += 1
            return j, float(t_all[j]), q_all[j], float(d_all[j])
        start = self._j
        end = line.window_end(start, self._s_m + self.params.search_window_m)
        t_w, q_w, d_w = line.project_many(start, end, p)
        best = 0
        best_d = float(d_w[0])
        for i, d in enumerate(d_w.tolist()):
            if d < best_d - 1e-12:
                best, best_d = i, d
        return start + best, float(t_w[best]), q_w[best], best_d

    def _circle_exit(self, line: _Polyline, p: FloatArray, radius: float) -> FloatArray | None:
        """First point, forward from segment k, where the polyline leaves the circle (p, radius).

        ``None`` when no segment crosses the circle within reach; the goal itself when the
        polyline ends inside the circle. Vectorised over the segments within reach.
        """
        r2 = radius * radius
        k = self._k
        end = line.window_end(k, self._s_m + self.params.search_window_m + 4.0 * radius)
        a = line.points[k:end]
        d = line.points[k + 1 : end + 1] - a
        f = a - p
        ff = np.einsum("ij,ij->i", f, f)
        end_rel = line.points[k + 1 : end + 1] - p
        inside_b = np.einsum("ij,ij->i", end_rel, end_rel) <= r2
        aa = np.einsum("ij,ij->i", d, d)
        bb = 2.0 * np.einsum("ij,ij->i", f, d)
        disc = bb * bb - 4.0 * aa * (ff - r2)
        crossing = ~inside_b & (aa > 0.0) & (disc >= 0.0)
        with np.errstate(invalid="ignore", divide="ignore"):
            # the exit root (nearer P_k+1) of |a + t d - p|^2 = r^2
            t = (-bb + np.sqrt(np.where(crossing, disc, 0.0))) / np.where(crossing, 2.0 * aa, 1.0)
        hit = np.flatnonzero(crossing & (t >= 0.0) & (t <= 1.0))
        if hit.size:
            i = int(hit[0])
            exit_point: FloatArray = a[i] + float(t[i]) * d[i]
            return exit_point
        if end == line.segment_count and bool(np.any(ff <= r2) or np.any(inside_b)):
            goal: FloatArray = line.points[-1].copy()
            return goal
        return None
