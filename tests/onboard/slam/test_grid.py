"""Log-odds grid: one update per cell per scan, occupied wins, clamping, growth keeps cells;
coarser levels pooled from finer ones."""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN
from onboard.slam.grid import LogOddsGrid
from onboard.slam.multimap import MultiLevelMap
from onboard.slam.params import SlamParams

L_FREE = math.log(0.4 / 0.6)
L_OCC = math.log(0.9 / 0.1)


def _grid(width: int = 50, tile_cells: int = 64, capacity_tiles: int | None = None) -> LogOddsGrid:
    return LogOddsGrid(
        0.1,
        origin_x_m=0.0,
        origin_y_m=0.0,
        width=width,
        height=20,
        log_odds_free=L_FREE,
        log_odds_occupied=L_OCC,
        limit=3.0,
        tile_cells=tile_cells,
        capacity_tiles=capacity_tiles,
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


def test_embed_moves_cells_and_origin_without_moving_a_tile() -> None:
    g = _grid(width=52, tile_cells=4, capacity_tiles=200)
    g.update_scan((0.05, 1.05), np.array([[2.05, 1.05]]))
    before = g.log_odds.copy()
    allocated, pool = g.tiles_allocated, g.pool
    g.embed(8, 4, 80, 40)
    assert (g.width, g.height) == (80, 40)
    assert math.isclose(g.origin_x_m, -0.8) and math.isclose(g.origin_y_m, -0.4)
    np.testing.assert_array_equal(g.log_odds[4:24, 8:60], before)
    assert np.all(g.log_odds[:4] == 0.0) and np.all(g.log_odds[:, :8] == 0.0)
    assert g.world_to_cell(np.array([[2.05, 1.05]])).tolist() == [[28, 14]]
    assert g.tiles_allocated == allocated and g.pool is pool  # nothing was copied
    with pytest.raises(ValueError, match="whole tiles"):
        g.embed(2, 0, 84, 40)


def test_tiles_are_allocated_only_where_scans_reach() -> None:
    g = _grid(width=64, tile_cells=8)
    assert g.tiles_allocated == 0
    g.update_scan((0.05, 0.05), np.array([[0.45, 0.05]]))  # cells 0..4 of row 0: one tile
    assert g.tiles_allocated == 1
    assert g.nbytes < 2 * 9 * 9 * 2 + g.table.nbytes + 1


def test_the_apron_keeps_the_bilinear_neighbourhood_in_one_tile() -> None:
    """A point whose 2 x 2 cells straddle four tiles reads the same values as a dense grid, in
    whatever order the tiles were written."""
    from onboard.slam.matcher import occupancy_at

    rng = np.random.default_rng(7)
    for order in range(3):
        g = _grid(width=64, tile_cells=8)
        origins = [(1.55, 1.55), (0.45, 0.45), (3.0, 1.0)]
        for k in np.roll(np.arange(3), order):
            ends = rng.uniform(0.0, [6.3, 1.9], size=(200, 2))
            g.update_scan(origins[k], ends)
        prob = g.prob.astype(np.float64)
        xy = rng.uniform(0.0, [6.4, 2.0], size=(2000, 2))
        u = xy[:, 0] / 0.1 - 0.5
        v = xy[:, 1] / 0.1 - 0.5
        inside = (u >= 0) & (u < 63) & (v >= 0) & (v < 19)
        u0, v0 = np.floor(u[inside]).astype(int), np.floor(v[inside]).astype(int)
        fu, fv = u[inside] - u0, v[inside] - v0
        dense = (1 - fv) * ((1 - fu) * prob[v0, u0] + fu * prob[v0, u0 + 1]) + fv * (
            (1 - fu) * prob[v0 + 1, u0] + fu * prob[v0 + 1, u0 + 1]
        )
        np.testing.assert_allclose(occupancy_at(g, xy)[inside], dense, rtol=1e-6)


def _pooled(fine: np.ndarray) -> np.ndarray:
    """The coarser level's rule on a whole grid: max of the 2 x 2 if any is occupied, else min."""
    h, w = fine.shape
    blocks = fine.reshape(h // 2, 2, w // 2, 2)
    high, low = blocks.max(axis=(1, 3)), blocks.min(axis=(1, 3))
    pooled: np.ndarray = np.where(high > 0.0, high, low)
    return pooled


@pytest.fixture(params=[None, 251], ids=["steps-default", "steps-of-251"])
def chunk(request: pytest.FixtureRequest, monkeypatch: pytest.MonkeyPatch) -> None:
    """The ray update and pooling in their default steps, and in steps of 251 samples (every
    scan then crosses many steps: repeats across steps, occupied cells in later steps)."""
    from onboard.slam import grid as grid_module

    if request.param is not None:
        monkeypatch.setattr(grid_module, "CHUNK_SAMPLES", request.param)


@pytest.mark.usefixtures("chunk")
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


@pytest.mark.usefixtures("chunk")
def test_tiled_cells_equal_a_dense_float32_grid_to_the_bit() -> None:
    """The codes stand for the very float32 values a dense grid computes, scan after scan."""
    from onboard.slam.grid import _probability
    from onboard.slam.raycast import trace_rays

    g = _grid(width=64, tile_cells=8)
    dense = np.zeros((20, 64), dtype=np.float32)
    rng = np.random.default_rng(11)
    for _ in range(40):
        origin = (float(rng.uniform(0.5, 5.9)), float(rng.uniform(0.3, 1.7)))
        ends = rng.uniform(-0.5, [6.9, 2.5], size=(150, 2))
        start = g.world_to_cell(np.array([origin]))[0]
        free, occ = trace_rays((int(start[0]), int(start[1])), g.world_to_cell(ends), 64, 20)
        occ = np.unique(occ)
        free = np.setdiff1d(np.unique(free), occ)
        flat = dense.reshape(-1)
        for cells, add in ((free, L_FREE), (occ, L_OCC)):
            values = flat[cells]
            values += np.float32(add)
            np.clip(values, np.float32(-3.0), np.float32(3.0), out=values)
            flat[cells] = values
        g.update_scan(origin, ends)
        np.testing.assert_array_equal(g.log_odds, dense)
    np.testing.assert_array_equal(g.prob, _probability(dense))


def test_a_full_code_book_takes_the_nearest_known_value(monkeypatch: pytest.MonkeyPatch) -> None:
    from onboard.slam import grid as grid_module

    codes = grid_module.LogOddsCodes(L_FREE, L_OCC, 3.0)
    monkeypatch.setattr(grid_module, "MAX_CODES", 3)
    known = codes.intern(np.array([-1.0, 2.0], dtype=np.float32))
    assert len(codes) == 3 and known.tolist() == [1, 2]
    assert codes.intern(np.array([1.9, -0.8, 0.1], dtype=np.float32)).tolist() == [2, 1, 0]
    assert len(codes) == 3


def _long_scan() -> tuple[MultiLevelMap, np.ndarray]:
    """A 48 m map at 0.025 m and a 1600-beam scan to walls about 20 m away all round: about
    a million cells change, as a scan of a large hall does."""
    m = MultiLevelMap(SlamParams(map_size_m=(48.0, 48.0), map_grows=False), 0.0, 0.0)
    angles = np.linspace(-math.pi, math.pi, 1600, endpoint=False)
    r = 20.0 + 0.5 * np.sin(7 * angles)
    return m, np.stack([r * np.cos(angles), r * np.sin(angles)], axis=1)


def test_a_long_scan_updates_the_map_in_a_small_working_set() -> None:
    """The ray update works in steps: its arrays are a few MiB, not a dozen scan-sized ones
    (79 MiB when the scan was traced and written at once), so the allocator has no
    scan-sized buffers to keep."""
    m, ends = _long_scan()
    m.integrate((0.0, 0.0), ends)  # the scratch is sized on the first scan
    tracemalloc.start()
    try:
        before, _ = tracemalloc.get_traced_memory()
        tracemalloc.reset_peak()
        m.integrate((0.0, 0.0), ends)
        after, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak - before < 10 * 2**20
    assert after - before < 64 * 2**10


def test_the_scratch_holds_two_bytes_per_cell_of_the_scans_reach() -> None:
    """A byte mark per finest cell and an int32 index per level-1 cell of the scan's box
    (was an int32 index per finest cell)."""
    m, ends = _long_scan()
    m.integrate((0.0, 0.0), ends)
    side = 2 * 20.5 / 0.025 + 1  # the box of the end points, cells
    assert m.scratch_bytes <= 2.05 * side * side


def test_memory_stays_flat_over_repeated_scans() -> None:
    """Once the map stops growing (and its cells have taken every value these scans give
    them), a scan allocates nothing that outlives it."""
    params = SlamParams(map_size_m=(12.8, 12.8), map_grows=False)
    m = MultiLevelMap(params, 0.0, 0.0)
    rng = np.random.default_rng(5)
    angles = np.linspace(-math.pi, math.pi, 720, endpoint=False)
    far = 9.0  # beyond the grid all round: the scratch gets the whole grid's size at once
    m.integrate((0.0, 0.0), np.stack([far * np.cos(angles), far * np.sin(angles)], 1))
    scans = []
    for _ in range(3):
        origin = (float(rng.uniform(-1, 1)), float(rng.uniform(-1, 1)))
        r = rng.uniform(1.0, 5.5, angles.shape[0])
        ends = np.stack([origin[0] + r * np.cos(angles), origin[1] + r * np.sin(angles)], 1)
        scans.append((origin, ends))
    for _ in range(25):
        for origin, ends in scans:
            m.integrate(origin, ends)
    codes = len(m.fine.codes)
    tracemalloc.start()
    try:
        for _ in range(10):
            for origin, ends in scans:
                m.integrate(origin, ends)
        kept, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(m.fine.codes) == codes  # no new log-odds value: the code book did not grow
    assert kept < 4 * 2**10
