"""MapAssembler: full maps, diffs, growth, and frames that do not belong."""

from __future__ import annotations

import numpy as np
import pytest

from hostlink.mapstate import MapAssembler
from protocol import uplink as u


def _meta(
    version: int,
    tiles: list[tuple[int, int]],
    full: bool,
    origin_m: tuple[float, float] = (0.0, 0.0),
    size: tuple[int, int] = (20, 10),
) -> u.MapMessage:
    return u.MapMessage(stamp_s=0.0, version=version, resolution_m=0.1, origin_x_m=origin_m[0],
                        origin_y_m=origin_m[1], width=size[0], height=size[1], tile_size_cells=8,
                        tile_origin_x_m=0.0, tile_origin_y_m=0.0, full=full,
                        tiles=tiles)  # fmt: skip


def _frame(version: int, tx: int, ty: int, value: int) -> bytes:
    cells = np.full((8, 8), value, dtype=np.int8)
    return u.encode_map_tile(u.MapTile(version, tx, ty, cells))


def test_full_then_diff() -> None:
    asm = MapAssembler()
    asm.apply_message(_meta(1, [(0, 0), (2, 1)], full=True))
    assert not asm.complete
    asm.apply_frame(_frame(1, 0, 0, 0))
    asm.apply_frame(_frame(1, 2, 1, 100))
    assert asm.complete
    snap = asm.snapshot()
    assert snap is not None and snap.version == 1
    assert snap.cells[0, 0] == 0 and snap.cells[9, 19] == 100 and snap.cells[0, 10] == -1
    asm.apply_message(_meta(2, [(1, 0)], full=False))
    asm.apply_frame(_frame(2, 1, 0, 100))
    snap = asm.snapshot()
    assert snap is not None and snap.cells[0, 10] == 100 and snap.cells[0, 0] == 0


def test_a_diff_with_a_larger_grid_grows_it_in_place() -> None:
    asm = MapAssembler()
    asm.apply_message(_meta(1, [(0, 0)], full=True))
    asm.apply_frame(_frame(1, 0, 0, 0))
    # The grid grows 6 cells left and 4 down: the old cells keep their world position.
    asm.apply_message(_meta(2, [(-1, -1)], full=False, origin_m=(-0.6, -0.4), size=(26, 14)))
    asm.apply_frame(_frame(2, -1, -1, 100))
    snap = asm.snapshot()
    assert snap is not None and snap.cells.shape == (14, 26)
    assert (snap.origin_x_m, snap.origin_y_m) == (-0.6, -0.4)
    np.testing.assert_array_equal(snap.cells[4:12, 6:14], 0)  # lattice cells 0..7
    np.testing.assert_array_equal(snap.cells[:4, :6], 100)  # tile (-1, -1)'s part in the grid
    assert snap.cells[13, 25] == -1


def test_refuses_what_does_not_belong() -> None:
    asm = MapAssembler()
    with pytest.raises(u.UplinkError):
        asm.apply_message(_meta(1, [(0, 0)], full=False))  # a diff before any full map
    with pytest.raises(u.UplinkError):
        asm.apply_frame(_frame(1, 0, 0, 0))  # a tile before its message
    asm.apply_message(_meta(2, [(0, 0)], full=True))
    with pytest.raises(u.UplinkError):
        asm.apply_frame(_frame(3, 0, 0, 0))  # a version after the message's
    with pytest.raises(u.UplinkError):
        asm.apply_frame(_frame(2, 1, 1, 0))  # not announced
    with pytest.raises(u.UplinkError):  # not the tile size
        asm.apply_frame(u.encode_map_tile(u.MapTile(2, 0, 0, np.zeros((4, 4), dtype=np.int8))))
    with pytest.raises(u.UplinkError, match="shrink"):
        asm.apply_message(_meta(3, [], full=False, size=(10, 10)))
    asm.apply_frame(_frame(1, 0, 0, 100))  # the map is untouched: tile (0, 0) still awaited
    snap = asm.snapshot()
    assert snap is not None and snap.version == 2 and snap.cells[0, 0] == 100 and asm.complete


def test_a_grid_off_the_lattice_is_refused_by_the_message() -> None:
    with pytest.raises(ValueError, match="whole number of cells"):
        _meta(1, [], full=True, origin_m=(0.05, 0.0))
    with pytest.raises(ValueError, match="outside the grid"):
        _meta(1, [(3, 0)], full=True)
