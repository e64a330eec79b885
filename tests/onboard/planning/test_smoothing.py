import math

import numpy as np
import pytest

from onboard.planning.collision import GridChecker
from onboard.planning.smoothing import Behind, outer_room_lost, smooth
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


def _facing_a_wall() -> tuple[np.ndarray, list[tuple[float, float]]]:
    """Heading +x at (100, 100) with blocked cells from x = 130 on; the route runs back west."""
    blocked = np.zeros((200, 200), dtype=bool)
    blocked[:, 130:] = True
    return blocked, [(100.0, 100.0), (20.0, 110.0)]


def test_a_lead_in_may_take_the_floor_radius_itself():
    # Radii 20, 15, 11.25, 8.4 reach past x = 108, where the wall starts; the floor, 7, does
    # not (shrinking 8.4 once more would give 6.3, below the floor, and no lead-in at all).
    blocked = np.zeros((200, 200), dtype=bool)
    blocked[:, 108:] = True
    curve = smooth(
        GridChecker(blocked), [(100.0, 100.0), (20.0, 110.0)], 0.0,
        radius=20.0, floor=7.0, spacing=0.4,
    )  # fmt: skip
    assert curve is not None and curve.heading_aligned
    assert curve.lead_in_radius == pytest.approx(7.0)
    assert not polyline_hits(blocked, curve.points)


def test_arcs_keep_the_swing_on_their_outer_side():
    # The lead-in turns toward the wall, so its outer side faces it: the 20-cell arc reaches
    # x = 120, 10 cells short of the wall. With 12 cells of swing it must stay 12 cells clear,
    # which the next radius (15, to x = 115) does.
    blocked, corners = _facing_a_wall()
    chk = GridChecker(blocked)
    plain = smooth(chk, corners, 0.0, radius=20.0, floor=7.0, spacing=0.4)
    swung = smooth(chk, corners, 0.0, radius=20.0, floor=7.0, spacing=0.4, swing=12.0)
    assert plain is not None and swung is not None
    assert plain.lead_in_radius == pytest.approx(20.0)
    assert max(p[0] for p in plain.points) > 130.0 - 12.0
    assert swung.heading_aligned
    assert swung.lead_in_radius == pytest.approx(15.0)
    assert max(p[0] for p in swung.points) + 12.0 <= 130.0
    assert not polyline_hits(blocked, swung.points)


def test_a_corner_arc_keeps_the_swing_or_shrinks():
    # the box corner with walls 12 cells outside the route: a 20-cell arc fits (the corner is
    # pushed out), but not with 8 cells of swing toward the walls beyond it
    blocked, corners = _box_corner()
    blocked[115:, :] = True
    blocked[:, 115:] = True
    chk = GridChecker(blocked)
    plain = smooth(chk, corners, None, radius=20.0, floor=7.0, spacing=0.4)
    swung = smooth(chk, corners, None, radius=20.0, floor=7.0, spacing=0.4, swing=8.0)
    assert plain is not None and swung is not None
    assert swung.min_radius < plain.min_radius
    # every arc sample's outer companion (8 cells out from the arc's centre) is free
    pts, curv = np.asarray(swung.points), np.asarray(swung.curvature)
    for i in range(1, len(pts) - 1):
        if curv[i] == 0.0:
            continue
        t = pts[i + 1] - pts[i - 1]
        t /= np.hypot(*t)
        outward = -np.sign(curv[i]) * np.array([-t[1], t[0]])  # away from the centre
        q = pts[i] + 8.0 * outward
        assert not blocked[int(q[1]), int(q[0])]


def _line_then_left_arc() -> tuple[list[tuple[float, float]], list[float]]:
    """Samples every cell: 40 cells east along y = 50, then a left arc of radius 10 (a
    quarter turn round (40, 60))."""
    pts = [(float(x), 50.0) for x in range(41)]
    curv = [0.0] * 41
    for k in range(1, 16):
        a = -math.pi / 2.0 + k * (math.pi / 2.0) / 15.0
        pts.append((40.0 + 10.0 * math.cos(a), 60.0 + 10.0 * math.sin(a)))
        curv.append(0.1)
    return pts, curv


@pytest.mark.parametrize(("side", "lost"), [(-1.0, True), (1.0, False)])
def test_the_stretch_before_an_arc_keeps_its_outer_room(side: float, lost: bool):
    # An obstacle 3-7 cells beside the line (as inflated obstacles are), 10 cells before the
    # left arc starts: on the right (the arc's outer side, where the body still lying there
    # swings out as the head turns) 6 cells of swing reach it once the stretch behind the arc
    # is checked; on the left (the inner side) never.
    pts, curv = _line_then_left_arc()
    blocked = np.zeros((100, 100), dtype=bool)
    rows = slice(43, 47) if side < 0.0 else slice(54, 58)
    blocked[rows, 29:32] = True
    chk = GridChecker(blocked)
    assert outer_room_lost(chk, pts, curv, 6.0) == math.inf  # the arcs alone keep it
    behind = outer_room_lost(chk, pts, curv, 6.0, Behind(16.0, chk))
    if lost:
        assert behind == pytest.approx(28.0, abs=1.0)
    else:
        assert behind == math.inf
    # beyond the stretch the body has left the line before the head turns
    assert outer_room_lost(chk, pts, curv, 6.0, Behind(8.0, chk)) == math.inf
