"""Occupancy maps in the ROS map_server format: a PGM image and a YAML description (DESIGN §9).

Pure functions on bytes and str, shared by the robot (``onboard.mapstore``) and the host tools.

Cells are ROS occupancy values in an int8 array indexed ``[iy, ix]`` with row 0 at the *bottom*
(world y grows with the row): -1 unknown, 0 free, 100 occupied. The PGM's row 0 is the *top*, so
the image is the array flipped upside down. Writing uses 254 for free, 0 for occupied, 205 for
unknown (map_saver's values). Reading follows map_server: with p = (255 − v) / 255 (or v / 255
when ``negate: 1``), trinary mode gives occupied if p > occupied_thresh, free if
p < free_thresh, else unknown; scale mode gives the value 99·(p − free)/(occ − free) in between;
raw mode takes the pixel values as they are. ``free_thresh`` is 0.196 by default, not 0.25,
so that 205 (p = 0.196) reads back as unknown.

The YAML parser reads the flat subset map_server files use (``key: value`` lines, ``[a, b, c]``
lists, ``#`` comments, quoted strings). Every malformed input raises :class:`MapFileError`.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

UNKNOWN = -1
FREE = 0
OCCUPIED = 100

PGM_FREE = 254
PGM_OCCUPIED = 0
PGM_UNKNOWN = 205

MODES = ("trinary", "scale", "raw")


class MapFileError(ValueError):
    """A map file (PGM or YAML) is malformed or inconsistent; the message says what and where."""


@dataclass(frozen=True, slots=True)
class MapMetadata:
    """The YAML half of a map: image file name (relative to the YAML file's folder or absolute),
    cell size in metres, the world pose of the lower-left pixel's corner (x_m, y_m, yaw_rad),
    and the pixel interpretation."""

    image: str
    resolution_m: float
    origin: tuple[float, float, float]
    negate: bool = False
    occupied_thresh: float = 0.65
    free_thresh: float = 0.196
    mode: str = "trinary"

    def __post_init__(self) -> None:
        if not self.image:
            raise MapFileError("image must be a file name")
        if not (math.isfinite(self.resolution_m) and self.resolution_m > 0.0):
            raise MapFileError(f"resolution must be a positive number, got {self.resolution_m}")
        if len(self.origin) != 3 or not all(math.isfinite(v) for v in self.origin):
            raise MapFileError("origin must be three finite numbers [x, y, yaw]")
        if not 0.0 <= self.free_thresh < self.occupied_thresh <= 1.0:
            raise MapFileError("need 0 <= free_thresh < occupied_thresh <= 1")
        if self.mode not in MODES:
            raise MapFileError(f"mode must be one of {', '.join(MODES)}, got {self.mode!r}")


# ----- PGM -------------------------------------------------------------------------------------


def encode_pgm(cells: npt.NDArray[np.int8], comment: str = "") -> bytes:
    """A binary (P5) PGM of ROS cells ``[iy, ix]`` (row 0 at the bottom), map_saver's values.

    Values from 65 (map_saver's thresholds) are written occupied, 0..25 free, the rest unknown.
    """
    arr = np.asarray(cells)
    if arr.ndim != 2 or arr.shape[0] == 0 or arr.shape[1] == 0:
        raise MapFileError("cells must be a non-empty 2-D array")
    arr = arr.astype(np.int16)
    img = np.full(arr.shape, PGM_UNKNOWN, dtype=np.uint8)
    img[(arr >= 0) & (arr <= 25)] = PGM_FREE
    img[arr >= 65] = PGM_OCCUPIED
    img = img[::-1]
    height, width = arr.shape
    head = "P5\n"
    for line in comment.splitlines():
        head += f"# {line}\n"
    head += f"{width} {height}\n255\n"
    return head.encode("ascii") + np.ascontiguousarray(img).tobytes()


_PGM_TOKEN = re.compile(rb"(?:\s|#[^\n\r]*[\n\r])*(\S+)")


def decode_pgm(data: bytes) -> tuple[npt.NDArray[np.uint16], int]:
    """Pixels of a P5 (binary) or P2 (ASCII) PGM as stored (row 0 = top), and the maxval."""
    if data[:2] not in (b"P5", b"P2"):
        raise MapFileError("not a PGM image (expected magic P5 or P2)")
    pos = 2
    fields: list[int] = []
    for _ in range(3):
        m = _PGM_TOKEN.match(data, pos)
        if m is None:
            raise MapFileError("PGM header is truncated")
        try:
            fields.append(int(m.group(1)))
        except ValueError:
            raise MapFileError(f"PGM header field {m.group(1)!r} is not a number") from None
        pos = m.end()
    width, height, maxval = fields
    if width <= 0 or height <= 0 or width * height > 400_000_000:
        raise MapFileError(f"PGM size {width} x {height} is not usable")
    if not 0 < maxval < 65536:
        raise MapFileError(f"PGM maxval {maxval} is out of range")
    count = width * height
    if data[:2] == b"P5":
        if pos >= len(data) or not data[pos : pos + 1].isspace():
            raise MapFileError("PGM header must end with one whitespace byte")
        pos += 1
        dtype = np.dtype(np.uint8) if maxval < 256 else np.dtype(">u2")
        need = count * dtype.itemsize
        if len(data) - pos < need:
            raise MapFileError(f"PGM pixel data is truncated ({len(data) - pos} of {need} bytes)")
        pix = np.frombuffer(data, dtype=dtype, count=count, offset=pos).astype(np.uint16)
    else:
        try:
            values = [int(v) for v in data[pos:].split()[:count]]
        except ValueError:
            raise MapFileError("P2 PGM pixel data holds a non-number") from None
        if len(values) < count:
            raise MapFileError(f"PGM pixel data is truncated ({len(values)} of {count} values)")
        pix = np.array(values, dtype=np.int64)
        if pix.min() < 0:
            raise MapFileError("PGM pixel values must not be negative")
        pix = pix.astype(np.uint16)
    if int(pix.max()) > maxval:
        raise MapFileError("PGM pixel value exceeds maxval")
    return pix.reshape(height, width), maxval


def cells_from_pixels(
    pixels: npt.NDArray[np.uint16], maxval: int, meta: MapMetadata
) -> npt.NDArray[np.int8]:
    """ROS cells ``[iy, ix]`` (row 0 at the bottom) from PGM pixels, as map_server reads them."""
    pix = np.asarray(pixels, dtype=np.float64)[::-1]
    if meta.mode == "raw":
        raw = np.clip(pix, 0, 255)
        out = np.where(raw > 100, UNKNOWN, raw).astype(np.int8)
        return np.ascontiguousarray(out)
    p = pix / maxval if meta.negate else (maxval - pix) / maxval
    out = np.full(p.shape, UNKNOWN, dtype=np.int8)
    out[p > meta.occupied_thresh] = OCCUPIED
    out[p < meta.free_thresh] = FREE
    if meta.mode == "scale":
        mid = (p >= meta.free_thresh) & (p <= meta.occupied_thresh)
        scaled = 99.0 * (p - meta.free_thresh) / (meta.occupied_thresh - meta.free_thresh)
        out[mid] = np.clip(np.rint(scaled[mid]), 1, 99).astype(np.int8)
    return np.ascontiguousarray(out)


# ----- YAML ------------------------------------------------------------------------------------


def _format_float(v: float) -> str:
    text = repr(float(v))
    return "0.0" if text == "-0.0" else text


def encode_yaml(meta: MapMetadata) -> str:
    """The map_server YAML text of a map's metadata."""
    ox, oy, oyaw = meta.origin
    return (
        f"image: {meta.image}\n"
        f"mode: {meta.mode}\n"
        f"resolution: {_format_float(meta.resolution_m)}\n"
        f"origin: [{_format_float(ox)}, {_format_float(oy)}, {_format_float(oyaw)}]\n"
        f"negate: {1 if meta.negate else 0}\n"
        f"occupied_thresh: {_format_float(meta.occupied_thresh)}\n"
        f"free_thresh: {_format_float(meta.free_thresh)}\n"
    )


def _strip_comment(line: str) -> str:
    out, quote = [], ""
    for ch in line:
        if quote:
            if ch == quote:
                quote = ""
        elif ch in "'\"":
            quote = ch
        elif ch == "#":
            break
        out.append(ch)
    return "".join(out).strip()


def _unquote(text: str) -> str:
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def _number(key: str, text: str) -> float:
    try:
        value = float(_unquote(text))
    except ValueError:
        raise MapFileError(f"{key}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise MapFileError(f"{key}: {text!r} is not a finite number")
    return value


def decode_yaml(text: str) -> MapMetadata:
    """Parse map_server YAML text; missing optional keys take map_server's defaults."""
    values: dict[str, str] = {}
    for number, raw_line in enumerate(text.splitlines(), start=1):
        line = _strip_comment(raw_line)
        if not line or line in ("---", "..."):
            continue
        key, sep, value = line.partition(":")
        key = key.strip()
        if not sep or not key or " " in key:
            raise MapFileError(f"line {number}: expected 'key: value', got {raw_line.strip()!r}")
        if key in values:
            raise MapFileError(f"line {number}: key {key!r} appears twice")
        values[key] = value.strip()
    for required in ("image", "resolution", "origin"):
        if required not in values or not values[required]:
            raise MapFileError(f"map YAML lacks {required!r}")
    origin_text = values["origin"]
    if not (origin_text.startswith("[") and origin_text.endswith("]")):
        raise MapFileError(f"origin must be a list [x, y, yaw], got {origin_text!r}")
    parts = [v.strip() for v in origin_text[1:-1].split(",")]
    if len(parts) != 3:
        raise MapFileError(f"origin must have three numbers, got {origin_text!r}")
    origin = (
        _number("origin", parts[0]),
        _number("origin", parts[1]),
        _number("origin", parts[2]),
    )
    negate_text = _unquote(values.get("negate", "0")).lower()
    if negate_text in ("0", "false", "no"):
        negate = False
    elif negate_text in ("1", "true", "yes"):
        negate = True
    else:
        raise MapFileError(f"negate must be 0 or 1, got {values['negate']!r}")
    return MapMetadata(
        image=_unquote(values["image"]),
        resolution_m=_number("resolution", values["resolution"]),
        origin=origin,
        negate=negate,
        occupied_thresh=_number("occupied_thresh", values.get("occupied_thresh", "0.65")),
        free_thresh=_number("free_thresh", values.get("free_thresh", "0.196")),
        mode=_unquote(values.get("mode", "trinary")),
    )


# ----- both halves -----------------------------------------------------------------------------


def encode_map(
    cells: npt.NDArray[np.int8],
    resolution_m: float,
    origin_x_m: float,
    origin_y_m: float,
    image_name: str,
) -> tuple[bytes, str]:
    """(PGM bytes, YAML text) of a map whose cell [0, 0] has its lower-left corner at the origin."""
    meta = MapMetadata(
        image=image_name, resolution_m=resolution_m, origin=(origin_x_m, origin_y_m, 0.0)
    )
    return encode_pgm(cells), encode_yaml(meta)


def decode_map(pgm: bytes, meta: MapMetadata) -> npt.NDArray[np.int8]:
    """ROS cells ``[iy, ix]`` (row 0 at the bottom) from a PGM and its metadata."""
    if meta.origin[2] != 0.0:
        raise MapFileError("maps with a rotated origin (yaw != 0) are not supported")
    pixels, maxval = decode_pgm(pgm)
    return cells_from_pixels(pixels, maxval, meta)
