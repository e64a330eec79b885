import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from onboard.planning.distance import DistanceField


def _edt(obstacle):
    return ndimage.distance_transform_edt(~obstacle)


@settings(max_examples=150, deadline=None)
@given(
    st.integers(0, 10_000),
    st.integers(20, 90),
    st.integers(20, 90),
    st.sampled_from([0.002, 0.02, 0.1]),
    st.integers(1, 4),
)
def test_updated_equals_a_full_transform_cell_for_cell(seed, h, w, density, rounds):
    rng = np.random.default_rng(seed)
    obstacle = rng.random((h, w)) < density
    obstacle[rng.integers(h), rng.integers(w)] = True
    field = DistanceField.of(obstacle)
    for _ in range(rounds):
        new = obstacle.copy()
        # a few scattered flips and a small blob, as a scan changes walls
        for _ in range(rng.integers(1, 8)):
            new[rng.integers(h), rng.integers(w)] ^= True
        y, x = rng.integers(h - 3), rng.integers(w - 3)
        new[y : y + 3, x : x + 3] = rng.random((3, 3)) < 0.5
        if not new.any():
            new[0, 0] = True
        diff = new != obstacle
        added = np.argwhere(diff & new)
        removed = np.argwhere(diff & ~new)
        step = field.updated(new, added, removed)
        assert step is not None
        field, boxes = step
        want = _edt(new)
        got = field.full()
        np.testing.assert_array_equal(got, want)
        # every changed distance lies in a reported box
        before = _edt(obstacle)
        moved = np.argwhere(before != want)
        for iy, ix in moved.tolist():
            assert any(b[0] <= iy < b[1] and b[2] <= ix < b[3] for b in boxes)
        obstacle = new


def test_no_obstacle_before_or_after_asks_for_a_full_build():
    empty = np.zeros((10, 10), dtype=bool)
    one = empty.copy()
    one[3, 3] = True
    assert DistanceField.of(empty).updated(one, np.array([[3, 3]]), np.zeros((0, 2), int)) is None
    assert DistanceField.of(one).updated(empty, np.zeros((0, 2), int), np.array([[3, 3]])) is None


def test_reads_see_the_replaced_tiles_and_the_old_field_stays():
    rng = np.random.default_rng(3)
    obstacle = rng.random((100, 70)) < 0.01
    field = DistanceField.of(obstacle)
    old = field.full().copy()
    new = obstacle.copy()
    new[50, 35] = True
    step = field.updated(new, np.array([[50, 35]]), np.zeros((0, 2), int))
    assert step is not None
    later, _ = step
    np.testing.assert_array_equal(field.full(), old)  # the earlier field is untouched
    box = (40, 75, 20, 69)
    np.testing.assert_array_equal(later.read(box), _edt(new)[40:75, 20:69])
    assert later.at(50, 35) == 0.0
