"""MapAssembler: full maps, diffs, and frames that do not belong."""

from __future__ import annotations

import numpy as np
import pytest

from hostlink.mapstate import MapAssembler
from protocol import uplink as u


def _meta(version: int, tiles: list[int], full: bool) -> u.MapMessage:
    return u.MapMessage(stamp_s=0.0, version=version, resolution_m=0.1, origin_x_m=0.0,
                        origin_y_m=0.0, width=20, height=10, tile_size_cells=8, full=full,
                        tiles=tiles)  # fmt: skip


def _frame(version: int, index: int, value: int) -> bytes:
    ix0, iy0, w, h = u.tile_bounds(index, 20, 10, 8)
    cells = np.full((h, w), value, dtype=np.int8)
    return u.encode_map_tile(u.MapTile(version, index, ix0, iy0, cells))


def test_full_then_diff() -> None:
    asm = MapAssembler()
    asm.apply_message(_meta(1, [0, 5], full=True))
    assert not asm.complete
    asm.apply_frame(_frame(1, 0, 0))
    asm.apply_frame(_frame(1, 5, 100))
    assert asm.complete
    snap = asm.snapshot()
    assert snap is not None and snap.version == 1
    assert snap.cells[0, 0] == 0 and snap.cells[9, 19] == 100 and snap.cells[0, 10] == -1
    asm.apply_message(_meta(2, [1], full=False))
    asm.apply_frame(_frame(2, 1, 100))
    snap = asm.snapshot()
    assert snap is not None and snap.cells[0, 10] == 100 and snap.cells[0, 0] == 0


def test_refuses_what_does_not_belong() -> None:
    asm = MapAssembler()
    with pytest.raises(u.UplinkError):
        asm.apply_message(_meta(1, [0], full=False))  # a diff before any full map
    with pytest.raises(u.UplinkError):
        asm.apply_frame(_frame(1, 0, 0))  # a tile before its message
    asm.apply_message(_meta(1, [0], full=True))
    with pytest.raises(u.UplinkError):
        asm.apply_frame(_frame(2, 0, 0))  # wrong version
    with pytest.raises(u.UplinkError):
        asm.apply_frame(_frame(1, 3, 0))  # not announced
