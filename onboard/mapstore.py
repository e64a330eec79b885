"""Saving and loading maps as files: ROS map_server PGM + YAML, written atomically (DESIGN §9).

A file is written to a temporary file in the same folder, flushed to disk (fsync), renamed over
the target and the folder fsynced, so a reader or a power cut sees either the old file or the new
one, never half of one. Errors (unreadable, malformed or inconsistent files) raise
:class:`protocol.mapfile.MapFileError` naming the path.

The pair is atomic too: the YAML is the manifest, written last, and each save writes a new image
``NAME.N.pgm`` (N one more than the image the current YAML names) that no YAML names yet. Until
the YAML's rename a reader gets the old YAML and the old image, both intact; after it, the new
pair; the old image is removed only then. :func:`clean_map_directory` (at the service's start)
removes what a crash can leave: temporary files and versioned images that no YAML names.
:func:`check_quota` refuses a save that would take the folder above its quota.
"""

from __future__ import annotations

import contextlib
import os
import re
import tempfile
from pathlib import Path

from onboard.datatypes import OccupancyView
from onboard.errors import MapQuotaExceeded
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
    """Write ``view`` as ``yaml_path`` plus its PGM; returns the image's path.

    By default the image is ``STEM.N.pgm``, a new name each save, and the pair is replaced
    atomically (the module's docstring); an explicit ``image_name`` is written in place, then
    the YAML. Occupied, free and unknown cells survive a save/load round trip.
    """
    yaml_path = Path(yaml_path)
    previous = _named_image(yaml_path)
    if image_name is None:
        name = f"{yaml_path.stem}.{_next_version(yaml_path, previous)}.pgm"
    else:
        name = image_name
    if not name or Path(name).name != name:
        raise MapFileError(f"image_name must be a plain file name, got {name!r}")
    pgm, text = encode_map(view.cells, view.resolution_m, view.origin_x_m, view.origin_y_m, name)
    image_path = yaml_path.parent / name
    atomic_write_bytes(image_path, pgm)
    atomic_write_bytes(yaml_path, text.encode("utf-8"))
    if previous is not None and previous != name and _VERSIONED.fullmatch(previous):
        with contextlib.suppress(OSError):
            (yaml_path.parent / previous).unlink()
    return image_path


_VERSIONED = re.compile(r"(?P<stem>.+)\.(?P<n>[0-9]+)\.pgm")


def _named_image(yaml_path: Path) -> str | None:
    """The image file name the YAML at ``yaml_path`` names (None: no readable YAML)."""
    try:
        meta = decode_yaml(yaml_path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, MapFileError):
        return None
    return Path(meta.image).name


def _next_version(yaml_path: Path, previous: str | None) -> int:
    match = _VERSIONED.fullmatch(previous or "")
    n = int(match["n"]) + 1 if match and match["stem"] == yaml_path.stem else 1
    while (yaml_path.parent / f"{yaml_path.stem}.{n}.pgm").exists():
        n += 1  # an orphan from a crash: never overwrite a file
    return n


def clean_map_directory(directory: Path) -> list[Path]:
    """Remove what an interrupted save leaves in ``directory``: temporary files and versioned
    images (``NAME.N.pgm``) that no YAML there names. Returns the removed paths."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    named = {_named_image(p) for p in directory.glob("*.yaml")}
    removed = []
    for path in directory.iterdir():
        stale = path.name.startswith(".") and path.name.endswith(".tmp")
        orphan = _VERSIONED.fullmatch(path.name) is not None and path.name not in named
        if (stale or orphan) and path.is_file():
            with contextlib.suppress(OSError):
                path.unlink()
                removed.append(path)
    return removed


def map_directory_bytes(directory: Path) -> int:
    """Bytes of the regular files in ``directory`` (0 if it does not exist)."""
    total = 0
    with contextlib.suppress(OSError):
        for entry in os.scandir(directory):
            if entry.is_file(follow_symlinks=False):
                total += entry.stat(follow_symlinks=False).st_size
    return total


def check_quota(view: OccupancyView, yaml_path: Path, quota_bytes: int) -> None:
    """Raise :class:`onboard.errors.MapQuotaExceeded` if saving ``view`` as ``yaml_path``
    would leave its folder above ``quota_bytes`` (the pair it replaces is counted as freed)."""
    yaml_path = Path(yaml_path)
    rows, cols = view.cells.shape
    needed = rows * cols + 64 + 512  # P5 image: one byte a cell, its header; the YAML
    freed = 0
    previous = _named_image(yaml_path)
    for old in (yaml_path, yaml_path.parent / previous if previous else None):
        if old is not None:
            with contextlib.suppress(OSError):
                freed += old.stat().st_size
    used = map_directory_bytes(yaml_path.parent)
    if used - freed + needed > quota_bytes:
        raise MapQuotaExceeded(
            f"saving {yaml_path.stem!r} needs {needed / 1e6:.1f} MB; the maps folder holds "
            f"{used / 1e6:.1f} MB of its {quota_bytes / 1e6:.1f} MB quota: delete old maps "
            "or raise service.map_quota_mb"
        )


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
