"""Tests of the WIT-motion IMU frame codec (protocol/imu.py)."""

from __future__ import annotations

import math

from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import imu
from protocol.imu import (
    Acceleration,
    Angles,
    AngularRate,
    FrameDecoder,
    ImuFrame,
    Quaternion,
    RegisterValues,
    encode,
)

G = imu.STANDARD_GRAVITY_MPS2
ACCEL_LSB = 16.0 * G / 32768.0
RATE_LSB = math.radians(2000.0) / 32768.0
ANGLE_LSB = math.pi / 32768.0


def _raw(lsb: float) -> st.SearchStrategy[float]:
    """Values that are exact multiples of one wire step, so they survive a round trip."""
    return st.integers(-32768, 32767).map(lambda w: w * lsb)


frames_st: st.SearchStrategy[ImuFrame] = st.one_of(
    st.builds(Acceleration, _raw(ACCEL_LSB), _raw(ACCEL_LSB), _raw(ACCEL_LSB), _raw(0.01)),
    st.builds(AngularRate, _raw(RATE_LSB), _raw(RATE_LSB), _raw(RATE_LSB), _raw(0.01)),
    st.builds(Angles, _raw(ANGLE_LSB), _raw(ANGLE_LSB), _raw(ANGLE_LSB), st.integers(0, 0xFFFF)),
    st.builds(Quaternion, *[_raw(1.0 / 32768.0)] * 4),
    st.builds(RegisterValues, st.tuples(*[st.integers(0, 0xFFFF)] * 4)),
)


def _values(frame: ImuFrame) -> tuple[float, ...]:
    if isinstance(frame, Acceleration):
        return (frame.ax_mps2, frame.ay_mps2, frame.az_mps2, frame.temperature_c)
    if isinstance(frame, AngularRate):
        return (frame.wx_radps, frame.wy_radps, frame.wz_radps, frame.temperature_c)
    if isinstance(frame, Angles):
        return (frame.roll_rad, frame.pitch_rad, frame.yaw_rad, frame.version)
    if isinstance(frame, RegisterValues):
        return tuple(float(w) for w in frame.words)
    return (frame.w, frame.x, frame.y, frame.z)


def _same(a: ImuFrame, b: ImuFrame) -> bool:
    return type(a) is type(b) and all(
        math.isclose(x, y, rel_tol=1e-9, abs_tol=1e-12)
        for x, y in zip(_values(a), _values(b), strict=True)
    )


def _decode_all(data: bytes) -> list[ImuFrame]:
    return FrameDecoder().feed(data)


def test_known_frame_bytes() -> None:
    # az = 1 g = 2048 LSB = 0x0800, temperature 25.00 °C = 2500 = 0x09C4.
    body = bytes([0x55, 0x51, 0x00, 0x00, 0x00, 0x00, 0x00, 0x08, 0xC4, 0x09])
    frame = body + bytes([sum(body) & 0xFF])
    assert encode(Acceleration(0.0, 0.0, G, 25.0)) == frame
    (decoded,) = _decode_all(frame)
    assert isinstance(decoded, Acceleration)
    assert decoded.az_mps2 == G
    assert math.isclose(decoded.temperature_c, 25.0)


def test_scales_of_each_type() -> None:
    rate = _decode_all(encode(AngularRate(math.radians(1000.0), 0.0, 0.0, 0.0)))[0]
    assert isinstance(rate, AngularRate)
    assert math.isclose(rate.wx_radps, math.radians(1000.0), rel_tol=1e-4)
    angles = _decode_all(encode(Angles(math.radians(90.0), math.radians(-45.0), 0.0, 0)))[0]
    assert isinstance(angles, Angles)
    assert math.isclose(angles.roll_rad, math.pi / 2)
    assert math.isclose(angles.pitch_rad, -math.pi / 4)
    quat = _decode_all(encode(Quaternion(0.5, -0.5, 0.25, 0.0)))[0]
    assert quat == Quaternion(0.5, -0.5, 0.25, 0.0)


def test_encode_clamps_and_never_raises() -> None:
    frame = encode(Acceleration(1e9, -1e9, math.nan, math.inf))
    (decoded,) = _decode_all(frame)
    assert isinstance(decoded, Acceleration)
    assert math.isclose(decoded.ax_mps2, 32767 * ACCEL_LSB)
    assert math.isclose(decoded.ay_mps2, -32768 * ACCEL_LSB)
    assert decoded.az_mps2 == 0.0
    assert math.isclose(decoded.temperature_c, 327.67)


@settings(max_examples=200, deadline=None)
@given(frames_st)
def test_round_trip_every_type(frame: ImuFrame) -> None:
    wire = encode(frame)
    assert len(wire) == imu.FRAME_LENGTH
    (decoded,) = _decode_all(wire)
    assert _same(decoded, frame)
    assert encode(decoded) == wire


@settings(max_examples=100, deadline=None)
@given(
    st.floats(-150.0, 150.0),
    st.floats(-34.0, 34.0),
    st.floats(-3.14, 3.14),
)
def test_quantisation_error_is_half_a_step(accel: float, rate: float, angle: float) -> None:
    a = _decode_all(encode(Acceleration(accel, 0.0, 0.0, 20.0)))[0]
    r = _decode_all(encode(AngularRate(rate, 0.0, 0.0, 20.0)))[0]
    g = _decode_all(encode(Angles(angle, 0.0, 0.0, 7)))[0]
    assert isinstance(a, Acceleration) and isinstance(r, AngularRate) and isinstance(g, Angles)
    assert abs(a.ax_mps2 - accel) <= ACCEL_LSB / 2 + 1e-12
    assert abs(r.wx_radps - rate) <= RATE_LSB / 2 + 1e-12
    assert abs(g.roll_rad - angle) <= ANGLE_LSB / 2 + 1e-12


def test_split_at_every_byte_boundary() -> None:
    frames: list[ImuFrame] = [
        Acceleration(0.1, -0.2, 9.8, 25.0),
        AngularRate(0.01, 0.02, -0.03, 25.0),
        Angles(0.1, -0.1, 3.0, 0x9A01),
        RegisterValues((0x1E, 0x06, 0x02, 0xFFFF)),
        Quaternion(1.0 - 1 / 32768, 0.0, 0.0, 0.0),
    ]
    stream = b"".join(encode(f) for f in frames)
    whole = _decode_all(stream)
    assert len(whole) == len(frames)
    for cut in range(len(stream) + 1):
        decoder = FrameDecoder()
        parts = decoder.feed(stream[:cut]) + decoder.feed(stream[cut:])
        assert parts == whole


@settings(max_examples=100, deadline=None)
@given(st.lists(frames_st, min_size=1, max_size=20), st.data())
def test_random_chunking(frames: list[ImuFrame], data: st.DataObject) -> None:
    stream = b"".join(encode(f) for f in frames)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=30)))
    decoder = FrameDecoder()
    out: list[ImuFrame] = []
    previous = 0
    for cut in [*cuts, len(stream)]:
        out += decoder.feed(stream[previous:cut])
        previous = cut
    assert len(out) == len(frames)
    assert all(_same(a, b) for a, b in zip(out, frames, strict=True))
    assert decoder.dropped_bytes == 0 and decoder.bad_checksums == 0


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=400))
def test_random_bytes_never_raise_and_are_accounted(data: bytes) -> None:
    decoder = FrameDecoder()
    decoder.feed(data[: len(data) // 2])
    decoder.feed(data[len(data) // 2 :])
    consumed = decoder.dropped_bytes + imu.FRAME_LENGTH * (decoder.frames + decoder.unknown_types)
    assert 0 <= len(data) - consumed < imu.FRAME_LENGTH


@settings(max_examples=200, deadline=None)
@given(
    st.lists(frames_st, min_size=8, max_size=16),
    st.data(),
    st.sampled_from(["flip", "drop", "insert"]),
)
def test_damaged_stream_recovers(frames: list[ImuFrame], data: st.DataObject, kind: str) -> None:
    wires = [encode(f) for f in frames]
    damaged_index = data.draw(st.integers(0, len(frames) - 5))
    offset = data.draw(st.integers(0, imu.FRAME_LENGTH - 1))
    damaged = bytearray(wires[damaged_index])
    if kind == "flip":
        damaged[offset] ^= data.draw(st.integers(1, 255))
    elif kind == "drop":
        del damaged[offset]
    else:
        damaged[offset:offset] = data.draw(st.binary(min_size=1, max_size=12))
    stream = b"".join(wires[:damaged_index]) + bytes(damaged) + b"".join(wires[damaged_index + 1 :])
    out = _decode_all(stream)
    assert all(_same(a, b) for a, b in zip(out, frames[:damaged_index], strict=False))
    # A checksum is one byte, so a false frame may swallow the start of the next frame or two;
    # everything after that must come back.
    tail = frames[damaged_index + 3 :]
    assert len(out) >= len(tail)
    assert all(_same(a, b) for a, b in zip(out[-len(tail) :], tail, strict=True))


def test_counters() -> None:
    good = encode(Angles(0.0, 0.0, 1.0, 20))
    bad = bytearray(good)
    bad[10] ^= 0xFF
    magnetometer = bytes([0x55, 0x54, 1, 0, 2, 0, 3, 0, 0, 0])
    magnetometer += bytes([sum(magnetometer) & 0xFF])
    garbage = bytes([0x00, 0x13, 0xAA])
    decoder = FrameDecoder()
    out = decoder.feed(garbage + bytes(bad) + magnetometer + good)
    assert len(out) == 1 and isinstance(out[0], Angles)
    assert decoder.bad_checksums >= 1
    assert decoder.unknown_types == 1
    assert decoder.frames == 1
    # The garbage and the whole bad frame are dropped (the bad frame holds no other 0x55).
    assert decoder.dropped_bytes == len(garbage) + imu.FRAME_LENGTH


_any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=200, deadline=None)
@given(st.lists(_any_float, min_size=10, max_size=10))
def test_a_samples_frames_are_those_of_encode(values: list[float]) -> None:
    # any float, out of range and nan included: the same bytes as the three frames encoded
    ax, ay, az, wx, wy, wz, roll, pitch, yaw, temp = values
    version = 0x8123
    expected = (
        encode(Acceleration(ax, ay, az, temp))
        + encode(AngularRate(wx, wy, wz, temp))
        + encode(Angles(roll, pitch, yaw, version))
    )
    sample = imu.encode_sample((ax, ay, az), (wx, wy, wz), (roll, pitch, yaw), temp, version)
    assert sample == expected


# -- the version word, the register-read answer and the configuration commands --------------


def test_version_word_is_unsigned_and_kept() -> None:
    # WIT's SDK stores the 0x53 frame's fourth word in register VERSION (0x2E), unsigned.
    body = bytes([0x55, 0x53, 0, 0, 0, 0, 0, 0, 0x34, 0x92])
    (angles,) = _decode_all(body + bytes([sum(body) & 0xFF]))
    assert isinstance(angles, Angles) and angles.version == 0x9234
    assert encode(angles) == body + bytes([sum(body) & 0xFF])


def test_register_answer_bytes() -> None:
    # RSW 0x001E, RRATE 0x0006, BAUD 0x0002, AXOFFSET 0xFFFE: the answer to FF AA 27 02 00
    body = bytes([0x55, 0x5F, 0x1E, 0x00, 0x06, 0x00, 0x02, 0x00, 0xFE, 0xFF])
    wire = body + bytes([sum(body) & 0xFF])
    (answer,) = _decode_all(wire)
    assert answer == RegisterValues((0x1E, 0x06, 0x02, 0xFFFE))
    assert encode(answer) == wire
    assert imu.encode_words(0x5F, (0x1E, 6, 2, -2)) == wire


def test_command_bytes() -> None:
    assert imu.encode_unlock() == bytes.fromhex("ffaa6988b5")
    assert imu.encode_save() == bytes.fromhex("ffaa000000")
    assert imu.encode_read(imu.REG_RSW) == bytes.fromhex("ffaa270200")
    assert imu.encode_set_rate(200) == bytes.fromhex("ffaa030b00")
    assert imu.encode_set_rate(10.0) == bytes.fromhex("ffaa030600")
    assert imu.encode_set_baud(115200) == bytes.fromhex("ffaa040600")
    assert imu.encode_set_baud(9600) == bytes.fromhex("ffaa040200")
    assert imu.encode_set_baud(2400) == bytes.fromhex("ffaa040000")
    content = imu.Content.ACC | imu.Content.GYRO | imu.Content.ANGLE
    assert imu.encode_set_content(content) == bytes.fromhex("ffaa020e00")
    assert imu.encode_set_content(imu.FACTORY_CONTENT) == bytes.fromhex("ffaa021e00")
    assert imu.encode_set_content(imu.Content.QUATER) == bytes.fromhex("ffaa020002")


def test_codes_both_ways() -> None:
    for rate, code in imu.RATE_CODES.items():
        assert imu.rate_hz_of(code) == rate
    for baud, code in imu.BAUD_CODES.items():
        assert imu.baud_of(code) == baud
    assert imu.rate_hz_of(imu.RATE_NONE) is None and imu.rate_hz_of(imu.RATE_ONCE) is None
    assert imu.baud_of(10) is None


def test_bad_command_arguments_raise_value_error() -> None:
    for call in (
        lambda: imu.encode_set_rate(150.0),
        lambda: imu.encode_set_baud(14400),
        lambda: imu.encode_set_content(0x1000),
        lambda: imu.encode_write(0x100, 0),
    ):
        try:
            call()
        except ValueError as exc:
            assert str(exc)
        else:
            raise AssertionError("no ValueError")


commands_st = st.builds(imu.Command, st.integers(0, 0xFF), st.integers(0, 0xFFFF))


def _command_bytes(c: imu.Command) -> bytes:
    return imu.encode_write(c.register, c.value)


@settings(max_examples=200, deadline=None)
@given(st.lists(commands_st, max_size=12), st.data())
def test_commands_round_trip_at_any_split(commands: list[imu.Command], data: st.DataObject) -> None:
    stream = b"".join(_command_bytes(c) for c in commands)
    cuts = sorted(data.draw(st.lists(st.integers(0, len(stream)), max_size=10)))
    decoder = imu.CommandDecoder()
    out: list[imu.Command] = []
    previous = 0
    for cut in [*cuts, len(stream)]:
        out += decoder.feed(stream[previous:cut])
        previous = cut
    assert out == commands
    assert decoder.dropped_bytes == 0


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300), st.binary(max_size=8), commands_st)
def test_command_decoder_resyncs_after_garbage(
    garbage: bytes, more: bytes, command: imu.Command
) -> None:
    # Garbage (random, so it may hold FF AA and false commands) never raises; a real
    # command after a gap of non-FF bytes at least 5 long is always found, and every byte
    # is a command's or counted as dropped.
    decoder = imu.CommandDecoder()
    gap = b"\x00" * imu.COMMAND_LENGTH
    out = decoder.feed(garbage + gap) + decoder.feed(more.replace(b"\xff", b"") + gap)
    out += decoder.feed(_command_bytes(command))
    assert out[-1] == command
    total = len(garbage) + len(more.replace(b"\xff", b"")) + 2 * len(gap) + imu.COMMAND_LENGTH
    assert decoder.dropped_bytes + imu.COMMAND_LENGTH * decoder.commands == total


@settings(max_examples=200, deadline=None)
@given(
    st.lists(st.tuples(*[st.integers(0, 0xFFFF)] * 4), min_size=1, max_size=8),
    st.binary(max_size=60),
    st.data(),
)
def test_register_answers_in_mutated_streams(
    answers: list[tuple[int, int, int, int]], noise: bytes, data: st.DataObject
) -> None:
    # Register answers interleaved with sample frames and noise, split anywhere: no
    # exception, and every answer after the noise comes back (a false frame may swallow a
    # frame or two right after the noise: the clean tail is compared).
    sample = imu.encode_sample((0.0, 0.0, G), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 25.0, 1)
    clean = b"".join(sample + encode(RegisterValues(a)) for a in answers)
    pad = sample * 3
    stream = noise + pad + clean
    cut = data.draw(st.integers(0, len(stream)))
    decoder = FrameDecoder()
    out = decoder.feed(stream[:cut]) + decoder.feed(stream[cut:])
    got = [f.words for f in out if isinstance(f, RegisterValues)]
    assert got[-len(answers) :] == answers
    consumed = decoder.dropped_bytes + imu.FRAME_LENGTH * (decoder.frames + decoder.unknown_types)
    assert consumed == len(stream)
