import numpy as np
import pytest
from scipy import ndimage

from onboard.planning import plan_on_grid
from tests.onboard.planning.exact import polyline_hits

RES = 0.05


def _grid(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    g = np.zeros((120, 120), dtype=bool)
    for _ in range(12):
        x, y = rng.integers(5, 110, 2)
        w, h = rng.integers(3, 25, 2)
        g[y : y + h, x : x + w] = True
    g[:6, :6] = g[-6:, -6:] = False
    return g


def _connected(g: np.ndarray) -> bool:
    """Corner cells joined through 4-neighbours (then a path through cell centres exists)."""
    labels, _ = ndimage.label(~g)
    return bool(labels[0, 0] == labels[-1, -1] != 0)


CONNECTED = [s for s in range(20) if _connected(_grid(s))][:8]


@pytest.mark.parametrize("seed", CONNECTED)
def test_paths_are_collision_free_and_end_where_asked(seed):
    g = _grid(seed)
    start, goal = (0.1, 0.1), (5.9, 5.9)
    # Where the lattice misses a narrow gap RRT-Connect searches; its iteration budget, not
    # the clock, bounds it (a loaded machine must not fail the test).
    pts = plan_on_grid(g, RES, start, goal, seed=seed, time_budget_s=60.0)
    assert pts is not None
    assert pts[0] == start and pts[-1] == goal
    assert not polyline_hits(g, [(x / RES, y / RES) for x, y in pts])


def test_deterministic_per_seed():
    g = _grid(1)
    a = plan_on_grid(g, RES, (0.1, 0.1), (5.9, 5.9), seed=3)
    b = plan_on_grid(g, RES, (0.1, 0.1), (5.9, 5.9), seed=3)
    assert a == b


def test_none_when_blocked_outside_or_disconnected():
    g = np.zeros((60, 60), dtype=bool)
    g[:, 30] = True
    assert plan_on_grid(g, RES, (0.5, 0.5), (2.5, 0.5), time_budget_s=0.1) is None
    assert plan_on_grid(g, RES, (1.52, 0.5), (0.5, 0.5)) is None  # start on the wall
    assert plan_on_grid(g, RES, (0.5, 0.5), (5.0, 0.5)) is None  # goal outside
    assert plan_on_grid(np.zeros((0, 0), dtype=bool), RES, (0.0, 0.0), (0.0, 0.0)) is None
