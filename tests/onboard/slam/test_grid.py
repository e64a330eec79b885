"""Log-odds grid: one update per cell per scan, occupied wins, clamping, growth keeps cells;
coarser levels pooled from finer ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN
from onboard.slam.grid import LogOddsGrid
from onboard.slam.multimap import MultiLevelMap
from onboard.slam.params import SlamParams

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


def _pooled(fine: np.ndarray) -> np.ndarray:
    """The coarser level's rule on a whole grid: max of the 2 x 2 if any is occupied, else min."""
    h, w = fine.shape
    blocks = fine.reshape(h // 2, 2, w // 2, 2)
    high, low = blocks.max(axis=(1, 3)), blocks.min(axis=(1, 3))
    pooled: np.ndarray = np.where(high > 0.0, high, low)
    return pooled


def test_coarser_levels_are_the_finer_ones_pooled_after_every_scan() -> None:
    params = SlamParams(map_size_m=(12.8, 12.8), levels=3)
    m = MultiLevelMap(params, 0.0, 0.0)
    rng = np.random.default_rng(3)
    for _ in range(12):
        origin = (float(rng.uniform(-2, 2)), float(rng.uniform(-2, 2)))
        angles = rng.uniform(-math.pi, math.pi, 400)
        ranges = rng.uniform(0.2, 9.0, 400)  # some end points fall outside the 12.8 m grid
        ends = np.stack(
            [origin[0] + ranges * np.cos(angles), origin[1] + ranges * np.sin(angles)], axis=1
        )
        m.integrate(origin, ends)
        for finer, coarser in zip(m.levels, m.levels[1:], strict=False):
            np.testing.assert_array_equal(coarser.log_odds, _pooled(finer.log_odds))
            expected = 1.0 / (1.0 + np.exp(-coarser.log_odds.astype(np.float64)))
            np.testing.assert_allclose(coarser.prob, expected, rtol=1e-5)
    assert np.count_nonzero(m.levels[2].log_odds > 0) > 0


def test_pooling_needs_a_grid_of_half_the_size() -> None:
    with pytest.raises(ValueError):
        _grid().pool_from(_grid(), np.array([0], dtype=np.int64))


def _downsampled(cells: np.ndarray, factor: int) -> np.ndarray:
    """The view's rule on whole blocks: occupied if any sub-cell is, else free if any is."""
    h, w = cells.shape
    hh, ww = -(-h // factor), -(-w // factor)
    padded = np.full((hh * factor, ww * factor), CELL_UNKNOWN, dtype=np.int8)
    padded[:h, :w] = cells
    blocks = padded.reshape(hh, factor, ww, factor)
    out = np.full((hh, ww), CELL_UNKNOWN, dtype=np.int8)
    out[(blocks == CELL_FREE).any(axis=(1, 3))] = CELL_FREE
    out[(blocks == CELL_OCCUPIED).any(axis=(1, 3))] = CELL_OCCUPIED
    return out


def test_coarse_views_are_the_finest_classes_downsampled() -> None:
    """The view at 2x / 4x the resolution comes from the pooled levels, 3x from the finest:
    all must equal the finest classes downsampled, also after growth and after a loaded map."""
    params = SlamParams(map_size_m=(6.4, 6.4), levels=3, map_growth_step_m=3.2)
    m = MultiLevelMap(params, 0.0, 0.0)
    rng = np.random.default_rng(5)
    res = params.map_resolution_m

    def check() -> None:
        fine = m.view().cells
        for factor in (2, 3, 4, 8):
            view = m.view(factor * res)
            assert math.isclose(view.resolution_m, factor * res)
            np.testing.assert_array_equal(view.cells, _downsampled(fine, factor))

    for k in range(8):
        origin = (float(rng.uniform(-2, 2)) + 0.6 * k, float(rng.uniform(-2, 2)))
        angles = rng.uniform(-math.pi, math.pi, 300)
        ranges = rng.uniform(0.2, 4.0, 300)
        ends = np.stack(
            [origin[0] + ranges * np.cos(angles), origin[1] + ranges * np.sin(angles)], axis=1
        )
        box = ends.min(axis=0), ends.max(axis=0)
        m.ensure_contains(box[0][0], box[0][1], box[1][0], box[1][1])
        m.integrate(origin, ends)
        check()
    loaded = MultiLevelMap(params, 0.0, 0.0)
    loaded.load_classes(m.view(), params.log_odds_occupied)
    m = loaded
    check()
    assert np.count_nonzero(m.view(4 * res).cells == CELL_OCCUPIED) > 0
