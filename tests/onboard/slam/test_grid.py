"""Log-odds grid: one update per cell per scan, occupied wins, clamping, growth keeps cells."""

from __future__ import annotations

import math

import numpy as np

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN
from onboard.slam.grid import LogOddsGrid

L_FREE = math.log(0.4 / 0.6)
L_OCC = math.log(0.9 / 0.1)


def _grid() -> LogOddsGrid:
    return LogOddsGrid(
        0.1,
        origin_x_m=0.0,
        origin_y_m=0.0,
        width=50,
        height=20,
        log_odds_free=L_FREE,
        log_odds_occupied=L_OCC,
        limit=3.0,
    )


def test_beam_marks_free_cells_and_the_end_cell_occupied_once_per_scan() -> None:
    g = _grid()
    # Two beams along the same row: the nearer end lies on the farther beam's way.
    g.update_scan((0.05, 1.05), np.array([[2.05, 1.05], [4.05, 1.05], [4.07, 1.02]]))
    row = g.log_odds[10]
    assert np.allclose(row[0:20], L_FREE)
    assert math.isclose(float(row[20]), L_OCC, rel_tol=1e-6)  # occupied wins, applied once
    assert np.allclose(row[21:40], L_FREE)
    assert math.isclose(float(row[40]), L_OCC, rel_tol=1e-6)  # two end points, one update
    assert np.all(row[41:] == 0.0)
    assert math.isclose(float(g.prob[10, 40]), 0.9, rel_tol=1e-5)
    cls = g.classes()
    assert cls[10, 5] == CELL_FREE and cls[10, 40] == CELL_OCCUPIED and cls[0, 0] == CELL_UNKNOWN


def test_log_odds_are_clamped() -> None:
    g = _grid()
    for _ in range(10):
        g.update_scan((0.05, 1.05), np.array([[2.05, 1.05]]))
    assert math.isclose(float(g.log_odds[10, 20]), 3.0, rel_tol=1e-6)
    assert math.isclose(float(g.log_odds[10, 5]), -3.0, rel_tol=1e-6)


def test_end_points_outside_the_grid_are_dropped() -> None:
    g = _grid()
    g.update_scan((0.05, 1.05), np.array([[100.0, 1.05], [-3.0, -3.0]]))
    assert np.all(g.log_odds <= 0.0)
    assert np.count_nonzero(g.log_odds) > 0


def test_embed_moves_cells_and_origin() -> None:
    g = _grid()
    g.update_scan((0.05, 1.05), np.array([[2.05, 1.05]]))
    before = g.log_odds.copy()
    g.embed(8, 4, 80, 40)
    assert (g.width, g.height) == (80, 40)
    assert math.isclose(g.origin_x_m, -0.8) and math.isclose(g.origin_y_m, -0.4)
    np.testing.assert_array_equal(g.log_odds[4:24, 8:58], before)
    assert g.world_to_cell(np.array([[2.05, 1.05]])).tolist() == [[28, 14]]
