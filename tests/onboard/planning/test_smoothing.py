import math

import numpy as np
import pytest

from onboard.planning.collision import GridChecker
from onboard.planning.smoothing import smooth
from tests.onboard.planning.exact import polyline_hits


def _box_corner() -> tuple[np.ndarray, list[tuple[float, float]]]:
    """A route wrapping the corner (100, 100) of a box, 3 cells out along the diagonal."""
    blocked = np.zeros((200, 200), dtype=bool)
    blocked[:100, :100] = True
    return blocked, [(103.0, 10.0), (103.0, 103.0), (10.0, 103.0)]


def test_a_corner_with_room_outside_gets_the_full_radius():
    # An arc of radius 20 at the corner as given would cut 4 cells into the box; one of 8.4
    # fits. Pushed outward, the corner takes the full 20.
    blocked, corners = _box_corner()
    curve = smooth(GridChecker(blocked), corners, None, radius=20.0, floor=7.0, spacing=0.4)
    assert curve is not None
    assert curve.min_radius == pytest.approx(20.0)
    assert not polyline_hits(blocked, curve.points)
    assert max(abs(k) for k in curve.curvature) == pytest.approx(1.0 / 20.0)
    # the waypoints are the corners the curve was made from (the pushed one included)
    assert curve.corners[0] == corners[0] and curve.corners[-1] == corners[-1]
    assert math.dist(curve.corners[1], (100.0, 100.0)) > math.dist(corners[1], (100.0, 100.0))


def test_without_room_outside_the_arc_shrinks_instead():
    blocked, corners = _box_corner()
    blocked[106:, :] = True  # walls 3 cells outside the route: no room to push the corner out
    blocked[:, 106:] = True
    curve = smooth(GridChecker(blocked), corners, None, radius=20.0, floor=7.0, spacing=0.4)
    assert curve is not None
    assert 7.0 <= curve.min_radius < 20.0
    assert not polyline_hits(blocked, curve.points)
