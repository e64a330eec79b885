"""The body's footprint on the map: strips, what lies beside the body, the tail, path pieces."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView, Path, Pose2D
from onboard.planning import PlannerParams
from onboard.planning.footprint import (
    Beside,
    Strip,
    arc_length_at,
    blocked_behind,
    blocked_centres,
    clear_behind,
    first_turn,
    length_m,
    nearest_beside,
    stitched,
    straight_ahead,
    tail_pose,
)
from tests.onboard.navigator.worlds import left_arc, room, straight_then_left

HERE = Pose2D(0.0, 0.0, 0.0)
STRIP = Strip(half_width_m=0.2, unknown_blocked=False)


def test_the_strip_is_the_planners_clearance() -> None:
    strip = Strip.of(PlannerParams(body_half_width_m=0.05, margin_m=0.1, unknown_is_free=False))
    assert strip.half_width_m == pytest.approx(0.15) and strip.unknown_blocked
    assert not Strip.of(PlannerParams(unknown_is_free=True)).unknown_blocked


def test_blocked_centres_are_the_occupied_cells_overlapping_the_box() -> None:
    cells = np.full((10, 10), CELL_FREE, dtype=np.int8)
    cells[2, 3] = CELL_OCCUPIED
    cells[7, 8] = CELL_OCCUPIED
    cells[4, 4] = CELL_UNKNOWN
    view = OccupancyView(cells, 0.1, origin_x_m=1.0, origin_y_m=-1.0)
    xs, ys = blocked_centres(view, 1.0, -1.0, 1.5, -0.5)
    np.testing.assert_allclose(np.column_stack([xs, ys]), [[1.35, -0.75]])
    xs, ys = blocked_centres(view, 1.0, -1.0, 1.5, -0.5, unknown=True)
    centres = sorted(zip(xs.tolist(), ys.tolist(), strict=True))
    np.testing.assert_allclose(centres, [[1.35, -0.75], [1.45, -0.55]])
    xs, _ = blocked_centres(view, 5.0, 5.0, 6.0, 6.0)  # off the map
    assert xs.size == 0


def test_blocked_behind_gives_each_cell_in_the_poses_frame() -> None:
    # facing +y: 1.025 m behind is at y = -1.025, 0.125 m to the left at x = -0.125
    pose = Pose2D(0.0, 0.0, math.pi / 2)
    view = room((-0.125, -1.025))  # the cell centred at (-0.125, -1.025)
    cells = blocked_behind(view, pose, 1.65, STRIP, whole_strip=False)
    assert cells is not None
    assert cells.along == pytest.approx([1.025])
    assert cells.side == pytest.approx([0.125])
    assert cells.near.tolist() == [True]


def test_a_strip_leaving_the_map_is_not_clear() -> None:
    assert blocked_behind(room(), HERE, 3.4, STRIP, whole_strip=True) is None
    assert not clear_behind(room(), HERE, 3.4, STRIP)
    assert clear_behind(room(), HERE, 3.0, STRIP)


@pytest.mark.parametrize(
    ("occupied", "length_m", "clear"),
    [
        ((-1.0, 0.175), 1.65, False),  # beside the segment, within the half-width
        ((-1.0, 0.275), 1.65, True),  # beside, farther out
        ((-1.83, 0.0), 1.65, False),  # behind its end, within the half-width and half a cell
        ((-1.975, 0.0), 1.65, True),
        ((0.175, 0.0), 1.65, True),  # ahead of the pose: not in the strip behind it
    ],
)
def test_clear_behind_looks_round_the_segment_straight_back(
    occupied: tuple[float, float], length_m: float, clear: bool
) -> None:
    assert clear_behind(room(occupied), HERE, length_m, STRIP) is clear


def test_unknown_cells_block_the_strip_only_when_the_planner_says_so() -> None:
    view = room()
    view.cells[50, 50] = CELL_UNKNOWN  # the cell at (-0.975, 0.025)
    assert clear_behind(view, HERE, 1.65, STRIP)
    assert not clear_behind(view, HERE, 1.65, Strip(0.2, unknown_blocked=True))


def _beside(view: OccupancyView, left_turn: bool = True) -> tuple[float, Beside] | None:
    found = nearest_beside(view, HERE, left_turn, body_length_m=1.65, swing_m=0.15, strip=STRIP)
    return None if found is None else (found.behind_m, found.where)


def test_what_lies_beside_the_body_where_it_swings_out_or_curls_in() -> None:
    # a left turn: the mid-section swings out to the right, the tail curls in to the left
    assert _beside(room((-0.775, -0.175))) == pytest.approx((0.775, Beside.SWING_OUT))
    assert _beside(room((-0.775, -0.32))) == pytest.approx((0.775, Beside.SWING_OUT))
    assert _beside(room((-0.775, -0.6))) is None  # beyond the swing and the clearance
    assert _beside(room((-0.775, 0.175))) is None  # the inner side, beside the middle
    assert _beside(room((-1.275, 0.075))) == pytest.approx((1.275, Beside.TAIL_CURL))
    assert _beside(room((-1.275, 0.275))) is None  # beside the tail, beyond the clearance
    # mirrored for a right turn
    assert _beside(room((-0.775, 0.175)), left_turn=False) == pytest.approx(
        (0.775, Beside.SWING_OUT)
    )
    both = room((-0.775, -0.175), (-1.275, 0.075))
    assert _beside(both) == pytest.approx((0.775, Beside.SWING_OUT))  # the nearer one


def test_beside_the_body_says_where_in_words() -> None:
    found = nearest_beside(
        room((-1.275, 0.075)), HERE, True, body_length_m=1.65, swing_m=0.15, strip=STRIP
    )
    assert found is not None
    assert found.describe() == "beside the tail on the body's left, where the tail curls in"
    found = nearest_beside(
        room((-0.775, 0.175)), HERE, False, body_length_m=1.65, swing_m=0.15, strip=STRIP
    )
    assert found is not None
    assert found.describe() == "on the body's left, where the body swings out"


def test_the_tail_lies_a_body_length_back_along_the_track() -> None:
    head = Pose2D(2.0, 1.0, math.pi / 2)
    # along +x to (1, 0), then up to (2, 1) in a straight diagonal
    trail = [(x, 0.0) for x in np.arange(0.0, 1.0, 0.1)] + [(1.0 + d, d) for d in (0.0, 0.5)]
    assert tail_pose(trail[-3:], head, 1.65) is None  # a track shorter than the body
    tail = tail_pose(trail, head, 1.65)
    assert tail is not None
    diagonal = math.hypot(1.0, 1.0)
    assert (tail.x_m, tail.y_m) == pytest.approx((1.0 - (1.65 - diagonal), 0.0))
    assert tail.yaw_rad == pytest.approx(0.0, abs=1e-12)


def test_path_lengths_and_the_first_turn() -> None:
    path = straight_then_left(1.0)
    assert length_m(path.curve) == pytest.approx(1.0 + math.pi / 2, abs=1e-3)
    assert arc_length_at(path, 50) == pytest.approx(1.0)
    assert arc_length_at(path, 0) == 0.0 and arc_length_at(path, -3) == 0.0
    turn = first_turn(path)
    assert turn is not None and turn[0] == pytest.approx(1.0) and turn[1]
    mirrored = Path(path.waypoints, path.curve, -np.asarray(path.curvature_per_m))
    assert first_turn(mirrored) == pytest.approx((1.0, False))
    straight = straight_ahead(HERE, 2.0, 0.02)
    assert first_turn(straight) is None
    assert first_turn(Path(straight.waypoints, straight.curve)) is None  # no curvature known


def test_straight_ahead_follows_the_heading() -> None:
    line = straight_ahead(Pose2D(1.0, 2.0, math.pi / 2), 0.975, 0.02)
    assert line.curve.shape == (50, 2)
    assert tuple(line.curve[0]) == pytest.approx((1.0, 2.0))
    assert tuple(line.curve[-1]) == pytest.approx((1.0, 2.975))
    assert np.all(line.curvature_per_m == 0.0)
    assert straight_ahead(HERE, 0.001, 0.02).curve.shape == (2, 2)


def test_stitched_keeps_the_old_stretch_then_the_new_path() -> None:
    old = straight_then_left(1.0)
    new = left_arc(0.6)
    path = stitched(old, 10, 30, new)  # from 0.2 m to 0.6 m of the old one, then the new
    assert path.curve.shape[0] == 20 + new.curve.shape[0]
    assert tuple(path.curve[0]) == pytest.approx((0.2, 0.0))
    assert tuple(path.curve[20]) == pytest.approx((0.6, 0.0))
    assert path.curvature_per_m is not None
    assert np.all(path.curvature_per_m[:20] == 0.0) and np.all(path.curvature_per_m[20:] == 1.0)
    assert tuple(path.waypoints[0]) == pytest.approx((0.2, 0.0))
    no_curvature = stitched(Path(old.waypoints, old.curve), 10, 30, new)
    assert no_curvature.curvature_per_m is not None
    assert np.all(no_curvature.curvature_per_m[:20] == 0.0)
    assert stitched(old, 10, 30, Path(new.waypoints, new.curve)).curvature_per_m is None
