"""Vectorised Bresenham: every beam's cells form an 8-connected line from start to end."""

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


def test_many_rays_at_once_equal_rays_one_by_one() -> None:
    rng = np.random.default_rng(0)
    ends = rng.integers(0, 40, size=(50, 2))
    free, occ = trace_rays((20, 20), ends, W, H)
    parts = [trace_rays((20, 20), e[None, :], W, H) for e in ends]
    assert free.tolist() == np.concatenate([p[0] for p in parts]).tolist()
    assert occ.tolist() == np.concatenate([p[1] for p in parts]).tolist()
