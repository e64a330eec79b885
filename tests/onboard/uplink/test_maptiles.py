"""MapTiles: the tiles the SLAM's changed blocks touch are exactly the tiles that changed, growth
becomes new tiles, a client that joins late gets the whole map once."""

from __future__ import annotations

import numpy as np
import pytest

from hostlink.mapstate import MapAssembler
from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView, Pose2D
from onboard.slam import HectorSlam, SlamParams
from onboard.uplink.maptiles import MapTiles
from protocol.uplink import MapMessage, parse_server_message
from tests.onboard.slam.synthetic import make_scan, office_world


def _view(cells: np.ndarray, origin_x_m: float = 0.0) -> OccupancyView:  # type: ignore[type-arg]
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
        out.append(_view(cells))
    grown = np.full((100, 162), CELL_UNKNOWN, dtype=np.int8)  # 32 cells more on the left
    grown[:, 32:] = out[-1].cells
    grown[50, 3] = CELL_OCCUPIED
    out.append(_view(grown, origin_x_m=-1.6))
    out.append(out[-1])  # unchanged
    return out


def _feed(asm: MapAssembler, built: tuple[MapMessage, list[bytes]]) -> MapMessage:
    message, frames = built
    parsed = parse_server_message(message.model_dump_json())  # as a client receives it
    assert isinstance(parsed, MapMessage)
    asm.apply_message(parsed)
    for frame in frames:
        asm.apply_frame(frame)
    assert asm.complete
    return parsed


def test_a_client_rebuilds_every_version_and_growth_is_not_a_full_map() -> None:
    tiles = MapTiles(32)
    client = MapAssembler()
    version: int | None = None
    for view in _maps():
        changed = tiles.update(view)
        assert changed == (tiles.version != version)
        if not changed:
            continue
        message = _feed(client, tiles.build(version, 1.0))
        assert message.full == (version is None)  # the first map only: growth is new tiles
        version = message.version
        snap = client.snapshot()
        assert snap is not None
        np.testing.assert_array_equal(snap.cells, view.cells)
        assert (snap.origin_x_m, snap.origin_y_m) == (view.origin_x_m, view.origin_y_m)
    grown = tiles.build(version - 1 if version else None, 1.0)[0]
    assert grown.tiles == [(-1, 1)]  # lattice x -32..-1, row 50 // 32 = 1: the new tile only


def test_a_late_client_gets_the_whole_map_once_without_unknown_tiles() -> None:
    tiles = MapTiles(32)
    for view in _maps():
        tiles.update(view)
    message, frames = tiles.build(None, 0.0)
    assert message.full and len(frames) == len(message.tiles)
    late = MapAssembler()
    _feed(late, (message, frames))
    snap = late.snapshot()
    assert snap is not None
    np.testing.assert_array_equal(snap.cells, _maps()[-1].cells)
    every = 4 * 6  # tiles over the 100 x 162 grid at lattice x -32..129
    assert len(frames) < every
    again, frames = tiles.build(message.version, 0.0)
    assert not again.full and frames == []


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


def test_the_slams_changed_blocks_find_every_changed_tile_as_the_map_grows() -> None:
    """A map that starts 6 m wide and grows: at every map update, the diff over the tiles the
    changed blocks touch gives the same frames as the diff over every tile."""
    params = SlamParams(map_size_m=(6.0, 6.0), map_growth_step_m=2.0)
    world = office_world()
    poses = [Pose2D(-2.0 + 0.25 * k, -0.5 + 0.05 * k, 0.1 * k) for k in range(50)]
    slam = HectorSlam(params, poses[0])
    guided, every = MapTiles(64), MapTiles(64)
    client = MapAssembler()
    version: int | None = None
    rng = np.random.default_rng(3)
    sizes = set()
    for k, pose in enumerate(poses):
        update = slam.process_scan(make_scan(world, pose, 0.1 * k, rng, range_max_m=6.0))
        if not update.map_updated:
            continue
        view = slam.occupancy_view(0.05)
        sizes.add(view.shape)
        a = guided.diff(view, slam.changed_blocks)
        b = every.diff(view)
        assert a.frames == b.frames and a.version == b.version
        guided.apply(a)
        every.apply(b)
        message = _feed(client, guided.build(version, 0.0))
        assert message.full == (version is None)
        version = message.version
        snap = client.snapshot()
        assert snap is not None
        np.testing.assert_array_equal(snap.cells, view.cells)
    assert len(sizes) >= 3  # the map grew at least twice
