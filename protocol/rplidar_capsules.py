"""RPLIDAR capsule formats (EXPRESS_SCAN answers): framing checks, decoding, encoding.

Slamtec's rplidar_sdk is the reference for every bit (``sdk/include/sl_lidar_cmd.h`` for the
layouts, ``sdk/src/dataunpacker/unpacker/handler_capsules.cpp`` for the decoding); this module
reproduces its integer arithmetic, so a capsule decodes here to the same HQ nodes (angle_z_q14,
dist_mm_q2, quality, sync flag) as in the SDK. Used by :class:`protocol.rplidar.ResponseDecoder`
(framing, revolutions) and by the emulator (encoders). Pure, no I/O.

Formats (answer type, bytes, samples per capsule), integers little-endian::

    0x82 express      84   32  s1 s2, u16 start_angle_sync_q6, 16 cabins of
                               (u16 d1, u16 d2, u8 offsets_q3): d & 0xFFFC = distance_q2,
                               the angle offsets 6-bit (4 bits of the byte, 2 of the distance)
    0x84 ultra       132   96  s1 s2, u16 start, 32 u32 cabins: major 12 bit (varbitscale mm),
                               predict1, predict2 10-bit signed (-512 / 511: no return)
    0x85 dense        84   40  s1 s2, u16 start, 40 u16 distances in mm
    0x86 ultra-dense 170   64  s1 s2, u32 timestamp, u16 status, u16 start, 32 cabins of
                               (u16 q/dist/scale, u16 q/dist/scale, u8 quality high nibbles)

``s1 = 0xA0 | checksum & 0xF``, ``s2 = 0x50 | checksum >> 4``; the checksum is the XOR of the
bytes after s2 (ultra-dense: from the timestamp). Bit 15 of ``start_angle_sync_q6`` is set on
the first capsule after the scan starts (the SDK then drops the capsule before it). Bits 0..14
are the start angle in 1/64°, clockwise.

A capsule holds the samples measured from its start angle to the next capsule's: it can only
be decoded once the next capsule has arrived (:class:`CapsuleUnpacker` keeps one back). The
revolution's first sample is flagged where the interpolated angle passes 360°.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum

import numpy as np
import numpy.typing as npt

__all__ = [
    "CAPSULE_LENGTH",
    "SAMPLES_PER_CAPSULE",
    "CapsuleFormat",
    "CapsuleUnpacker",
    "HqNodes",
    "capsules_ok",
    "encode_capsules",
    "ultra_angle_offset_rad",
    "varbitscale_decode",
    "varbitscale_encode",
]

I64 = npt.NDArray[np.int64]
U8 = npt.NDArray[np.uint8]


class CapsuleFormat(IntEnum):
    """Answer types of the capsule streams."""

    EXPRESS = 0x82
    ULTRA = 0x84
    DENSE = 0x85
    ULTRA_DENSE = 0x86


CAPSULE_LENGTH: dict[int, int] = {0x82: 84, 0x84: 132, 0x85: 84, 0x86: 170}
SAMPLES_PER_CAPSULE: dict[int, int] = {0x82: 32, 0x84: 96, 0x85: 40, 0x86: 64}
_CHECKSUM_FROM: dict[int, int] = {0x82: 2, 0x84: 2, 0x85: 2, 0x86: 2}
_START_AT: dict[int, int] = {0x82: 2, 0x84: 2, 0x85: 2, 0x86: 8}
_CABINS_AT: dict[int, int] = {0x82: 4, 0x84: 4, 0x85: 4, 0x86: 10}

_FULL_Q6 = 360 << 6
_FULL_Q16 = 360 << 16
_SYNC_BIT = 0x8000
_QUALITY_DEFAULT = 0x2F << 2  # the SDK's HQ quality of a return in express/ultra/dense
# The SDK's ultra-capsule angle compensation constants, as it computes them (int casts).
_OFFSET_DEFAULT_Q16 = int(7.5 * 3.1415926535 * (1 << 16) / 180.0)
_OFFSET_FAR_Q16 = int(8 * 3.1415926535 * (1 << 16) / 180)

# Variable bit scale (SL_LIDAR_VARBITSCALE_*): scaled base, level, target base, high to low.
_VBS_SCALED = np.array([3328, 1792, 1280, 512, 0], dtype=np.int64)
_VBS_LEVEL = np.array([4, 3, 2, 1, 0], dtype=np.int64)
_VBS_TARGET = np.array([1 << 14, 1 << 12, 1 << 11, 1 << 9, 0], dtype=np.int64)
#: Largest distance (mm) a 12-bit varbitscale value carries.
VBS_MAX_MM = int(_VBS_TARGET[0] + ((4095 - _VBS_SCALED[0]) << _VBS_LEVEL[0]))
#: Largest distance (mm) each format carries; the encoder sends farther ones as no return.
_FORMAT_MAX_MM: dict[int, int] = {0x82: 0xFFFF >> 2, 0x84: VBS_MAX_MM, 0x85: 0xFFFF, 0x86: 65_000}


@dataclass(frozen=True, slots=True, eq=False)
class HqNodes:
    """Decoded samples in measurement order, as the SDK's HQ nodes.

    ``angle_q14`` u16 (degrees = value * 90 / 16384, clockwise); ``dist_q2`` u32 (mm = value /
    4, 0 = no return); ``quality`` u8 (8-bit, the SDK's); ``sync`` True on a revolution's
    first sample.
    """

    angle_q14: npt.NDArray[np.uint16]
    dist_q2: npt.NDArray[np.uint32]
    quality: npt.NDArray[np.uint8]
    sync: npt.NDArray[np.bool_]

    @property
    def size(self) -> int:
        return int(self.angle_q14.shape[0])


def _empty_nodes() -> HqNodes:
    return HqNodes(
        np.empty(0, np.uint16), np.empty(0, np.uint32), np.empty(0, np.uint8), np.empty(0, bool)
    )


def capsules_ok(capsules: U8, fmt: int) -> npt.NDArray[np.bool_]:
    """Which rows of ``capsules`` (n × length, uint8) pass the sync nibbles and checksum."""
    s1 = capsules[:, 0]
    s2 = capsules[:, 1]
    received = (s1 & 0xF) | ((s2 & 0xF) << 4)
    computed: U8 = np.bitwise_xor.reduce(capsules[:, _CHECKSUM_FROM[fmt] :], axis=1)
    ok: npt.NDArray[np.bool_] = ((s1 >> 4) == 0xA) & ((s2 >> 4) == 0x5) & (received == computed)
    return ok


def _u16(capsules: U8, at: int, count: int) -> I64:
    return (
        capsules[:, at : at + 2 * count : 2].astype(np.int64)
        | capsules[:, at + 1 : at + 2 * count : 2].astype(np.int64) << 8
    )


def _start_word(capsules: U8, fmt: int) -> I64:
    at = _START_AT[fmt]
    return capsules[:, at].astype(np.int64) | capsules[:, at + 1].astype(np.int64) << 8


def varbitscale_decode(scaled: I64) -> tuple[I64, I64]:
    """The SDK's ``_varbitscale_decode``: (mm, scale level) of 12-bit scaled values."""
    scaled = np.asarray(scaled, dtype=np.int64)
    idx = np.argmax(scaled[..., None] >= _VBS_SCALED, axis=-1)
    level = _VBS_LEVEL[idx]
    return _VBS_TARGET[idx] + ((scaled - _VBS_SCALED[idx]) << level), level


def varbitscale_encode(mm: I64) -> I64:
    """12-bit scaled values of distances in mm (rounded to the nearest step, clipped to
    0..:data:`VBS_MAX_MM`)."""
    mm = np.clip(np.asarray(mm, dtype=np.int64), 0, VBS_MAX_MM)
    idx = np.argmax(mm[..., None] >= _VBS_TARGET, axis=-1)
    level = _VBS_LEVEL[idx]
    step = np.int64(1) << level
    scaled: I64 = np.minimum(_VBS_SCALED[idx] + (mm - _VBS_TARGET[idx] + step // 2) // step, 4095)
    return scaled


def ultra_angle_offset_rad(distances_mm: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """The angle (rad) the SDK subtracts from an ultra-capsule sample's interpolated angle
    for a distance in mm (its ``offsetAngleMean_q16``; 7.5° without a return)."""
    q2 = np.asarray(distances_mm, dtype=np.float64) * 4.0
    q2i = np.clip(q2, 0, 1 << 40).astype(np.int64)
    k2 = 98361 // np.maximum(q2i, 200)
    offset = np.where(
        q2i >= 200, _OFFSET_FAR_Q16 - (k2 << 6) - (k2 * k2 * k2) // 98304, _OFFSET_DEFAULT_Q16
    )
    return offset.astype(np.float64) / 65536.0


def _angle_out(angle_q6: I64) -> npt.NDArray[np.uint16]:
    """The SDK's wrap by one turn and ``(angle_q6 << 8) / 90`` (C division), as u16."""
    angle_q6 = np.where(angle_q6 < 0, angle_q6 + _FULL_Q6, angle_q6)
    angle_q6 = np.where(angle_q6 >= _FULL_Q6, angle_q6 - _FULL_Q6, angle_q6)
    num = angle_q6 << 8
    q14 = np.where(num >= 0, num // 90, -((-num) // 90))
    return (q14 & 0xFFFF).astype(np.uint16)


class CapsuleUnpacker:
    """Turns consecutive valid capsules into HQ nodes as the SDK's handler does.

    ``push(capsules)`` takes capsules that follow each other on the wire (checked with
    :func:`capsules_ok`); ``break_chain()`` says the next capsule does not follow the last
    (bytes were lost): the one kept back is dropped. ``sample_duration_us`` (the mode's µs per
    sample) drives the SDK's plausibility check of dense and ultra-dense capsules.

    Counters: ``capsules`` pushed, ``dropped_capsules`` (kept back and never decoded: a chain
    break or an encoder reset), ``encoder_resets`` (capsules with the sync bit),
    ``implausible`` (dense/ultra-dense capsule pairs too far apart, skipped as the SDK does).
    """

    def __init__(self, fmt: int, sample_duration_us: float = 0.0) -> None:
        if fmt not in CAPSULE_LENGTH:
            raise ValueError(f"0x{fmt:02X} is no capsule format")
        self.fmt = fmt
        self.length = CAPSULE_LENGTH[fmt]
        self.samples = SAMPLES_PER_CAPSULE[fmt]
        self._sdu = int(sample_duration_us)
        self._prev: U8 | None = None
        self._last_sync = False
        self._last_dist_q2 = 0
        self.capsules = 0
        self.dropped_capsules = 0
        self.encoder_resets = 0
        self.implausible = 0

    def reset(self) -> None:
        """A new scan: forget the kept-back capsule and the SDK's running state."""
        self.break_chain()
        self._last_sync = False
        self._last_dist_q2 = 0

    def break_chain(self) -> None:
        if self._prev is not None:
            self.dropped_capsules += 1
        self._prev = None

    def push(self, capsules: U8) -> list[tuple[HqNodes, bool]]:
        """Decode ``capsules`` (n × length uint8, valid, consecutive). Returns runs of nodes,
        each with True if a new scan (encoder reset) begins before it."""
        out: list[tuple[HqNodes, bool]] = []
        n = capsules.shape[0]
        if n == 0:
            return out
        self.capsules += n
        resets = np.flatnonzero(_start_word(capsules, self.fmt) & _SYNC_BIT).tolist()
        begin = 0
        for r in [*resets, n]:
            if r > begin:
                seq = (
                    capsules[begin:r]
                    if self._prev is None
                    else _stack(self._prev, capsules[begin:r])
                )
                if seq.shape[0] >= 2:
                    nodes = self._decode_pairs(seq[:-1], seq[1:])
                    if nodes.size:
                        out.append((nodes, False))
                self._prev = seq[-1].copy()
            if r == n:
                break
            # A capsule with the sync bit: the SDK drops the one before it and starts anew.
            self.encoder_resets += 1
            self.break_chain()
            out.append((_empty_nodes(), True))
            self._prev = capsules[r].copy()
            begin = r + 1
        return out

    # -- the formats ------------------------------------------------------------------------

    def _decode_pairs(self, prev: U8, cur: U8) -> HqNodes:
        prev_q8 = (_start_word(prev, self.fmt) & 0x7FFF) << 2
        cur_q8 = (_start_word(cur, self.fmt) & 0x7FFF) << 2
        diff = cur_q8 - prev_q8
        diff = np.where(prev_q8 > cur_q8, diff + (360 << 8), diff)
        base = (prev_q8 << 8)[:, None]
        fmt = self.fmt
        if fmt == CapsuleFormat.EXPRESS:
            return self._express(prev, diff, base)
        if fmt == CapsuleFormat.ULTRA:
            return self._ultra(prev, cur, diff, base)
        keep = np.ones(diff.shape[0], dtype=bool)
        if self._sdu > 0:
            threshold = (360 * 100 * self.samples // (1_000_000 // self._sdu)) << 8
            keep = diff <= threshold
            self.implausible += int((~keep).sum())
        if not keep.all():
            prev, diff, base = prev[keep], diff[keep], base[keep]
        if prev.shape[0] == 0:
            return _empty_nodes()
        if fmt == CapsuleFormat.DENSE:
            return self._dense(prev, diff, base)
        return self._ultra_dense(prev, diff, base)

    def _express(self, prev: U8, diff: I64, base: I64) -> HqNodes:
        inc = (diff << 3)[:, None]
        k = np.arange(32, dtype=np.int64)[None, :]
        raw = base + k * inc
        cab = prev[:, 4:84].reshape(-1, 16, 5).astype(np.int64)
        d1 = cab[:, :, 0] | cab[:, :, 1] << 8
        d2 = cab[:, :, 2] | cab[:, :, 3] << 8
        off1 = (cab[:, :, 4] & 0xF) | ((d1 & 0x3) << 4)
        off2 = (cab[:, :, 4] >> 4) | ((d2 & 0x3) << 4)
        dist = np.stack((d1 & 0xFFFC, d2 & 0xFFFC), axis=2).reshape(-1, 32)
        off = np.stack((off1, off2), axis=2).reshape(-1, 32)
        angle_q6 = (raw - (off << 13)) >> 10
        sync = ((raw + inc) % _FULL_Q16) < inc
        return _nodes(angle_q6, dist, np.where(dist != 0, _QUALITY_DEFAULT, 0), sync)

    def _ultra(self, prev: U8, cur: U8, diff: I64, base: I64) -> HqNodes:
        inc = ((diff << 3) // 3)[:, None]
        combined = prev[:, 4:132].reshape(-1, 32, 4).astype(np.int64) @ np.array(
            [1, 1 << 8, 1 << 16, 1 << 24], dtype=np.int64
        )
        major = combined & 0xFFF
        p1 = (combined >> 12) & 0x3FF
        p1 = np.where(p1 >= 512, p1 - 1024, p1)
        p2 = (combined >> 22) & 0x3FF
        p2 = np.where(p2 >= 512, p2 - 1024, p2)
        next_first = (cur[:, 4].astype(np.int64) | cur[:, 5].astype(np.int64) << 8) & 0xFFF
        major2 = np.concatenate((major[:, 1:], next_first[:, None]), axis=1)
        dist_major, lvl1 = varbitscale_decode(major)
        dist_major2, lvl2 = varbitscale_decode(major2)
        swap = (dist_major == 0) & (dist_major2 != 0)
        base1 = np.where(swap, dist_major2, dist_major)
        lvl1 = np.where(swap, lvl2, lvl1)
        none1 = (p1 == -512) | (p1 == 511)
        none2 = (p2 == -512) | (p2 == 511)
        d0 = dist_major << 2
        d1 = np.where(none1, 0, ((p1 << lvl1) + base1) << 2)
        d2 = np.where(none2, 0, ((p2 << lvl2) + dist_major2) << 2)
        dist = np.stack((d0, d1, d2), axis=2).reshape(-1, 96)
        k = np.arange(96, dtype=np.int64)[None, :]
        raw = base + k * inc
        sync = ((raw + inc) % _FULL_Q16) < inc
        safe = np.where(dist >= 200, dist, 200)
        k2 = 98361 // safe
        offset = np.where(
            dist >= 200,
            _OFFSET_FAR_Q16 - (k2 << 6) - (k2 * k2 * k2) // 98304,
            _OFFSET_DEFAULT_Q16,
        )
        offset_deg = np.trunc(offset * 180 / 3.14159265).astype(np.int64)
        angle_q6 = (raw - offset_deg) >> 10
        return _nodes(angle_q6, dist, np.where(dist != 0, _QUALITY_DEFAULT, 0), sync)

    def _sync_run(self, raw_sync: npt.NDArray[np.bool_]) -> npt.NDArray[np.bool_]:
        """The SDK's ``syncBit = (syncBit ^ last) & syncBit`` along the samples."""
        flat = raw_sync.reshape(-1).copy()
        last = self._last_sync
        prev_i = -2
        for i in np.flatnonzero(flat).tolist():
            if (i == prev_i + 1 and flat[prev_i]) or (i == 0 and last):
                flat[i] = False
            prev_i = i
        if flat.size:
            self._last_sync = bool(flat[-1])
        return flat.reshape(raw_sync.shape)

    def _dense(self, prev: U8, diff: I64, base: I64) -> HqNodes:
        inc = ((diff << 8) // 40)[:, None]
        k = np.arange(40, dtype=np.int64)[None, :]
        raw = base + k * inc
        dist = _u16(prev, 4, 40) << 2
        sync = self._sync_run(((raw + inc) % _FULL_Q16) < (inc << 1))
        return _nodes(raw >> 10, dist, np.where(dist != 0, _QUALITY_DEFAULT, 0), sync)

    def _ultra_dense(self, prev: U8, diff: I64, base: I64) -> HqNodes:
        inc = ((diff << 8) // 64)[:, None]
        k = np.arange(64, dtype=np.int64)[None, :]
        raw = base + k * inc
        cab = prev[:, 10:170].reshape(-1, 32, 5).astype(np.int64)
        q0 = cab[:, :, 0] | cab[:, :, 1] << 8 | (cab[:, :, 4] & 0xF) << 16
        q1 = cab[:, :, 2] | cab[:, :, 3] << 8 | (cab[:, :, 4] >> 4) << 16
        qds = np.stack((q0, q1), axis=2).reshape(-1, 64)
        scale = qds & 0x3
        quality = np.select(
            [scale == 0, scale == 1, scale == 2],
            [qds >> 12, (qds >> 13) << 1, (qds >> 14) << 2],
            (qds >> 15) << 3,
        )
        dist = np.select(
            [scale == 0, scale == 1, scale == 2],
            [(qds & 0xFFC) * 2, (qds & 0x1FFC) * 3 + (2046 << 2), (qds & 0x3FFC) * 4 + (8187 << 2)],
            (qds & 0x7FFC) * 5 + (24567 << 2),
        )
        flat = dist.reshape(-1)
        scale_flat = scale.reshape(-1)
        for i in np.flatnonzero(scale_flat == 0).tolist():
            last = self._last_dist_q2 if i == 0 else int(flat[i - 1])
            d = int(flat[i])
            if last and abs(d - last) <= 8:
                flat[i] = (d + last) >> 1
        if flat.size:
            self._last_dist_q2 = int(flat[-1])
        sync = self._sync_run(((raw + inc) % _FULL_Q16) < (inc << 1))
        return _nodes(raw >> 10, dist, quality & 0xFF, sync)


def _stack(first: U8, rest: U8) -> U8:
    return np.concatenate((first[None, :], rest), axis=0)


def _nodes(angle_q6: I64, dist_q2: I64, quality: I64, sync: npt.NDArray[np.bool_]) -> HqNodes:
    return HqNodes(
        _angle_out(angle_q6).reshape(-1),
        (dist_q2 & 0xFFFFFFFF).astype(np.uint32).reshape(-1),
        quality.astype(np.uint8).reshape(-1),
        sync.reshape(-1),
    )


# ----------------------------------------------------------------------------- encoders


def _frame(body: U8, fmt: int, start_words: I64) -> bytes:
    """Put start words and s1/s2 (checksum) on capsule bodies (n × length, bytes 2.. set)."""
    at = _START_AT[fmt]
    body[:, at] = start_words & 0xFF
    body[:, at + 1] = (start_words >> 8) & 0xFF
    checksum = np.bitwise_xor.reduce(body[:, _CHECKSUM_FROM[fmt] :], axis=1)
    body[:, 0] = 0xA0 | (checksum & 0xF)
    body[:, 1] = 0x50 | (checksum >> 4)
    return body.tobytes()


def encode_capsules(
    fmt: int,
    start_angle_q6: npt.ArrayLike,
    distances_mm: npt.ArrayLike,
    *,
    first_is_reset: bool = False,
    quality: npt.ArrayLike | None = None,
    next_first_mm: int | None = None,
) -> bytes:
    """Capsules of format ``fmt`` for ``n`` capsules: ``start_angle_q6`` (n,) in 1/64°
    (taken modulo 360°), ``distances_mm`` (n, samples) integers, 0 = no return, in the
    measurement order; ``first_is_reset`` sets the sync bit on the first capsule (the first
    after EXPRESS_SCAN). ``quality`` (n, 64) 0..255 for ultra-dense only (default 188).

    Ultra capsules predict samples 1 and 2 of a cabin from sample 0 of this cabin and of the
    next one; the last cabin's next one is the following capsule's first sample,
    ``next_first_mm`` (without it, the last cabin's own first sample). A sample the 10-bit
    prediction cannot reach, or 0, is sent as "no return". Raises ValueError on shapes that
    do not match."""
    if fmt not in CAPSULE_LENGTH:
        raise ValueError(f"0x{fmt:02X} is no capsule format")
    samples = SAMPLES_PER_CAPSULE[fmt]
    dist = np.asarray(distances_mm, dtype=np.int64)
    starts = np.mod(np.asarray(start_angle_q6, dtype=np.int64), _FULL_Q6)
    if dist.ndim != 2 or dist.shape[1] != samples or starts.shape != (dist.shape[0],):
        raise ValueError(f"need (n,) start angles and (n, {samples}) distances")
    n = dist.shape[0]
    words = starts.copy()
    if first_is_reset and n:
        words[0] |= _SYNC_BIT
    body = np.zeros((n, CAPSULE_LENGTH[fmt]), dtype=np.uint8)
    dist = np.where((dist > 0) & (dist <= _FORMAT_MAX_MM[fmt]), dist, 0)
    if fmt == CapsuleFormat.EXPRESS:
        q2 = dist << 2
        cab = np.zeros((n, 16, 5), dtype=np.uint8)
        cab[:, :, 0] = q2[:, 0::2] & 0xFF
        cab[:, :, 1] = q2[:, 0::2] >> 8
        cab[:, :, 2] = q2[:, 1::2] & 0xFF
        cab[:, :, 3] = q2[:, 1::2] >> 8
        body[:, 4:84] = cab.reshape(n, 80)
    elif fmt == CapsuleFormat.ULTRA:
        body[:, 4:132] = _ultra_cabins(dist, next_first_mm).view(np.uint8).reshape(n, 128)
    elif fmt == CapsuleFormat.DENSE:
        body[:, 4:84] = dist.astype("<u2").view(np.uint8).reshape(n, 80)
    else:
        qual = (
            np.full((n, 64), _QUALITY_DEFAULT, np.int64)
            if quality is None
            else np.asarray(quality, dtype=np.int64)
        )
        body[:, 10:170] = _ultra_dense_cabins(dist, qual).reshape(n, 160)
    return _frame(body, fmt, words)


def _major(mm: I64) -> I64:
    return np.where(mm > 0, np.maximum(varbitscale_encode(mm), 1), 0)


def _ultra_cabins(dist: I64, next_first_mm: int | None) -> npt.NDArray[np.uint32]:
    n = dist.shape[0]
    cab = dist.reshape(n, 32, 3)
    major = _major(cab[:, :, 0])
    dec_major, lvl1 = varbitscale_decode(major)
    flat_major = major.reshape(-1)
    tail = flat_major[-1:] if next_first_mm is None else _major(np.array([next_first_mm]))
    major2 = np.concatenate((flat_major[1:], tail)).reshape(n, 32)
    dec_major2, lvl2 = varbitscale_decode(major2)
    swap = (dec_major == 0) & (dec_major2 != 0)
    base1 = np.where(swap, dec_major2, dec_major)
    lvl1 = np.where(swap, lvl2, lvl1)

    def predict(d: I64, base_mm: I64, lvl: I64) -> I64:
        step = np.int64(1) << lvl
        delta = d - base_mm
        p = np.where(delta >= 0, (delta + step // 2) // step, -((-delta + step // 2) // step))
        bad = (d <= 0) | (p < -511) | (p > 510) | (base_mm == 0)
        return np.where(bad, 511, p) & 0x3FF

    p1 = predict(cab[:, :, 1], base1, lvl1)
    p2 = predict(cab[:, :, 2], dec_major2, lvl2)
    return (major | p1 << 12 | p2 << 22).astype("<u4")


def _ultra_dense_cabins(dist: I64, quality: I64) -> U8:
    """Cabin bytes of ultra-dense capsules: each sample in the smallest scale that holds it."""
    q2 = np.clip(dist, 0, None) << 2
    q = np.clip(quality, 0, 255)
    s0 = q2 < (2046 << 2)
    s1 = ~s0 & (q2 < (8187 << 2))
    s2 = ~s0 & ~s1 & (q2 < (24567 << 2))
    word = np.select(
        [s0, s1, s2],
        [
            ((q2 // 2) & 0xFFC) | (q >> 0) << 12 | 0,
            (((q2 - (2046 << 2)) // 3) & 0x1FFC) | (q >> 1) << 13 | 1,
            (((q2 - (8187 << 2)) // 4) & 0x3FFC) | (q >> 2) << 14 | 2,
        ],
        (((q2 - (24567 << 2)) // 5) & 0x7FFC) | (q >> 3) << 15 | 3,
    )
    n = dist.shape[0]
    w = word.reshape(n, 32, 2)
    cab = np.zeros((n, 32, 5), dtype=np.uint8)
    cab[:, :, 0] = w[:, :, 0] & 0xFF
    cab[:, :, 1] = (w[:, :, 0] >> 8) & 0xFF
    cab[:, :, 2] = w[:, :, 1] & 0xFF
    cab[:, :, 3] = (w[:, :, 1] >> 8) & 0xFF
    cab[:, :, 4] = ((w[:, :, 0] >> 16) & 0xF) | ((w[:, :, 1] >> 16) & 0xF) << 4
    return cab
