"""Tests of the FPGA USB link codec (protocol/fpga.py) and its CRC (protocol/crc.py)."""

from __future__ import annotations

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import fpga
from protocol.crc import crc16_ccitt_false
from protocol.fpga import (
    ClearFault,
    EStop,
    Fault,
    FaultFlags,
    Frame,
    FrameDecoder,
    Info,
    JointState,
    JointTargets,
    Ping,
    Pong,
    SetGains,
    StatusFlags,
    encode,
)

CENTIDEGREE = math.radians(0.01)

# The worked examples of docs/protocol-fpga.md.
PING_1_HEX = "aa 55 01 05 01 00 00 00 53 1e"
TARGETS_EXAMPLE_HEX = (
    "aa 55 02 01 07 00 23 00 14 00 10 e8 03 da fd" + " 00" * 28 + " e6 82"
)  # JointTargets(7, (10°, -5.5°, 0 x 14), 0.02 s)
STATE_EXAMPLE_HEX = (
    "aa 55 02 81 07 00 2b 00 04 00 00 00 e8 1c 40 42 0f 00 10 e8 03 da fd" + " 00" * 28 + " 43 cd"
)  # JointState(7, the same angles, INTERPOLATING, 7.4 V, device time 1 s)
INFO_EXAMPLE_HEX = "aa 55 01 82 01 00 04 00 02 01 00 10 b2 7e"
FAULT_EXAMPLE_HEX = "aa 55 02 83 07 00 04 00 01 00 00 00 48 1a"
GAINS_EXAMPLE_HEX = "aa 55 02 04 03 00 0c 00 88 13 00 00 64 00 00 00 10 27 00 00 09 0e"


def _crc_bitwise(data: bytes) -> int:
    """CRC-16/CCITT-FALSE written out bit by bit, the way a firmware engineer would."""
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) if crc & 0x8000 else crc << 1
            crc &= 0xFFFF
    return crc


def test_crc_check_value() -> None:
    assert crc16_ccitt_false(b"123456789") == 0x29B1
    assert crc16_ccitt_false(b"") == 0xFFFF


@settings(max_examples=100, deadline=None)
@given(st.binary(max_size=100), st.integers(0, 100))
def test_crc_matches_bitwise_and_continues(data: bytes, split: int) -> None:
    assert crc16_ccitt_false(data) == _crc_bitwise(data)
    assert crc16_ccitt_false(data[split:], crc16_ccitt_false(data[:split])) == _crc_bitwise(data)


def test_worked_examples() -> None:
    assert encode(Ping(1)) == bytes.fromhex(PING_1_HEX)
    angles = (math.radians(10.0), math.radians(-5.5), *([0.0] * 14))
    wire = encode(JointTargets(7, angles, 0.02))
    assert wire == bytes.fromhex(TARGETS_EXAMPLE_HEX)
    assert struct.unpack_from("<H", wire, len(wire) - 2)[0] == _crc_bitwise(wire[2:-2])
    state = JointState(7, angles, StatusFlags.INTERPOLATING, FaultFlags(0), 7.4, 1_000_000)
    assert encode(state) == bytes.fromhex(STATE_EXAMPLE_HEX)
    assert encode(Info(1, 0, 16, 2, 1)) == bytes.fromhex(INFO_EXAMPLE_HEX)
    assert encode(Fault(7, FaultFlags.WATCHDOG, 0)) == bytes.fromhex(FAULT_EXAMPLE_HEX)
    assert encode(SetGains(3, 5.0, 0.1, 10.0)) == bytes.fromhex(GAINS_EXAMPLE_HEX)


# The frozen exchange as protocol version 1 sent it (docs/protocol-fpga.md §6): these bytes
# must decode, and encode, the same in every later version.
V1_PING_HEX = "aa 55 01 05 01 00 00 00 53 1e"
V1_INFO_HEX = "aa 55 01 82 01 00 04 00 01 01 00 10 6e e5"  # protocol 1, firmware 1.0, 16 joints


def test_the_frozen_ping_info_exchange_is_version_1_bytes() -> None:
    decoder = FrameDecoder()
    assert decoder.feed(bytes.fromhex(V1_PING_HEX)) == [Ping(1)]
    (info,) = decoder.feed(bytes.fromhex(V1_INFO_HEX))
    assert info == Info(1, 0, 16, 1, 1)  # a version-1 device tells its version
    assert encode(Ping(1)) == bytes.fromhex(V1_PING_HEX)
    assert encode(Info(1, 0, 16, 1, 1)) == bytes.fromhex(V1_INFO_HEX)
    assert encode(Ping(1))[2] == fpga.FROZEN_VERSION == 1
    assert encode(EStop(1))[2] == fpga.PROTOCOL_VERSION == 2


def test_other_frames_of_version_1_are_skipped() -> None:
    """A version-1 host's JointTargets or a version-1 device's JointState is not acted on."""
    old_state = _raw_frame(1, 0x81, struct.pack("<HHHB", 0, 0, 7400, 1) + bytes(2))
    old_targets = _raw_frame(1, 0x01, struct.pack("<HB", 20, 1) + bytes(2))
    v2_ping = _raw_frame(2, 0x05, b"")  # Ping and Info exist only in frame version 1
    decoder = FrameDecoder()
    assert decoder.feed(old_state + old_targets + v2_ping + encode(EStop(3))) == [EStop(3)]
    assert decoder.unknown_versions == 2
    assert decoder.unknown_types == 1


@pytest.mark.parametrize(
    ("newer", "older", "delta"),
    [(10, 3, 7), (3, 10, -7), (5, (1 << 32) - 5, 10), ((1 << 32) - 5, 5, -10), (0, 0, 0)],
)
def test_device_time_delta_wraps(newer: int, older: int, delta: int) -> None:
    assert fpga.device_time_delta_us(newer, older) == delta


def _angles(max_joints: int = 40) -> st.SearchStrategy[tuple[float, ...]]:
    """Joint angles that are whole wire steps, any joint count (not only 16)."""
    return st.lists(
        st.integers(-32768, 32767).map(lambda v: v * CENTIDEGREE), max_size=max_joints
    ).map(tuple)


_u16 = st.integers(0, 0xFFFF)
_milli = st.integers(0, 0xFFFFFFFF).map(lambda v: v / 1000.0)

frames_st: st.SearchStrategy[Frame] = st.one_of(
    st.builds(JointTargets, _u16, _angles(), _u16.map(lambda ms: ms / 1000.0)),
    st.builds(EStop, _u16),
    st.builds(ClearFault, _u16),
    st.builds(SetGains, _u16, _milli, _milli, _milli),
    st.builds(Ping, _u16),
    st.builds(
        JointState,
        _u16,
        _angles(),
        _u16.map(StatusFlags),
        _u16.map(FaultFlags),
        st.one_of(st.just(math.nan), st.integers(0, 0xFFFE).map(lambda mv: mv / 1000.0)),
        st.integers(0, 0xFFFFFFFF),
    ),
    st.builds(
        Info,
        st.integers(0, 255),
        st.integers(0, 255),
        st.integers(0, 255),
        st.integers(0, 255),
        _u16,
    ),
    st.builds(Fault, _u16, st.sampled_from(list(FaultFlags)), _u16),
    st.builds(Pong, _u16),
)


def _same(a: Frame, b: Frame) -> bool:
    """Equality that treats two nan batteries as equal."""
    if isinstance(a, JointState) and isinstance(b, JointState):
        both_nan = math.isnan(a.battery_v) and math.isnan(b.battery_v)
        return (a.sequence, a.angles_rad, a.status, a.faults, a.device_time_us) == (
            b.sequence,
            b.angles_rad,
            b.status,
            b.faults,
            b.device_time_us,
        ) and (both_nan or math.isclose(a.battery_v, b.battery_v))
    if isinstance(a, JointTargets) and isinstance(b, JointTargets):
        return (
            a.sequence == b.sequence
            and all(
                math.isclose(x, y, abs_tol=1e-12)
                for x, y in zip(a.angles_rad, b.angles_rad, strict=False)
            )
            and len(a.angles_rad) == len(b.angles_rad)
            and math.isclose(a.interpolation_s, b.interpolation_s)
        )
    if isinstance(a, SetGains) and isinstance(b, SetGains):
        return a.sequence == b.sequence and all(
            math.isclose(x, y, abs_tol=1e-9)
            for x, y in ((a.kp, b.kp), (a.kd, b.kd), (a.torque_limit_nm, b.torque_limit_nm))
        )
    return a == b


def _all_same(a: list[Frame], b: list[Frame]) -> bool:
    return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))


@settings(max_examples=300, deadline=None)
@given(frames_st)
def test_round_trip_every_type(frame: Frame) -> None:
    wire = encode(frame)
    (decoded,) = FrameDecoder().feed(wire)
    assert _same(decoded, frame)
    assert encode(decoded) == wire


def test_joint_counts_other_than_16() -> None:
    for count in (0, 1, 8, 17, 255):
        angles = tuple(i * 100 * CENTIDEGREE for i in range(count))
        (state,) = FrameDecoder().feed(
            encode(JointState(1, angles, StatusFlags(0), FaultFlags(0), 12.0))
        )
        assert isinstance(state, JointState)
        assert len(state.angles_rad) == count
    with pytest.raises(ValueError):
        encode(JointTargets(1, (0.0,) * 256, 0.0))


def test_quantisation_and_conventions() -> None:
    (targets,) = FrameDecoder().feed(encode(JointTargets(70000, (0.123456,) * 16, 0.0204)))
    assert isinstance(targets, JointTargets)
    assert targets.sequence == 70000 % 65536
    assert abs(targets.angles_rad[0] - 0.123456) <= CENTIDEGREE / 2
    assert targets.interpolation_s == 0.02
    (state,) = FrameDecoder().feed(
        encode(JointState(2, (0.5,) * 16, StatusFlags(0x8001), FaultFlags(0x4000), math.nan))
    )
    assert isinstance(state, JointState)
    assert math.isnan(state.battery_v)
    assert StatusFlags.ESTOP in state.status and int(state.status) == 0x8001  # unknown bits kept
    assert int(state.faults) == 0x4000
    assert isinstance(state.angles_rad, tuple)
    (state,) = FrameDecoder().feed(encode(JointState(2, (), StatusFlags(0), FaultFlags(0), 99.0)))
    assert isinstance(state, JointState)
    assert state.battery_v == 65.534  # clamped below the "unknown" code


@pytest.mark.parametrize(
    "frame",
    [
        JointTargets(1, (math.radians(328.0),), 0.0),
        JointTargets(1, (math.nan,), 0.0),
        JointTargets(1, (0.0,), -0.001),
        JointTargets(1, (0.0,), 65.6),
        JointTargets(1, (0.0,), math.inf),
        SetGains(1, -1.0, 0.0, 1.0),
        SetGains(1, 1.0, math.nan, 1.0),
        SetGains(1, 1.0, 1.0, 5e6),
        Info(1, 0, 256, 1),
        Fault(1, FaultFlags.WATCHDOG, 70000),
        JointState(1, (math.inf,), StatusFlags(0), FaultFlags(0), 7.0),
        JointState(1, (0.0,), StatusFlags(0), FaultFlags(0), 7.0, 1 << 32),
        JointState(1, (0.0,), StatusFlags(0), FaultFlags(0), 7.0, -1),
    ],
)
def test_unrepresentable_values_raise_value_error(frame: Frame) -> None:
    with pytest.raises(ValueError):
        encode(frame)


def _session() -> list[Frame]:
    angles = tuple(300 * i * CENTIDEGREE for i in range(16))  # 3° steps, exact on the wire
    return [
        Ping(1),
        Info(1, 2, 16, 1, 1),
        SetGains(2, 5.0, 0.1, 10.0),
        JointTargets(3, angles, 0.02),
        JointState(3, angles, StatusFlags.INTERPOLATING, FaultFlags(0), 7.4, 0xFFFFFFFF),
        EStop(4),
        Fault(4, FaultFlags.WATCHDOG, 0),
        ClearFault(5),
        Pong(6),
    ]


def test_split_at_every_byte_boundary() -> None:
    frames = _session()
    stream = b"".join(encode(f) for f in frames)
    assert _all_same(FrameDecoder().feed(stream), frames)
    for cut in range(len(stream) + 1):
        decoder = FrameDecoder()
        assert _all_same(decoder.feed(stream[:cut]) + decoder.feed(stream[cut:]), frames)


@settings(max_examples=100, deadline=None)
@given(st.lists(frames_st, min_size=1, max_size=12), st.data())
def test_random_chunking(frames: list[Frame], data: st.DataObject) -> None:
    stream = b"".join(encode(f) for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=30)))
    decoder = FrameDecoder()
    out: list[Frame] = []
    previous = 0
    for cut in [*cuts, len(stream)]:
        out += decoder.feed(stream[previous:cut])
        previous = cut
    assert _all_same(out, frames)
    assert decoder.dropped_bytes == 0 and decoder.crc_errors == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise(data: bytes) -> None:
    decoder = FrameDecoder()
    decoder.feed(data[:200])
    decoder.feed(data[200:])
    # Whatever it made of the noise, the next real frames get through.
    tail = decoder.feed(bytes(fpga.MAX_PAYLOAD + 12) + encode(Ping(9)) + encode(Pong(10)))
    assert tail[-2:] == [Ping(9), Pong(10)]


@settings(max_examples=200, deadline=None)
@given(st.data(), st.sampled_from(["flip", "drop", "insert"]))
def test_damaged_stream_recovers(data: st.DataObject, kind: str) -> None:
    frames = _session() * 2
    wires = [encode(f) for f in frames]
    index = data.draw(st.integers(0, len(frames) - 4))
    damaged = bytearray(wires[index])
    offset = data.draw(st.integers(0, len(damaged) - 1))
    if kind == "flip":
        damaged[offset] ^= data.draw(st.integers(1, 255))
    elif kind == "drop":
        del damaged[offset]
    else:
        damaged[offset:offset] = data.draw(st.binary(min_size=1, max_size=16))
    stream = b"".join(wires[:index]) + bytes(damaged) + b"".join(wires[index + 1 :])
    decoder = FrameDecoder()
    out = decoder.feed(stream)
    # A false header may hold back up to MAX_PAYLOAD bytes; the link keeps sending.
    out += decoder.feed(bytes(fpga.MAX_PAYLOAD + 12))
    assert _all_same(out[:index], frames[:index])
    tail = frames[index + 1 :]
    assert _all_same(out[-len(tail) :], tail)
    assert len(out) <= len(frames)


def _raw_frame(version: int, frame_type: int, payload: bytes) -> bytes:
    body = struct.pack("<2sBBHH", fpga.SYNC, version, frame_type, 1, len(payload)) + payload
    return body + struct.pack("<H", crc16_ccitt_false(body[2:]))


def test_counters() -> None:
    bad_crc = bytearray(encode(EStop(1)))
    bad_crc[-1] ^= 0x40
    stream = (
        b"\x00\x01\xaa"  # garbage, ending in half a sync
        + bytes(bad_crc)
        + _raw_frame(3, 0x01, b"whatever a later version says")
        + _raw_frame(2, 0x7E, b"")
        + _raw_frame(2, 0x01, struct.pack("<HB", 20, 16) + bytes(4))  # 16 joints, 2 sent
        + _raw_frame(2, 0x02, b"\x00")  # EStop with a payload: a false header
        + encode(Ping(5))
    )
    decoder = FrameDecoder()
    assert decoder.feed(stream) == [Ping(5)]
    assert decoder.crc_errors == 1
    assert decoder.unknown_versions == 1
    assert decoder.unknown_types == 1
    assert decoder.bad_payloads == 1
    assert decoder.frames == 1
    assert decoder.dropped_bytes == 3 + len(bad_crc) + 11


def test_corrupt_length_does_not_stall() -> None:
    wire = bytearray(encode(JointTargets(1, (0.0,) * 16, 0.02)))
    wire[6:8] = struct.pack("<H", 500)  # even payload length: impossible for JointTargets
    decoder = FrameDecoder()
    assert decoder.feed(bytes(wire) + encode(Ping(2))) == [Ping(2)]


@pytest.mark.parametrize(
    ("angles", "joint"),
    [((0.0, math.radians(400.0), math.nan), 2), ((0.1, 0.2, math.inf), 3), ((math.nan,), 1)],
)
def test_an_unrepresentable_angle_is_named_by_its_joint(
    angles: tuple[float, ...], joint: int
) -> None:
    with pytest.raises(ValueError, match=f"joint {joint} angle"):
        encode(JointTargets(1, angles, 0.0))


def _v1_frame(frame_type: int, sequence: int, payload: bytes) -> bytes:
    """A version-1 frame of a type other than Ping/Info (as a version-1 peer sends it)."""
    body = struct.pack("<2sBBHH", fpga.SYNC, 1, frame_type, sequence, len(payload)) + payload
    return body + struct.pack("<H", crc16_ccitt_false(body[2:]))


_v1_frames_st = st.one_of(
    st.builds(  # a v1 JointState: 7 + 2J bytes, no device time
        lambda seq, j: _v1_frame(0x81, seq, struct.pack("<HHHB", 0, 0, 7400, j) + bytes(2 * j)),
        _u16,
        st.integers(0, 20),
    ),
    st.builds(lambda seq: _v1_frame(0x02, seq, b""), _u16),  # a v1 EStop
)


@settings(max_examples=150, deadline=None)
@given(
    st.lists(st.one_of(frames_st.map(lambda f: (f, encode(f))), _v1_frames_st), max_size=10),
    st.data(),
)
def test_mixed_versions_at_every_split(
    items: list[tuple[Frame, bytes] | bytes], data: st.DataObject
) -> None:
    """A stream of version-2 frames, the frozen Ping/Info and a version-1 peer's other frames,
    cut anywhere: exactly the frames of this version come out, the others are counted."""
    stream = b"".join(i[1] if isinstance(i, tuple) else i for i in items)
    expected = [i[0] for i in items if isinstance(i, tuple)]
    cut = data.draw(st.integers(0, len(stream)))
    decoder = FrameDecoder()
    out = decoder.feed(stream[:cut]) + decoder.feed(stream[cut:])
    assert _all_same(out, expected)
    assert decoder.unknown_versions == sum(not isinstance(i, tuple) for i in items)
    assert decoder.dropped_bytes == decoder.crc_errors == 0
