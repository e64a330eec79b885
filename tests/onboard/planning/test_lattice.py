import itertools
import math

import numpy as np
import pytest

from onboard.planning import plan_on_grid
from onboard.planning.collision import GridChecker
from onboard.planning.lattice import Lattice, lattice_factor
from onboard.planning.route import find_route
from onboard.planning.simplify import greedy_shortcut, polyline_length
from tests.onboard.planning.exact import polyline_hits, segment_hits

RES = 0.05


def _route(checker: GridChecker, start, goal, lattice, **kw):
    args = {
        "algorithm": "lattice",
        "step_cells": 60.0,
        "max_iterations": 20000,
        "goal_bias": 0.05,
        "random_shortcuts_n": 40,
        "pull_passes": 6,
        "rng": np.random.default_rng(0),
        "lattice": lattice,
    }
    args.update(kw)
    return find_route(checker, start, goal, **args)


@pytest.mark.parametrize(("seed", "factor"), [(0, 2), (1, 3), (2, 4)])
def test_every_lattice_edge_is_free_by_the_independent_check(seed, factor):
    rng = np.random.default_rng(seed)
    g = rng.random((37, 41)) < 0.04  # scattered single cells; shape not a multiple of factor
    g = g | np.roll(g, 1, axis=1)
    lat = Lattice(g, factor)
    checker = GridChecker(g)
    coo = lat._graph.tocoo()
    assert coo.nnz > 0
    for a, b, length in zip(coo.row, coo.col, coo.data, strict=True):
        p, q = lat.centre(int(a)), lat.centre(int(b))
        assert not segment_hits(g, p, q)
        assert checker.segment_free(*p, *q)  # stricter: touching a blocked cell counts
        assert math.isclose(length, math.dist(p, q))


def test_the_shorter_side_of_an_obstacle_wins():
    # A wall with a gap near the top (short way) and one at the bottom (long way round).
    g = np.zeros((200, 200), dtype=bool)
    g[20:185, 98:102] = True
    checker = GridChecker(g)
    start, goal = (60.0, 150.0), (140.0, 150.0)
    lat = Lattice(g, 4)
    out = _route(checker, start, goal, lat)
    assert out.points is not None and out.iterations == 0  # the lattice answered
    assert not polyline_hits(g, out.points)
    over_top = 2.0 * math.dist(start, (98.0, 185.0)) + 4.0  # along the wall top too
    assert polyline_length(out.points) <= over_top * 1.01


def test_a_passage_the_lattice_misses_is_found_by_rrt_connect():
    # A 3-cell gap: no fully free 4 x 4 coarse cell crosses it.
    g = np.zeros((120, 120), dtype=bool)
    g[:, 58:62] = True
    g[61:64, 58:62] = False
    checker = GridChecker(g)
    lat = Lattice(g, 4)
    start, goal = (20.0, 60.0), (100.0, 60.0)
    assert lat.route(checker, start, goal) is None
    out = _route(checker, start, goal, lat)
    assert out.points is not None and out.iterations > 0
    assert not polyline_hits(g, out.points)
    assert _route(checker, start, goal, lat, fallback=False).points is None


def test_factor_follows_the_cell_size_and_caps_the_node_count():
    assert lattice_factor(400, 400, 0.05, 0.1) == 4
    assert lattice_factor(200, 200, 0.05, 0.1) == 2
    assert lattice_factor(100, 100, 0.05, 0.05) == 2
    f = lattice_factor(4000, 4000, 0.05, 0.2)
    assert (4000 / f) ** 2 <= 12_000 * 1.01


def test_plan_on_grid_sees_a_grid_edited_in_place():
    g = np.zeros((100, 100), dtype=bool)
    first = plan_on_grid(g, RES, (0.5, 2.5), (4.5, 2.5))
    assert first == [(0.5, 2.5), (4.5, 2.5)]
    g[10:90, 48:52] = True  # the same array object, now with a wall
    second = plan_on_grid(g, RES, (0.5, 2.5), (4.5, 2.5))
    assert second is not None and len(second) > 2
    assert not polyline_hits(g, [(x / RES, y / RES) for x, y in second])


@pytest.mark.parametrize("seed", range(4))
def test_galloping_shortcut_keeps_every_edge_free(seed):
    rng = np.random.default_rng(seed)
    g = np.zeros((80, 80), dtype=bool)
    for _ in range(25):  # small boxes: a long lattice path with many corners
        x, y = rng.integers(4, 72, 2)
        g[y : y + rng.integers(2, 8), x : x + rng.integers(2, 8)] = True
    checker = GridChecker(g)
    coarse = Lattice(g, 2).route(checker, (1.0, 1.0), (79.0, 79.0))
    assert coarse is not None and len(coarse) > 10
    for gallop in (False, True):
        pts = greedy_shortcut(checker, coarse, gallop)
        assert pts[0] == coarse[0] and pts[-1] == coarse[-1]
        assert len(pts) <= len(coarse)
        assert all(checker.segment_free(*a, *b) for a, b in itertools.pairwise(pts))
        assert not polyline_hits(g, pts)


def _wall_with_gap(gap: int) -> np.ndarray:
    g = np.zeros((256, 256), dtype=bool)
    g[:, 124:132] = True
    g[150 : 150 + gap, 124:132] = False
    return g


def test_a_refined_lattice_finds_a_narrow_gap_the_coarse_one_misses():
    # A 12-cell gap (0.6 m at 0.05 m): no fully free 16 x 16 coarse cell crosses it, but
    # cells of 4 do once the mixed coarse cells beside the wall are split.
    g = _wall_with_gap(12)
    checker = GridChecker(g)
    start, goal = (40.0, 100.0), (216.0, 100.0)
    coarse = Lattice(g, 16, finest=16)
    assert coarse.nodes == 16 * 16 and coarse.route(checker, start, goal) is None
    refined = Lattice(g, 16)
    assert refined.nodes > coarse.nodes
    pts = refined.route(checker, start, goal)
    assert pts is not None
    assert not polyline_hits(g, pts)
    assert any(124.0 <= x <= 132.0 and 150.0 <= y <= 162.0 for x, y in pts)  # in the gap
    out = _route(checker, start, goal, refined)
    assert out.points is not None and out.iterations == 0  # the lattice answered
    optimal = math.dist(start, (124.0, 150.0)) + 8.0 + math.dist((132.0, 150.0), goal)
    assert polyline_length(out.points) <= optimal * 1.01


def test_a_gap_narrower_than_the_finest_level_is_left_to_rrt_connect():
    g = _wall_with_gap(5)  # rows 150-154: no 4-aligned block of 4 rows fits in it
    checker = GridChecker(g)
    start, goal = (40.0, 100.0), (216.0, 100.0)
    assert Lattice(g, 16).route(checker, start, goal) is None
    out = _route(checker, start, goal, Lattice(g, 16))
    assert out.points is not None and out.iterations > 0


@pytest.mark.parametrize(("seed", "factor"), [(0, 8), (1, 16), (2, 32)])
def test_every_refined_edge_is_free_by_the_independent_check(seed, factor):
    rng = np.random.default_rng(seed)
    g = np.zeros((150, 170), dtype=bool)  # not a multiple of the factor
    for _ in range(40):
        x, y = rng.integers(0, 165, 2)
        g[y : y + rng.integers(1, 14), x : x + rng.integers(1, 14)] = True
    lat = Lattice(g, factor)
    assert lat.nodes > lat.height * lat.width  # refined
    checker = GridChecker(g)
    coo = lat._graph.tocoo()
    assert abs(lat._graph - lat._graph.T).max() == 0.0  # both ways, same length
    for a, b, length in zip(coo.row, coo.col, coo.data, strict=True):
        p, q = lat.centre(int(a)), lat.centre(int(b))
        assert not segment_hits(g, p, q)
        assert checker.segment_free(*p, *q)
        assert math.isclose(length, math.dist(p, q))


def test_the_refined_leaves_stay_within_their_budget():
    rng = np.random.default_rng(3)
    g = rng.random((512, 512)) < 0.002  # scattered cells: many mixed coarse cells
    full = Lattice(g, 32)
    capped = Lattice(g, 32, max_refined=2000)
    n0 = full.height * full.width
    assert full.nodes - n0 > 2000
    assert 0 < capped.nodes - n0 <= 2000  # the deepest level is left out


def test_a_capped_factor_is_a_power_of_two_multiple_of_the_cell():
    assert lattice_factor(300, 300, 0.05, 0.1) == 3  # up to the finest level: as it needs
    assert lattice_factor(440, 440, 0.05, 0.1) == 8  # past it: 5 would do, 8 halves to 4
    assert lattice_factor(2000, 2000, 0.05, 0.1) == 32  # 0.1 m cells x 16
    assert lattice_factor(1024, 1024, 0.05, 0.1) == 16
    assert lattice_factor(4000, 4000, 0.05, 0.2) == 64
