"""Tests of the RPLIDAR protocol codec (protocol/rplidar.py)."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import rplidar
from protocol.rplidar import (
    SCAN_DESCRIPTOR,
    Command,
    DataType,
    Descriptor,
    DeviceHealth,
    DeviceInfo,
    RawResponse,
    Request,
    RequestDecoder,
    ResponseDecoder,
    ResponseEvent,
    Revolution,
    SampleRate,
    SendMode,
    encode_descriptor,
    encode_express_scan,
    encode_request,
    encode_response,
    encode_scan_nodes,
    encode_set_motor_pwm,
)

Q6_RAD = math.radians(1.0 / 64.0)
Q2_M = 0.00025


def _key(event: ResponseEvent) -> object:
    """A comparable stand-in for an event (Revolution holds arrays)."""
    if isinstance(event, Revolution):
        return (
            "revolution",
            event.angles_rad.tobytes(),
            np.nan_to_num(event.distances_m, nan=-1.0).tobytes(),
            event.qualities.tobytes(),
        )
    return event


def _keys(events: Sequence[ResponseEvent]) -> list[object]:
    return [_key(e) for e in events]


def _revolution_wire(rng: np.random.Generator, count: int) -> tuple[bytes, Revolution]:
    """A revolution of ``count`` nodes with about 10 % no-returns, and its expected decoding."""
    angle_q6 = np.sort(rng.choice(360 * 64, size=count, replace=False)).astype(np.uint16)
    distance_q2 = rng.integers(1, 65536, size=count).astype(np.uint16)
    distance_q2[rng.random(count) < 0.1] = 0
    quality = rng.integers(1, 64, size=count).astype(np.uint8)
    quality[distance_q2 == 0] = 0
    distances = (distance_q2 * Q2_M).astype(np.float64)
    distances[distance_q2 == 0] = np.nan
    expected = Revolution((angle_q6 * Q6_RAD).astype(np.float64), distances, quality)
    return encode_scan_nodes(angle_q6 * Q6_RAD, distances, quality), expected


def _scan_stream(seed: int, revolutions: int, nodes: int = 40) -> tuple[bytes, list[Revolution]]:
    rng = np.random.default_rng(seed)
    parts = [_revolution_wire(rng, nodes) for _ in range(revolutions)]
    wire = encode_descriptor(SCAN_DESCRIPTOR) + b"".join(p[0] for p in parts)
    # A final start node closes the last revolution.
    wire += encode_scan_nodes(np.zeros(1), np.ones(1), np.ones(1, np.uint8))
    return wire, [p[1] for p in parts]


# ----------------------------------------------------------------------------- requests


def test_request_bytes() -> None:
    assert encode_request(Command.STOP) == b"\xa5\x25"
    assert encode_request(Command.SCAN) == b"\xa5\x20"
    # The example in Slamtec's protocol document.
    assert encode_express_scan() == bytes.fromhex("a5820500000000 0022".replace(" ", ""))
    pwm = encode_set_motor_pwm(660)
    assert pwm[:5] == bytes([0xA5, 0xF0, 0x02, 0x94, 0x02])
    assert pwm[5] == 0xA5 ^ 0xF0 ^ 0x02 ^ 0x94 ^ 0x02
    assert encode_set_motor_pwm(5000)[3:5] == (1023).to_bytes(2, "little")


def test_request_errors() -> None:
    with pytest.raises(ValueError):
        encode_request(Command.STOP, b"\x01")
    with pytest.raises(ValueError):
        encode_request(0x100)
    with pytest.raises(ValueError):
        encode_request(Command.GET_LIDAR_CONF, bytes(256))


requests_st = st.one_of(
    st.sampled_from([c for c in Command if not c & 0x80]).map(lambda c: Request(int(c))),
    st.builds(
        lambda c, p: Request(int(c), p),
        st.sampled_from([c for c in Command if c & 0x80]),
        st.binary(max_size=20),
    ),
)


@settings(max_examples=100, deadline=None)
@given(st.lists(requests_st, min_size=1, max_size=10), st.data())
def test_request_round_trip_and_chunking(requests: list[Request], data: st.DataObject) -> None:
    stream = b"".join(encode_request(r.command, r.payload) for r in requests)
    assert RequestDecoder().feed(stream) == requests
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = RequestDecoder()
    out: list[Request] = []
    previous = 0
    for cut in [*cuts, len(stream)]:
        out += decoder.feed(stream[previous:cut])
        previous = cut
    assert out == requests
    assert decoder.dropped_bytes == 0


def test_request_split_at_every_byte_boundary() -> None:
    stream = (
        encode_request(Command.GET_HEALTH)
        + encode_set_motor_pwm(600)
        + encode_express_scan()
        + encode_request(Command.SCAN)
    )
    whole = RequestDecoder().feed(stream)
    assert len(whole) == 4
    for cut in range(len(stream) + 1):
        decoder = RequestDecoder()
        assert decoder.feed(stream[:cut]) + decoder.feed(stream[cut:]) == whole


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=300))
def test_request_random_bytes_never_raise(data: bytes) -> None:
    decoder = RequestDecoder()
    decoder.feed(data)
    decoder.feed(encode_request(Command.STOP))
    assert decoder.dropped_bytes <= len(data)


def test_request_damage_and_counters() -> None:
    bad = bytearray(encode_set_motor_pwm(600))
    bad[-1] ^= 0x01
    decoder = RequestDecoder()
    out = decoder.feed(b"\x00\xa5\x11" + bytes(bad) + encode_request(Command.GET_INFO))
    assert out == [Request(Command.GET_INFO)]
    assert decoder.unknown_commands == 1
    assert decoder.bad_checksums == 1
    assert decoder.requests == 1


# ----------------------------------------------------------------------------- responses


def test_descriptor_bytes() -> None:
    assert encode_descriptor(SCAN_DESCRIPTOR) == bytes.fromhex("a55a0500004081")
    info = encode_response(DeviceInfo(0x31, 1, 29, 6, bytes(range(16))))
    assert info[:7] == bytes.fromhex("a55a1400000004")
    assert info[7:11] == bytes([0x31, 29, 1, 6])
    assert encode_response(DeviceHealth(0, 0))[:7] == bytes.fromhex("a55a0300000006")
    assert encode_response(SampleRate(63, 63))[:7] == bytes.fromhex("a55a0400000015")
    with pytest.raises(ValueError):
        encode_response(DeviceInfo(0, 0, 0, 0, b"short"))


def test_single_responses_round_trip() -> None:
    messages: list[rplidar.SingleResponse] = [
        DeviceInfo(0x61, 1, 29, 6, bytes(range(16))),
        DeviceHealth(2, 0x8001),
        SampleRate(250, 63),
        rplidar.LidarConf(0x70, bytes([4, 0])),
        rplidar.AccBoardFlag(1),
        RawResponse(0x21, bytes([0x70, 0, 0, 0, 4, 0, 0, 0])),
    ]
    stream = b"".join(encode_response(m) for m in messages)
    events = ResponseDecoder().feed(stream)
    assert events[1::2] == messages
    assert [type(e) for e in events[0::2]] == [Descriptor] * 6
    assert events[0] == Descriptor(20, SendMode.SINGLE, DataType.INFO)


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 400))
def test_scan_round_trip(seed: int, count: int) -> None:
    wire, (expected,) = _scan_stream(seed, 1, count)
    events = ResponseDecoder().feed(wire)
    assert events[0] == SCAN_DESCRIPTOR
    assert _keys(events[1:]) == [_key(expected)]


@settings(max_examples=100, deadline=None)
@given(
    st.lists(st.floats(-10.0, 10.0), min_size=1, max_size=50),
    st.floats(0.01, 16.0),
)
def test_scan_quantisation(angles: list[float], distance: float) -> None:
    angle = np.array(angles)
    wire = encode_descriptor(SCAN_DESCRIPTOR) + encode_scan_nodes(
        angle, np.full(angle.shape, distance), np.full(angle.shape, 30)
    )
    wire += encode_scan_nodes(np.zeros(1), np.ones(1), np.ones(1))
    (revolution,) = ResponseDecoder().feed(wire)[1:]
    assert isinstance(revolution, Revolution)
    error = np.angle(np.exp(1j * (revolution.angles_rad - angle)))
    assert np.all(np.abs(error) <= Q6_RAD / 2 + 1e-9)
    assert np.all((revolution.angles_rad >= 0) & (revolution.angles_rad < 2 * math.pi))
    assert np.all(np.abs(revolution.distances_m - distance) <= Q2_M / 2 + 1e-12)
    assert revolution.qualities.dtype == np.uint8 and np.all(revolution.qualities == 30)


def test_encoder_no_return_cases() -> None:
    distances = np.array([np.nan, np.inf, -1.0, 0.0, 17.0, 16.0])
    wire = encode_descriptor(SCAN_DESCRIPTOR) + encode_scan_nodes(
        np.zeros(6), distances, np.full(6, 99)
    )
    wire += encode_scan_nodes(np.zeros(1), np.ones(1), np.ones(1))
    (revolution,) = ResponseDecoder().feed(wire)[1:]
    assert isinstance(revolution, Revolution)
    assert np.all(np.isnan(revolution.distances_m[:5]))
    assert revolution.distances_m[5] == 16.0
    assert revolution.qualities.tolist() == [0, 0, 0, 0, 0, 63]
    with pytest.raises(ValueError):
        encode_scan_nodes(np.zeros(3), np.zeros(2), np.zeros(3))
    assert encode_scan_nodes(np.zeros(0), np.zeros(0), np.zeros(0)) == b""


def _mixed_stream() -> bytes:
    wire, _ = _scan_stream(7, 3, 12)
    return (
        b"RP LIDAR System.\r\n"  # the banner a device prints after RESET
        + encode_response(DeviceInfo(0x61, 1, 29, 6, bytes(16)))
        + encode_response(DeviceHealth(0, 0))
        + wire
        + encode_response(SampleRate(250, 63))
        + wire
    )


def test_split_at_every_byte_boundary() -> None:
    stream = _mixed_stream()
    whole = _keys(ResponseDecoder().feed(stream))
    assert sum(1 for k in whole if isinstance(k, tuple)) == 6
    for cut in range(len(stream) + 1):
        decoder = ResponseDecoder()
        assert _keys(decoder.feed(stream[:cut]) + decoder.feed(stream[cut:])) == whole


@settings(max_examples=50, deadline=None)
@given(st.data())
def test_random_chunking(data: st.DataObject) -> None:
    stream = _mixed_stream()
    whole = _keys(ResponseDecoder().feed(stream))
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=40)))
    decoder = ResponseDecoder()
    out: list[ResponseEvent] = []
    previous = 0
    for cut in [*cuts, len(stream)]:
        out += decoder.feed(stream[previous:cut])
        previous = cut
    assert _keys(out) == whole


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=600), st.booleans())
def test_random_bytes_never_raise(data: bytes, in_scan: bool) -> None:
    decoder = ResponseDecoder()
    if in_scan:
        decoder.feed(encode_descriptor(SCAN_DESCRIPTOR))
    for event in decoder.feed(data[:300]) + decoder.feed(data[300:]):
        if isinstance(event, Revolution):
            assert event.angles_rad.shape == event.distances_m.shape == event.qualities.shape
    # And it still understands the device afterwards.
    decoder.reset()
    assert decoder.feed(encode_response(DeviceHealth(1, 5)))[-1] == DeviceHealth(1, 5)


@settings(max_examples=100, deadline=None)
@given(
    st.integers(0, 2**32 - 1),
    st.data(),
    st.sampled_from(["flip", "drop", "insert"]),
)
def test_damaged_scan_recovers(seed: int, data: st.DataObject, kind: str) -> None:
    wire, expected = _scan_stream(seed, 8, 30)
    revolution_bytes = 30 * rplidar.NODE_LENGTH
    damaged_index = data.draw(st.integers(0, 4))
    offset = 7 + damaged_index * revolution_bytes + data.draw(st.integers(0, revolution_bytes - 1))
    damaged = bytearray(wire)
    if kind == "flip":
        damaged[offset] ^= data.draw(st.integers(1, 255))
    elif kind == "drop":
        del damaged[offset]
    else:
        damaged[offset:offset] = data.draw(st.binary(min_size=1, max_size=12))
    decoder = ResponseDecoder()
    events = decoder.feed(bytes(damaged))
    assert events[0] == SCAN_DESCRIPTOR
    revolutions = [e for e in events if isinstance(e, Revolution)]
    # Damage to the start node of revolution k also changes revolution k - 1 (it ends there).
    intact = max(0, damaged_index - 1)
    assert _keys(revolutions[:intact]) == _keys(list(expected[:intact]))
    tail = expected[damaged_index + 2 :]
    assert _keys(revolutions[-len(tail) :]) == _keys(list(tail))


def test_garbage_between_nodes_is_resynchronised() -> None:
    rng = np.random.default_rng(3)
    wire, expected = _revolution_wire(rng, 50)
    nodes = [wire[i : i + 5] for i in range(0, len(wire), 5)]
    garbage = [b"\x00", b"\x02\x00\x00", b"\xff\xfe", b"\x00\x00\x00\x00"]
    stream = bytearray(encode_descriptor(SCAN_DESCRIPTOR))
    for index, node in enumerate(nodes):
        stream += node
        if index % 10 == 5:
            stream += garbage[index // 10 % len(garbage)]
    close = encode_scan_nodes(np.zeros(1), np.ones(1), np.ones(1))
    decoder = ResponseDecoder()
    events = decoder.feed(bytes(stream) + wire + close)
    revolutions = [e for e in events if isinstance(e, Revolution)]
    assert len(revolutions) == 2
    assert _key(revolutions[1]) == _key(expected)
    assert decoder.bad_nodes >= 1
    assert decoder.dropped_bytes >= 1
    # Most of the damaged revolution survives: only nodes straddling garbage may be lost.
    assert revolutions[0].angles_rad.shape[0] >= 40


def test_stop_then_new_descriptor_and_counters() -> None:
    rng = np.random.default_rng(11)
    first, expected = _revolution_wire(rng, 20)
    lead = encode_scan_nodes(np.ones(3), np.ones(3), np.ones(3), first_is_start=False)
    scan = encode_descriptor(SCAN_DESCRIPTOR) + lead + first + first[: 5 * 7]
    decoder = ResponseDecoder()
    events = decoder.feed(scan)
    assert decoder.scanning
    assert _keys(events) == [SCAN_DESCRIPTOR, _key(expected)]
    assert decoder.dropped_nodes == 3  # before the first start flag
    # STOP: the device goes quiet mid-revolution; the next answer is a descriptor.
    events = decoder.feed(encode_response(DeviceHealth(0, 0)))
    assert events[-1] == DeviceHealth(0, 0)
    assert not decoder.scanning
    assert decoder.dropped_nodes == 3 + 7
    assert decoder.revolutions == 1
    # A truncated node before the descriptor: reset() makes the descriptor visible.
    decoder.feed(encode_descriptor(SCAN_DESCRIPTOR) + first[:12])
    decoder.reset()
    assert decoder.feed(encode_response(SampleRate(1, 2)))[-1] == SampleRate(1, 2)


def test_endless_revolution_is_bounded() -> None:
    count = rplidar.MAX_REVOLUTION_NODES + 10
    body = encode_scan_nodes(np.zeros(count), np.ones(count), np.ones(count))
    decoder = ResponseDecoder()
    events = decoder.feed(encode_descriptor(SCAN_DESCRIPTOR) + body)
    assert events == [SCAN_DESCRIPTOR]
    assert decoder.dropped_nodes == count
