"""Tests of the RPLIDAR capsule formats (protocol/rplidar_capsules.py) and their framing in
protocol.rplidar.ResponseDecoder: round trips, the SDK's arithmetic restated by hand, and
hypothesis fuzzing (random and mutated bytes, every split point)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import rplidar
from protocol import rplidar_capsules as caps
from protocol.rplidar import Descriptor, ResponseDecoder, Revolution

FORMATS = [0x82, 0x84, 0x85, 0x86]
RATE_HZ = {0x82: 8000.0, 0x84: 16000.0, 0x85: 16000.0, 0x86: 16000.0}


def _descriptor(fmt: int) -> bytes:
    return rplidar.encode_descriptor(
        Descriptor(caps.CAPSULE_LENGTH[fmt], rplidar.SendMode.MULTIPLE, fmt)
    )


def _scene_mm(deg: np.ndarray) -> np.ndarray:
    return (1500 + 700 * np.sin(np.radians(deg) * 3)).astype(np.int64)


def _stream(fmt: int, revolutions: float, phase_deg: float = 0.3) -> tuple[bytes, int]:
    """Capsules of ``revolutions`` turns at 10 Hz; returns the wire and the capsule count."""
    per = caps.SAMPLES_PER_CAPSULE[fmt]
    n = int(revolutions * RATE_HZ[fmt] / 10 / per)
    deg = (phase_deg + np.arange(n * per + 1) * 3600.0 / RATE_HZ[fmt]) % 360.0
    starts = np.rint(deg[: n * per : per] * 64).astype(np.int64)
    dist = _scene_mm(deg)
    wire = caps.encode_capsules(
        fmt,
        starts,
        dist[: n * per].reshape(n, per),
        first_is_reset=True,
        next_first_mm=int(dist[n * per]),
    )
    return _descriptor(fmt) + wire, n


def _decoder(fmt: int) -> ResponseDecoder:
    d = ResponseDecoder()
    d.sample_duration_us = 1e6 / RATE_HZ[fmt]
    return d


def _revs(events: list[rplidar.ResponseEvent]) -> list[Revolution]:
    return [e for e in events if isinstance(e, Revolution)]


def _key(events: list[rplidar.ResponseEvent]) -> list[object]:
    out: list[object] = []
    for e in events:
        if isinstance(e, Revolution):
            out.append((e.angles_rad.tobytes(), np.nan_to_num(e.distances_m, nan=-1).tobytes()))
        else:
            out.append(e)
    return out


def test_varbitscale_matches_the_sdk_constants() -> None:
    scaled = np.array([0, 511, 512, 1279, 1280, 1791, 1792, 3327, 3328, 4095])
    mm, level = caps.varbitscale_decode(scaled)
    # 512 + 767 * 2 = 2046; 2048 + 511 * 4 = 4092; 4096 + 1535 * 8 = 16376; 16384 + 767 * 16
    assert mm.tolist() == [0, 511, 512, 2046, 2048, 4092, 4096, 16376, 16384, 28656]
    assert level.tolist() == [0, 0, 1, 1, 2, 2, 3, 3, 4, 4]
    assert caps.VBS_MAX_MM == 28656
    values = np.arange(0, 28657, 7)
    back, level = caps.varbitscale_decode(caps.varbitscale_encode(values))
    assert np.all(np.abs(back - values) <= (1 << level) // 2 + 1)


@pytest.mark.parametrize("fmt", FORMATS)
def test_round_trip_gives_revolutions_of_the_scene(fmt: int) -> None:
    wire, n = _stream(fmt, 3.2)
    decoder = _decoder(fmt)
    events = decoder.feed(wire)
    revs = _revs(events)
    per_rev = RATE_HZ[fmt] / 10
    assert len(revs) == 2  # the first partial turn is dropped, the last one is unfinished
    assert decoder.capsules == n and decoder.bad_capsules == 0
    for rev in revs:
        assert abs(rev.angles_rad.size - per_rev) <= 2
        ang = np.degrees(rev.angles_rad)
        assert np.all(np.diff(np.unwrap(rev.angles_rad)) > 0)
        interp = ang if fmt != 0x84 else None
        if interp is not None:  # no angle compensation: the samples' own angles
            err = np.abs(rev.distances_m * 1000 - _scene_mm(ang))
            assert np.median(err) <= 2.0 and np.max(err) <= 8.0
    assert decoder.dropped_bytes == 0


def test_ultra_cabin_decodes_as_the_sdk_does() -> None:
    """One cabin restated with the SDK's formulas: major 300 mm, predictions +5 and -3 (from
    the next cabin's major, 400 mm), and a 511 prediction meaning no return."""
    cabins = np.zeros(32, dtype=np.int64)
    cabins[:] = 400 | (0 << 12) | (0 << 22)
    cabins[0] = 300 | (5 << 12) | ((-3 & 0x3FF) << 22)
    cabins[1] = 400 | (511 << 12) | (0 << 22)
    body = np.zeros((2, 132), dtype=np.uint8)
    body[:, 4:132] = np.tile(cabins.astype("<u4").view(np.uint8), (2, 1))
    start = np.array([64 * 10, 64 * 20])  # 10° then 20°: 10° over 96 samples
    for i, s in enumerate(start):
        body[i, 2], body[i, 3] = s & 0xFF, s >> 8
        cs = np.bitwise_xor.reduce(body[i, 2:])
        body[i, 0], body[i, 1] = 0xA0 | (cs & 0xF), 0x50 | (cs >> 4)
    unpacker = caps.CapsuleUnpacker(0x84)
    ((nodes, reset),) = unpacker.push(body)
    assert not reset and nodes.size == 96
    assert nodes.dist_q2[:5].tolist() == [1200, 1220, 1588, 1600, 0]
    # angle: (raw_q16 - trunc(offset_q16 * 180 / 3.14159265)) >> 10, raw = 10° + k * inc
    inc = ((10 * 64 * 4) << 3) // 3
    for k, d in enumerate(nodes.dist_q2[:4].tolist()):
        k2 = 98361 // d
        offset = int(8 * 3.1415926535 * 65536 / 180) - (k2 << 6) - (k2**3) // 98304
        raw = (10 * 64 * 4 << 8) + k * inc
        angle_q6 = (raw - int(offset * 180 / 3.14159265)) >> 10
        assert nodes.angle_q14[k] == (angle_q6 << 8) // 90
    assert unpacker.dropped_capsules == 0


def test_a_capsule_with_the_sync_bit_drops_the_one_before_it() -> None:
    wire, n = _stream(0x84, 1.5)
    decoder = _decoder(0x84)
    decoder.feed(wire)
    nodes = decoder.nodes
    # the device restarts its scan: a second capsule run with the sync bit
    again, m = _stream(0x84, 1.5, phase_deg=90.0)
    decoder.feed(again[7:])
    assert decoder.capsules == n + m
    assert decoder.dropped_capsules == 1  # the last capsule of the first run
    assert decoder.nodes == nodes + (m - 1) * 96


def test_dense_capsules_too_far_apart_are_skipped_as_the_sdk_does() -> None:
    wire, _ = _stream(0x85, 0.5)
    rows = np.frombuffer(wire[7:], np.uint8).reshape(-1, 84)[:3].copy()
    rows[2, 2], rows[2, 3] = 0, 64 * 180 >> 8  # a jump of ~180°
    rows[2, 2] = (64 * 180) & 0xFF
    cs = np.bitwise_xor.reduce(rows[2, 2:])
    rows[2, 0], rows[2, 1] = 0xA0 | (cs & 0xF), 0x50 | (cs >> 4)
    unpacker = caps.CapsuleUnpacker(0x85, sample_duration_us=62.5)
    runs = unpacker.push(rows)
    assert sum(nodes.size for nodes, _ in runs) == 40  # only the first pair
    assert unpacker.implausible == 1


@pytest.mark.parametrize("fmt", FORMATS)
def test_encoder_sends_what_the_format_cannot_carry_as_no_return(fmt: int) -> None:
    per = caps.SAMPLES_PER_CAPSULE[fmt]
    far = {0x82: 16384, 0x84: 28657, 0x85: 65536, 0x86: 65001}[fmt]
    dist = np.full((2, per), far)
    wire = caps.encode_capsules(fmt, [0, 64], dist)
    runs = caps.CapsuleUnpacker(fmt).push(np.frombuffer(wire, np.uint8).reshape(2, -1))
    assert np.all(runs[0][0].dist_q2 == 0)


# ----------------------------------------------------------------------------- fuzzing

_STREAMS = {fmt: _stream(fmt, 1.3)[0] for fmt in FORMATS}


@settings(max_examples=60, deadline=None)
@given(fmt=st.sampled_from(FORMATS), data=st.binary(max_size=2000))
def test_random_bytes_never_raise(fmt: int, data: bytes) -> None:
    decoder = _decoder(fmt)
    decoder.feed(_descriptor(fmt) + data)
    decoder.feed(data)
    assert decoder.dropped_bytes >= 0


@settings(max_examples=80, deadline=None)
@given(
    fmt=st.sampled_from(FORMATS),
    where=st.floats(0.0, 1.0),
    garbage=st.binary(min_size=1, max_size=40),
    flip=st.booleans(),
)
def test_mutated_streams_resync_at_the_next_capsule(
    fmt: int, where: float, garbage: bytes, flip: bool
) -> None:
    wire = _STREAMS[fmt]
    length = caps.CAPSULE_LENGTH[fmt]
    body = bytearray(wire[7:])
    count = len(body) // length
    k = min(count - 3, max(1, int(where * count)))
    at = k * length + length // 2
    if flip:
        body[at] ^= 0xFF  # one damaged byte inside capsule k
    else:
        body[at:at] = garbage  # bytes inserted inside capsule k
    clean = _decoder(fmt)
    clean.feed(wire)
    decoder = _decoder(fmt)
    decoder.feed(wire[:7] + bytes(body))
    # at most the damaged capsule, its neighbour kept back and the next one's pair are lost
    assert decoder.capsules >= count - 2
    assert decoder.nodes >= clean.nodes - 3 * caps.SAMPLES_PER_CAPSULE[fmt]
    if flip:
        assert decoder.bad_capsules >= 1 or decoder.capsules == count
    if decoder.capsules < count:
        assert decoder.bad_capsules >= 1 and decoder.dropped_bytes > 0


@settings(max_examples=40, deadline=None)
@given(fmt=st.sampled_from(FORMATS), split=st.floats(0.0, 1.0), noise=st.binary(max_size=30))
def test_every_split_point_gives_the_same_events(fmt: int, split: float, noise: bytes) -> None:
    wire = _STREAMS[fmt][: 7 + 5 * caps.CAPSULE_LENGTH[fmt]] + noise + _STREAMS[fmt][7:]
    at = int(split * len(wire))
    whole = _decoder(fmt).feed(wire)
    parts = _decoder(fmt)
    events = parts.feed(wire[:at]) + parts.feed(wire[at:])
    assert _key(events) == _key(whole)


def test_every_single_split_point_of_a_short_stream() -> None:
    for fmt in FORMATS:
        wire = _STREAMS[fmt][: 7 + 4 * caps.CAPSULE_LENGTH[fmt]]
        whole = _key(_decoder(fmt).feed(wire))
        for at in range(len(wire) + 1):
            d = _decoder(fmt)
            assert _key(d.feed(wire[:at]) + d.feed(wire[at:])) == whole


def test_a_descriptor_after_a_capsule_stream_is_found() -> None:
    wire, _ = _stream(0x84, 0.5)
    health = rplidar.encode_response(rplidar.DeviceHealth(0, 0))
    events = _decoder(0x84).feed(wire + b"\x13" + health)
    assert events[-1] == rplidar.DeviceHealth(0, 0)
    assert math.isfinite(len(events))
