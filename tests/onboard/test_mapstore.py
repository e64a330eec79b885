"""Map files on disk: atomic writes, save -> load round trip, clear errors for bad files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from onboard.errors import MapQuotaExceeded
from onboard.mapstore import (
    atomic_write_bytes,
    check_quota,
    clean_map_directory,
    load_map,
    map_directory_bytes,
    save_map,
)
from protocol.mapfile import MapFileError


def _view() -> OccupancyView:
    rng = np.random.default_rng(3)
    cells = rng.choice(
        np.array([CELL_UNKNOWN, CELL_FREE, CELL_OCCUPIED], dtype=np.int8), size=(37, 53)
    )
    return OccupancyView(cells=cells, resolution_m=0.05, origin_x_m=-1.3, origin_y_m=2.45)


def test_save_load_round_trip_keeps_every_cell_class(tmp_path: Path) -> None:
    view = _view()
    image = save_map(view, tmp_path / "lab.yaml")
    assert image == tmp_path / "lab.1.pgm"
    back = load_map(tmp_path / "lab.yaml")
    np.testing.assert_array_equal(back.cells, view.cells)
    assert back.resolution_m == view.resolution_m
    assert (back.origin_x_m, back.origin_y_m) == (view.origin_x_m, view.origin_y_m)
    assert not list(tmp_path.glob("*.tmp"))


def test_atomic_write_replaces_and_leaves_no_temp_files(tmp_path: Path) -> None:
    target = tmp_path / "f.bin"
    atomic_write_bytes(target, b"one")
    atomic_write_bytes(target, b"two")
    assert target.read_bytes() == b"two"
    assert [p.name for p in tmp_path.iterdir()] == ["f.bin"]


def test_missing_or_broken_files_give_map_file_errors(tmp_path: Path) -> None:
    with pytest.raises(MapFileError, match="cannot read"):
        load_map(tmp_path / "none.yaml")
    save_map(_view(), tmp_path / "m.yaml")
    (tmp_path / "m.1.pgm").write_bytes(b"P5\n53 37\n255\n\x00\x00")
    with pytest.raises(MapFileError, match="truncated"):
        load_map(tmp_path / "m.yaml")
    (tmp_path / "m.1.pgm").unlink()
    with pytest.raises(MapFileError, match="image"):
        load_map(tmp_path / "m.yaml")
    (tmp_path / "bad.yaml").write_text("image: m.pgm\nresolution: zero\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFileError, match="resolution"):
        load_map(tmp_path / "bad.yaml")


def test_image_name_must_be_plain(tmp_path: Path) -> None:
    with pytest.raises(MapFileError):
        save_map(_view(), tmp_path / "m.yaml", image_name="../x.pgm")


def test_each_save_replaces_the_pair_and_removes_the_old_image(tmp_path: Path) -> None:
    first, second = _view(), _view()
    second.cells[0, 0] = CELL_OCCUPIED if first.cells[0, 0] != CELL_OCCUPIED else CELL_FREE
    assert save_map(first, tmp_path / "lab.yaml").name == "lab.1.pgm"
    assert save_map(second, tmp_path / "lab.yaml").name == "lab.2.pgm"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lab.2.pgm", "lab.yaml"]
    np.testing.assert_array_equal(load_map(tmp_path / "lab.yaml").cells, second.cells)


def test_a_save_killed_before_the_yaml_leaves_the_old_pair_intact(tmp_path: Path) -> None:
    old = _view()
    save_map(old, tmp_path / "lab.yaml")
    # what SIGKILL between the image's rename and the YAML's leaves: a new image and a temp file
    (tmp_path / "lab.2.pgm").write_bytes(b"P5\n53 37\n255\n")
    (tmp_path / ".lab.yaml.x1y2.tmp").write_bytes(b"image: lab.2.pgm\n")
    np.testing.assert_array_equal(load_map(tmp_path / "lab.yaml").cells, old.cells)
    removed = clean_map_directory(tmp_path)
    assert sorted(p.name for p in removed) == [".lab.yaml.x1y2.tmp", "lab.2.pgm"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["lab.1.pgm", "lab.yaml"]
    # a later save never reuses an orphan's name
    (tmp_path / "lab.2.pgm").write_bytes(b"orphan")
    assert save_map(old, tmp_path / "lab.yaml").name == "lab.3.pgm"


def test_the_quota_refuses_a_save_that_would_exceed_it(tmp_path: Path) -> None:
    view = _view()
    save_map(view, tmp_path / "a.yaml")
    used = map_directory_bytes(tmp_path)
    # replacing a map frees its own pair: allowed at the same size
    check_quota(view, tmp_path / "a.yaml", used + 600)
    with pytest.raises(MapQuotaExceeded, match="quota"):
        check_quota(view, tmp_path / "b.yaml", used + 600)
    check_quota(view, tmp_path / "b.yaml", 3 * used)
