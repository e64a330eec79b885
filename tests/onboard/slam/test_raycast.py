"""Vectorised Bresenham: every beam's cells form an 8-connected line from start to end, and a
scan traces exactly the union of its beams' cells."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.slam.raycast import trace_rays

W, H = 60, 40


@given(
    st.integers(0, W - 1),
    st.integers(0, H - 1),
    st.lists(st.tuples(st.integers(-10, W + 10), st.integers(-10, H + 10)), min_size=1, max_size=8),
)
@settings(max_examples=150, deadline=None)
def test_each_ray_is_a_connected_line_ending_next_to_its_end(
    sx: int, sy: int, ends: list[tuple[int, int]]
) -> None:
    for ex, ey in ends:
        free, occ = trace_rays((sx, sy), np.array([[ex, ey]]), W, H)
        inside_end = 0 <= ex < W and 0 <= ey < H
        assert occ.tolist() == ([ey * W + ex] if inside_end else [])
        steps = max(abs(ex - sx), abs(ey - sy))
        xs, ys = free % W, free // W
        if steps == 0:
            assert free.size == 0
            continue
        # All cells of the line are inside the grid here only if the end is; compare the prefix.
        assert xs[0] == sx and ys[0] == sy
        if inside_end:
            assert free.size == steps
            last = np.array([xs[-1], ys[-1]])
            assert np.max(np.abs(last - [ex, ey])) == 1
        assert np.all(np.max(np.abs(np.diff(np.stack([xs, ys]), axis=1)), axis=0) <= 1)


def _reference_cells(start: tuple[int, int], ends: np.ndarray, width: int, height: int) -> set[int]:
    """Every free cell of every beam, one beam and one step at a time (the DDA in plain Python)."""
    out: set[int] = set()
    for ex, ey in ends.tolist():
        dx, dy = ex - start[0], ey - start[1]
        n = max(abs(dx), abs(dy))
        for k in range(n):
            x = start[0] + round(dx / n * k)
            y = start[1] + round(dy / n * k)
            if 0 <= x < width and 0 <= y < height:
                out.add(y * width + x)
    return out


def test_many_rays_at_once_cover_the_cells_of_rays_one_by_one() -> None:
    rng = np.random.default_rng(0)
    ends = rng.integers(0, 40, size=(50, 2))
    free, occ = trace_rays((20, 20), ends, W, H)
    parts = [trace_rays((20, 20), e[None, :], W, H) for e in ends]
    assert set(free.tolist()) == set(np.concatenate([p[0] for p in parts]).tolist())
    assert occ.tolist() == np.concatenate([p[1] for p in parts]).tolist()


@given(
    st.integers(0, 10_000),
    st.integers(-20, 220),
    st.integers(-20, 170),
    st.integers(1, 3000),
    st.floats(0.0, 0.9),
)
@settings(max_examples=40, deadline=None)
def test_a_dense_scan_traces_exactly_the_union_of_its_beams(
    seed: int, sx: int, sy: int, beams: int, near_share: float
) -> None:
    """Shared starts are traced once, yet no cell is lost or added: walls near and far, beams
    leaving the grid, a start outside it."""
    width, height = 200, 150
    rng = np.random.default_rng(seed)
    angles = np.sort(rng.uniform(-np.pi, np.pi, beams))
    ranges = rng.uniform(0.0, 260.0, beams)
    near = rng.random(beams) < near_share
    ranges[near] = rng.uniform(0.0, 12.0, int(near.sum()))
    ends = np.stack(
        [np.floor(sx + ranges * np.cos(angles)), np.floor(sy + ranges * np.sin(angles))], axis=1
    ).astype(np.int64)
    free, _ = trace_rays((sx, sy), ends, width, height)
    assert set(free.tolist()) == _reference_cells((sx, sy), ends, width, height)


def test_a_dense_scan_needs_far_fewer_samples_than_cells_times_beams() -> None:
    # 1600 beams to a circle of radius 100 cells: 160 000 cell steps, about 30 000 cells.
    angles = np.linspace(-np.pi, np.pi, 1600, endpoint=False)
    ends = np.stack([np.floor(150 + 100 * np.cos(angles)), np.floor(150 + 100 * np.sin(angles))], 1)
    free, _ = trace_rays((150, 150), ends.astype(np.int64), 300, 300)
    unique = np.unique(free).size
    assert free.size < 2 * unique
