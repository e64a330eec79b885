"""Saving and loading maps as files: ROS map_server PGM + YAML, written atomically (DESIGN §9).

A file is written to a temporary file in the same folder, flushed to disk (fsync), renamed over
the target and the folder fsynced, so a reader or a power cut sees either the old file or the new
one, never half of one. The image is written before the YAML that names it. Errors (unreadable,
malformed or inconsistent files) raise :class:`protocol.mapfile.MapFileError` naming the path.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from onboard.datatypes import OccupancyView
from protocol.mapfile import (
    FREE,
    OCCUPIED,
    UNKNOWN,
    MapFileError,
    decode_map,
    decode_yaml,
    encode_map,
)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Replace ``path`` by ``data`` atomically (temp file + fsync + rename + folder fsync)."""
    path = Path(path)
    folder = path.parent if str(path.parent) else Path(".")
    fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as handle:
            handle.write(data)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp_name, path)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    with contextlib.suppress(OSError):
        dir_fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dir_fd)
        finally:
            os.close(dir_fd)


def save_map(view: OccupancyView, yaml_path: Path, image_name: str | None = None) -> Path:
    """Write ``view`` as ``yaml_path`` plus its PGM (default: the YAML's name with .pgm).

    Returns the image's path. Occupied, free and unknown cells survive a save/load round trip.
    """
    yaml_path = Path(yaml_path)
    name = image_name if image_name is not None else yaml_path.with_suffix(".pgm").name
    if not name or Path(name).name != name:
        raise MapFileError(f"image_name must be a plain file name, got {name!r}")
    pgm, text = encode_map(view.cells, view.resolution_m, view.origin_x_m, view.origin_y_m, name)
    image_path = yaml_path.parent / name
    atomic_write_bytes(image_path, pgm)
    atomic_write_bytes(yaml_path, text.encode("utf-8"))
    return image_path


def load_map(yaml_path: Path) -> OccupancyView:
    """Read a map_server map (YAML + PGM) into an :class:`OccupancyView` (version 0)."""
    yaml_path = Path(yaml_path)
    try:
        text = yaml_path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise MapFileError(f"{yaml_path}: cannot read the map YAML: {exc}") from exc
    try:
        meta = decode_yaml(text)
    except MapFileError as exc:
        raise MapFileError(f"{yaml_path}: {exc}") from None
    image_path = Path(meta.image)
    if not image_path.is_absolute():
        image_path = yaml_path.parent / image_path
    try:
        pgm = image_path.read_bytes()
    except OSError as exc:
        raise MapFileError(f"{yaml_path}: cannot read the map image {image_path}: {exc}") from exc
    try:
        cells = decode_map(pgm, meta)
    except MapFileError as exc:
        raise MapFileError(f"{image_path}: {exc}") from None
    # Scale/raw maps may hold graded values; the view is trinary: in-between reads unknown.
    cells[(cells > FREE) & (cells < OCCUPIED)] = UNKNOWN
    return OccupancyView(
        cells=cells,
        resolution_m=meta.resolution_m,
        origin_x_m=meta.origin[0],
        origin_y_m=meta.origin[1],
    )
