import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.planning.collision import GridChecker
from tests.onboard.planning.exact import segment_hits


def _grid(seed: int, density: float, n: int = 24) -> np.ndarray:
    return np.random.default_rng(seed).random((n, n)) < density


coord = st.floats(0.0, 24.0, allow_nan=False, exclude_max=True)


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 50), st.floats(0.0, 0.3), coord, coord, coord, coord)
def test_free_segments_are_free_by_the_independent_check(seed, density, x0, y0, x1, y1):
    g = _grid(seed, density)
    if GridChecker(g).segment_free(x0, y0, x1, y1):
        assert not segment_hits(g, (x0, y0), (x1, y1))


@settings(max_examples=300, deadline=None)
@given(st.integers(0, 50), st.floats(0.0, 0.3), coord, coord, coord, coord)
def test_segments_through_a_blocked_interior_are_refused(seed, density, x0, y0, x1, y1):
    g = _grid(seed, density)
    if segment_hits(g, (x0, y0), (x1, y1), tol=1e-3):
        assert not GridChecker(g).segment_free(x0, y0, x1, y1)


def test_no_slipping_between_diagonal_cells():
    g = np.zeros((4, 4), dtype=bool)
    g[1, 1] = g[2, 2] = True  # they touch at the vertex (2, 2)
    ch = GridChecker(g)
    assert not ch.segment_free(1.0, 3.0, 3.0, 1.0)  # exactly through the shared corner
    assert not ch.segment_free(1.5, 3.5, 3.5, 1.5)


def test_first_hit_is_where_the_first_blocked_cell_starts():
    g = np.zeros((10, 10), dtype=bool)
    g[5, 6] = True
    t = GridChecker(g).first_hit(0.5, 5.5, 9.5, 5.5)
    assert math.isclose(0.5 + 9.0 * t, 6.0)


def test_long_free_jumps_and_border():
    g = np.zeros((300, 300), dtype=bool)
    ch = GridChecker(g)
    assert ch.segment_free(0.5, 0.5, 299.5, 299.5)
    assert not ch.segment_free(10.0, 10.0, 310.0, 10.0)  # leaves the grid
    assert not ch.segment_free(math.nan, 1.0, 2.0, 2.0)
    g[150, 150] = True
    assert not GridChecker(g).segment_free(0.5, 0.5, 299.5, 299.5)
