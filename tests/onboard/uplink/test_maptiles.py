"""MapTiles: a change found by diff (in a worker) and applied later gives what update gives."""

from __future__ import annotations

import numpy as np
import pytest

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.uplink.maptiles import MapTiles


def _view(cells: np.ndarray, origin_x_m: float = 0.0) -> OccupancyView:
    return OccupancyView(
        cells=cells, resolution_m=0.05, origin_x_m=origin_x_m, origin_y_m=0.0, version=0
    )


def _maps() -> list[OccupancyView]:
    rng = np.random.default_rng(4)
    cells = np.full((100, 130), CELL_UNKNOWN, dtype=np.int8)
    out = []
    for k in range(6):
        cells = cells.copy()
        iy, ix = rng.integers(0, 100, 5), rng.integers(0, 130, 5)
        cells[iy, ix] = CELL_OCCUPIED if k % 2 else CELL_FREE
        out.append(_view(cells, origin_x_m=-1.6 if k == 4 else 0.0))
    out.append(out[-1])  # unchanged
    return out


def test_diff_then_apply_matches_update_version_for_version() -> None:
    direct, split = MapTiles(32), MapTiles(32)
    for view in _maps():
        change = split.diff(view)
        assert split.apply(change) == direct.update(view)
        assert split.version == direct.version
        for since in (None, 0, 1, split.version - 1):
            (ma, fa), (mb, fb) = direct.build(since, 1.0), split.build(since, 1.0)
            assert ma == mb and fa == fb


def test_the_applied_map_stays_while_the_next_diff_runs() -> None:
    tiles = MapTiles(32)
    maps = _maps()
    tiles.update(maps[0])
    before = tiles.build(None, 0.0)
    change = tiles.diff(maps[1])  # as a worker would, before the loop applies it
    assert tiles.build(None, 0.0) == before
    assert tiles.apply(change)
    assert tiles.build(None, 0.0) != before


def test_a_map_too_large_is_refused_by_diff() -> None:
    with pytest.raises(ValueError, match="cannot be sent"):
        MapTiles(32).diff(_view(np.zeros((1, 70000), dtype=np.int8)))
