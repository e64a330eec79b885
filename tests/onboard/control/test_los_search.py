"""The vectorised LOS searches give what a plain segment-by-segment loop gives.

The reference, ``bench.tracking.LoopLos`` (also the benchmark's peer), is the scalar form of
:class:`~onboard.control.los.LosGuidance`'s two searches (the projection of the head on the
path and the circle's exit point), one segment at a time as the paper's construction reads;
the fast path must agree with it on random paths (dense curves, coarse polylines, repeated
points, paths that come back near themselves) and head poses near and far from them, in both
guidance forms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from bench.tracking import LoopLos as ScalarLos
from onboard.control.los import LosGuidance, LosOutput, LosParams
from onboard.datatypes import Path


def _random_path(rng: np.random.Generator) -> Path:
    kind = rng.integers(4)
    if kind == 0:  # a dense smoothed curve: arcs at the planner's 0.02 m spacing
        n = int(rng.integers(20, 400))
        heading = np.cumsum(rng.normal(0.0, 0.08, n)) + rng.uniform(-math.pi, math.pi)
        steps = 0.02 * np.column_stack([np.cos(heading), np.sin(heading)])
        pts = np.vstack([[0.0, 0.0], np.cumsum(steps, axis=0)]) + rng.uniform(-3, 3, 2)
        return Path(waypoints=pts[[0, -1]], curve=pts)
    if kind == 1:  # a coarse polyline
        pts = rng.uniform(-3.0, 3.0, (int(rng.integers(2, 9)), 2))
        return Path.polyline(pts)
    if kind == 2:  # a loop that comes back near its start, with repeated points
        th = np.linspace(0.0, rng.uniform(1.5, 2.0) * math.pi, int(rng.integers(30, 200)))
        r = rng.uniform(0.3, 2.0)
        pts = np.column_stack([r * np.cos(th), r * np.sin(th)])
        pts = np.repeat(pts, rng.integers(1, 3, pts.shape[0]), axis=0)
        return Path(waypoints=pts[[0, -1]], curve=pts)
    # a hairpin: out and back 0.1-0.5 m apart
    length, gap = rng.uniform(0.5, 3.0), rng.uniform(0.1, 0.5)
    out = np.column_stack([np.linspace(0, length, 40), np.zeros(40)])
    back = np.column_stack([np.linspace(length, 0, 40), np.full(40, gap)])
    pts = np.vstack([out, back[1:]])
    return Path(waypoints=pts[[0, -1]], curve=pts)


def _head_walk(rng: np.random.Generator, path: Path, n: int) -> list[tuple[float, float, float]]:
    """Poses along the path with lateral noise, some far off, some jumping."""
    curve = np.asarray(path.curve)
    idx = np.linspace(0.0, curve.shape[0] - 1.0, n)
    spread = rng.choice([0.01, 0.1, 0.5, 2.0])
    poses = []
    for i in idx:
        base = curve[int(i)]
        if rng.random() < 0.05:
            base = rng.uniform(-4.0, 4.0, 2)  # a pose jump (a SLAM correction, a kidnap)
        x, y = base + rng.normal(0.0, spread, 2)
        poses.append((float(x), float(y), float(rng.uniform(-math.pi, math.pi))))
    return poses


def _same(a: LosOutput, b: LosOutput) -> None:
    assert a.segment_index == b.segment_index
    assert a.arrived == b.arrived
    for name in (
        "psi_los_rad",
        "heading_error_rad",
        "cross_track_m",
        "progress_m",
        "remaining_m",
        "curvature_per_m",
        "path_heading_rad",
        "lookahead_m",
    ):
        assert getattr(a, name) == pytest.approx(getattr(b, name), abs=1e-9), name
    assert a.los_point == pytest.approx(b.los_point, abs=1e-9)


@pytest.mark.parametrize("guidance", ["tangent", "circle"])
def test_vectorised_searches_match_the_segment_loop_on_random_paths(guidance: str) -> None:
    rng = np.random.default_rng(6)
    for _ in range(60):
        path = _random_path(rng)
        params = LosParams(
            guidance="tangent" if guidance == "tangent" else "circle",
            lookahead_m=float(rng.uniform(0.25, 1.0)),
            acceptance_radius_m=0.2,
            lookahead_gain=float(rng.choice([0.0, 1.0])),
            search_window_m=float(rng.choice([0.3, 1.0, 3.0])),
        )
        fast, ref = LosGuidance(params), ScalarLos(params)
        fast.set_path(path)
        ref.set_path(path)
        for i, (x, y, yaw) in enumerate(_head_walk(rng, path, 60)):
            if i == 30 and rng.random() < 0.3:  # a replan: the same path handed over again
                fast.set_path(path)
                ref.set_path(path)
            _same(fast.step((x, y), yaw), ref.step((x, y), yaw))


def test_projection_and_exit_past_a_corner() -> None:
    """A pinned case: the head nearest the second segment of an L."""
    path = Path.polyline(np.array([(0.0, 0.0), (1.0, 0.0), (1.0, 1.0)]))
    fast = LosGuidance(LosParams(guidance="circle", lookahead_m=0.5))
    fast.set_path(path)
    out = fast.step((0.9, 0.3), 0.0)
    # nearest point is on the second segment (0.1 m away), the exit on it 0.5 m from the head
    assert out.cross_track_m == pytest.approx(0.1)
    assert out.los_point == pytest.approx((1.0, 0.3 + math.sqrt(0.25 - 0.01)))
