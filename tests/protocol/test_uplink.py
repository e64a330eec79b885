"""Tests of protocol/uplink.py: round trips, refusals, fuzz, the schema file and map tiles."""

from __future__ import annotations

import contextlib
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import BaseModel

from protocol import uplink as u

SCHEMA_FILE = Path(__file__).resolve().parents[2] / "protocol" / "uplink_schema.json"

CLIENT_SAMPLES: list[BaseModel] = [
    u.Hello(token="s3cret", role=u.Role.OPERATOR, client_name="laptop"),
    u.SetGoal(id=1, x_m=2.5, y_m=-1.0),
    u.SetGoal(id="g2", x_m=0, y_m=0, yaw_deg=90.0),
    u.Cancel(id=2),
    u.Stop(id=3),
    u.Estop(id=4),
    u.ReleaseEstop(id=5),
    u.SetMode(id=6, mode=u.CommandMode.FOLLOW),
    u.SetGait(id=7, amplitude_deg=30.0, temporal_freq_radps=2.0, spatial_freq_rad=0.785),
    u.SetGait(id=8, amplitude_deg=20.0),
    u.SetSteering(id=9, k_p=0.05),
    u.SetSteering(id=10, k_p=0.1, k_d_s=0.02, u_lim_deg=15, r_los_m=1.0, r_ac_m=0.3),
    u.GetMap(id=11),
    u.SaveMap(id=12),
    u.SaveMap(id=13, name="lab_2024-05.v1"),
    u.Release(id=14),
    u.Resume(id=15),
    u.Ping(id=-16),
]

RATES = u.TelemetryRates(status_hz=2, pose_hz=20, joints_hz=10, scan_hz=5, map_hz=1)
SERVER_SAMPLES: list[BaseModel] = [
    u.Welcome(
        robot_name="snake",
        joint_count=16,
        role=u.Role.OBSERVER,
        server_time_s=12.5,
        max_message_bytes=65536,
        command_rate_limit_hz=20,
        rates=RATES,
    ),
    u.Ack(id=1),
    u.Ack(id="x", result={"version": 3, "path": "/var/lib/x.yaml", "nested": [1, None, "a"]}),
    u.Error(id=None, code=u.ErrorCode.MALFORMED, message="not JSON"),
    u.Error(id=7, code=u.ErrorCode.INVALID_FIELD, message="too big", field="amplitude_deg"),
    u.Status(
        stamp_s=1.0,
        mode=u.RobotMode.TRACKING,
        battery_v=11.8,
        faults=["lidar_stale"],
        loop_lateness_p99_ms=1.5,
        loop_lag_ms=0.2,
        operator_present=True,
        uptime_s=100.0,
        speed_mps=0.03,
        cross_track_m=-0.02,
        goal=(3.0, 4.0),
    ),
    u.Status(stamp_s=0.0, mode=u.RobotMode.IDLE),
    u.Pose(
        stamp_s=2.0, x_m=1.0, y_m=2.0, yaw_rad=-3.1, covariance=[0.01, 0, 0, 0, 0.01, 0, 0, 0, 1e-4]
    ),
    u.PathMessage(stamp_s=3.0, waypoints=[(0, 0), (1, 1)], curve=[(0, 0), (0.5, 0.6), (1, 1)]),
    u.PathMessage(stamp_s=3.0, waypoints=[], curve=[]),
    u.Scan(
        stamp_s=4.0,
        pose=u.ScanPose(x_m=0.1, y_m=0.2, yaw_rad=0.3),
        angles_rad=[-1.0, 0.0, 1.0],
        ranges_m=[1.5, None, 24.0],
    ),
    u.MapMessage(
        stamp_s=5.0,
        version=7,
        resolution_m=0.05,
        origin_x_m=-10,
        origin_y_m=-10,
        width=400,
        height=300,
        tile_size_cells=64,
        tile_origin_x_m=-6.8,
        tile_origin_y_m=-10,
        full=True,
        tiles=[(-1, 0), (0, 0), (5, 4)],
    ),
    u.Joints(stamp_s=6.0, targets_deg=[1.0] * 16, actual_deg=[0.9] * 16),
    u.Event(stamp_s=7.0, kind=u.EventKind.GOAL_REACHED, message="arrived", data={"x_m": 3.0}),
]


def test_every_message_type_has_a_sample() -> None:
    assert {m.model_fields["type"].default for m in map(type, CLIENT_SAMPLES)} == set(
        u._CLIENT_TYPES
    )
    assert {m.model_fields["type"].default for m in map(type, SERVER_SAMPLES)} == set(
        u._SERVER_TYPES
    )


@pytest.mark.parametrize("msg", CLIENT_SAMPLES, ids=lambda m: str(m.type))  # type: ignore[attr-defined]
def test_client_round_trip(msg: BaseModel) -> None:
    text = u.encode_message(msg)
    assert u.parse_client_message(text) == msg
    assert u.parse_client_message(text.encode()) == msg


@pytest.mark.parametrize("msg", SERVER_SAMPLES, ids=lambda m: str(m.type))  # type: ignore[attr-defined]
def test_server_round_trip(msg: BaseModel) -> None:
    text = u.encode_message(msg)
    assert u.parse_server_message(text) == msg


def test_documented_hello_example_parses() -> None:
    hello = u.parse_client_message(
        '{"type": "hello", "protocol": 2, "token": "abc", "role": "operator"}'
    )
    assert isinstance(hello, u.Hello)
    assert hello.role is u.Role.OPERATOR


def _refusal(raw: str | bytes, **kwargs: int) -> u.UplinkError:
    with pytest.raises(u.UplinkError) as info:
        u.parse_client_message(raw, **kwargs)
    return info.value


@pytest.mark.parametrize(
    ("raw", "code", "field"),
    [
        ("not json", u.ErrorCode.MALFORMED, None),
        (b"\xff\xfe", u.ErrorCode.MALFORMED, None),
        ("[1, 2]", u.ErrorCode.MALFORMED, None),
        ('"hello"', u.ErrorCode.MALFORMED, None),
        ("{}", u.ErrorCode.UNKNOWN_TYPE, "type"),
        ('{"type": 3}', u.ErrorCode.UNKNOWN_TYPE, "type"),
        ('{"type": "teleport", "id": 1}', u.ErrorCode.UNKNOWN_TYPE, "type"),
        ('{"type": "welcome"}', u.ErrorCode.UNKNOWN_TYPE, "type"),
        (
            '{"type": "hello", "protocol": 1, "token": "t"}',
            u.ErrorCode.UNSUPPORTED_PROTOCOL,
            "protocol",
        ),
        ('{"type": "hello", "token": ""}', u.ErrorCode.INVALID_FIELD, "token"),
        ('{"type": "hello"}', u.ErrorCode.INVALID_FIELD, "token"),
        ('{"type": "hello", "token": "t", "role": "god"}', u.ErrorCode.INVALID_FIELD, "role"),
        ('{"type": "ping"}', u.ErrorCode.INVALID_FIELD, "id"),
        ('{"type": "ping", "id": true}', u.ErrorCode.INVALID_FIELD, "id"),
        ('{"type": "ping", "id": ""}', u.ErrorCode.INVALID_FIELD, "id"),
        ('{"type": "ping", "id": 1, "extra": 0}', u.ErrorCode.INVALID_FIELD, "extra"),
        ('{"type": "set_goal", "id": 1, "x_m": "1", "y_m": 0}', u.ErrorCode.INVALID_FIELD, "x_m"),
        ('{"type": "set_goal", "id": 1, "x_m": 1e300, "y_m": 0}', u.ErrorCode.INVALID_FIELD, "x_m"),
        ('{"type": "set_goal", "id": 1, "x_m": 1}', u.ErrorCode.INVALID_FIELD, "y_m"),
        (
            '{"type": "set_gait", "id": 1, "amplitude_deg": 61}',
            u.ErrorCode.INVALID_FIELD,
            "amplitude_deg",
        ),
        (
            '{"type": "set_gait", "id": 1, "amplitude_deg": -1}',
            u.ErrorCode.INVALID_FIELD,
            "amplitude_deg",
        ),
        ('{"type": "set_gait", "id": 1}', u.ErrorCode.INVALID_FIELD, None),
        ('{"type": "set_steering", "id": 1}', u.ErrorCode.INVALID_FIELD, None),
        (
            '{"type": "set_steering", "id": 1, "u_lim_deg": 0}',
            u.ErrorCode.INVALID_FIELD,
            "u_lim_deg",
        ),
        ('{"type": "set_mode", "id": 1, "mode": "fly"}', u.ErrorCode.INVALID_FIELD, "mode"),
        (
            '{"type": "save_map", "id": 1, "name": "../etc/passwd"}',
            u.ErrorCode.INVALID_FIELD,
            "name",
        ),
        ('{"type": "save_map", "id": 1, "name": ".hidden"}', u.ErrorCode.INVALID_FIELD, "name"),
    ],
)
def test_bad_input_is_refused_with_a_named_problem(
    raw: str | bytes, code: u.ErrorCode, field: str | None
) -> None:
    err = _refusal(raw)
    assert err.code is code
    assert err.field == field
    assert str(err)


def test_nan_and_infinity_are_refused() -> None:
    for raw in (
        '{"type": "set_goal", "id": 1, "x_m": NaN, "y_m": 0}',
        '{"type": "set_goal", "id": 1, "x_m": Infinity, "y_m": 0}',
    ):
        assert _refusal(raw).code in (u.ErrorCode.MALFORMED, u.ErrorCode.INVALID_FIELD)


def test_nan_refusal_names_the_id_and_the_field() -> None:
    err = _refusal('{"type": "set_gait", "id": "g1", "amplitude_deg": 20, "spatial_freq_rad": NaN}')
    assert (err.code, err.message_id, err.field) == (
        u.ErrorCode.MALFORMED,
        "g1",
        "spatial_freq_rad",
    )
    nested = _refusal('{"type": "set_goal", "id": 7, "x_m": 1, "y_m": 2, "z": [0, -Infinity]}')
    assert (nested.message_id, nested.field) == (7, "z.1")
    broken = _refusal('{"type": "set_goal", "id": 7, "x_m": NaN')  # not JSON at all: no id
    assert (broken.code, broken.message_id, broken.field) == (u.ErrorCode.MALFORMED, None, None)


def test_too_large_names_the_id_when_it_can_be_read() -> None:
    big = json.dumps({"type": "ping", "id": 12, "pad": "x" * 70_000})
    assert _refusal(big).message_id == 12
    assert _refusal(big.encode()).message_id == 12
    assert _refusal("[" * 70_000).message_id is None
    huge = json.dumps({"type": "ping", "id": 12, "pad": "x" * (u.TOO_LARGE_ID_FACTOR * 65_536)})
    assert _refusal(huge).message_id is None  # beyond what is worth reading


def test_refusal_carries_the_command_id() -> None:
    err = _refusal('{"type": "set_gait", "id": "abc", "amplitude_deg": 99}')
    assert err.message_id == "abc"
    assert "amplitude_deg" in str(err)


def test_oversize_is_refused_before_parsing() -> None:
    big = json.dumps({"type": "ping", "id": 1, "pad": "x" * 70_000})
    err = _refusal(big)
    assert err.code is u.ErrorCode.TOO_LARGE
    assert _refusal(big.encode()).code is u.ErrorCode.TOO_LARGE
    assert _refusal('{"type": "ping", "id": 1}', max_bytes=10).code is u.ErrorCode.TOO_LARGE
    # Multi-byte characters count as their UTF-8 size.
    assert _refusal('{"type":"ping","id":"' + "é" * 20 + '"}', max_bytes=50).code is (
        u.ErrorCode.TOO_LARGE
    )


def test_deep_nesting_is_refused_not_crashing() -> None:
    raw = "[" * 20_000 + "]" * 20_000
    assert _refusal(raw).code is u.ErrorCode.MALFORMED


def test_list_lengths_are_bounded() -> None:
    msg = {"type": "path", "stamp_s": 0, "waypoints": [], "curve": [[0, 0]] * (u.MAX_POINTS + 1)}
    with pytest.raises(u.UplinkError) as info:
        u.parse_server_message(json.dumps(msg))
    assert info.value.field == "curve"


def test_scan_lengths_must_match() -> None:
    msg = {"type": "scan", "stamp_s": 0, "pose": {"x_m": 0, "y_m": 0, "yaw_rad": 0},
           "angles_rad": [0.0, 1.0], "ranges_m": [1.0]}  # fmt: skip
    with pytest.raises(u.UplinkError):
        u.parse_server_message(json.dumps(msg))


def test_map_tiles_must_lie_in_the_grid() -> None:
    # a 100 x 100 grid whose cell [0, 0] is lattice cell (-10, 30): tiles x -1..1, y 0..2
    base = {"type": "map", "stamp_s": 0, "version": 1, "resolution_m": 0.05,
            "origin_x_m": 0, "origin_y_m": 0, "width": 100, "height": 100,
            "tile_size_cells": 64, "tile_origin_x_m": 0.5, "tile_origin_y_m": -1.5,
            "full": False}  # fmt: skip
    u.parse_server_message(json.dumps({**base, "tiles": [[-1, 0], [1, 2]]}))
    for tiles in ([[2, 0]], [[-2, 0]], [[0, 3]], [[0, 0], [0, 0]], [0], [[0, 2**31]]):
        with pytest.raises(u.UplinkError):
            u.parse_server_message(json.dumps({**base, "tiles": tiles}))
    off_lattice = {**base, "tile_origin_x_m": 0.51, "tiles": []}
    with pytest.raises(u.UplinkError, match="whole number of cells"):
        u.parse_server_message(json.dumps(off_lattice))


@settings(max_examples=300, deadline=None)
@given(st.one_of(st.text(max_size=300), st.binary(max_size=300)))
def test_fuzz_random_input_raises_only_uplink_error(raw: str | bytes) -> None:
    for parse in (u.parse_client_message, u.parse_server_message):
        with contextlib.suppress(u.UplinkError):
            parse(raw)


_json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=10),
    lambda inner: (
        st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4)
    ),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from(sorted(u._CLIENT_TYPES) + sorted(u._SERVER_TYPES)),
    st.dictionaries(
        st.sampled_from(["id", "token", "x_m", "y_m", "amplitude_deg", "mode", "stamp_s",
                         "tiles", "width", "curve", "protocol", "role", "result"]),
        _json_values,
        max_size=6,
    ),
)  # fmt: skip
def test_fuzz_typed_objects_raise_only_uplink_error(kind: str, fields: dict[str, object]) -> None:
    raw = json.dumps({"type": kind, **fields})
    for parse in (u.parse_client_message, u.parse_server_message):
        with contextlib.suppress(u.UplinkError):
            parse(raw)


def test_checked_in_schema_is_current() -> None:
    expected = json.loads(json.dumps(u.json_schema()))
    current = json.loads(SCHEMA_FILE.read_text())
    assert current == expected, (
        "protocol/uplink_schema.json is stale; regenerate it with:\n"
        "    .venv/bin/python -m protocol.uplink > protocol/uplink_schema.json"
    )


def test_schema_names_every_message_type() -> None:
    mapping = u.json_schema()["discriminator"]["mapping"]
    assert set(mapping) == set(u._CLIENT_TYPES) | set(u._SERVER_TYPES)


def test_map_tile_round_trip() -> None:
    rng = np.random.default_rng(1)
    cells = rng.choice(np.array([-1, 0, 50, 100], dtype=np.int8), size=(7, 7))
    tile = u.MapTile(version=9, tx=-3, ty=2**31 - 1, cells=cells)
    frame = u.encode_map_tile(tile)
    assert frame[:5] == b"SNKM\x02"
    assert len(frame) == u.MAP_FRAME_HEADER.size + 49
    back = u.decode_map_tile(frame)
    assert (back.version, back.tx, back.ty, back.size) == (9, -3, 2**31 - 1, 7)
    np.testing.assert_array_equal(back.cells, cells)


def test_bad_map_frames_are_refused() -> None:
    good = u.encode_map_tile(u.MapTile(1, 0, 0, np.zeros((2, 2), dtype=np.int8)))
    bad_value = good[:-1] + bytes([101])
    old_version = good[:4] + b"\x01" + good[5:]
    not_square = good[:20] + (2).to_bytes(2, "little") + (1).to_bytes(2, "little") + good[24:26]
    for frame in (b"", good[:10], b"XXXX" + good[4:], good + b"\x00", bad_value, old_version,
                  not_square):  # fmt: skip
        with pytest.raises(u.UplinkError):
            u.decode_map_tile(frame)
    with pytest.raises(ValueError, match="square"):
        u.encode_map_tile(u.MapTile(1, 0, 0, np.zeros((2, 3), dtype=np.int8)))


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=64))
def test_fuzz_map_frames_raise_only_uplink_error(data: bytes) -> None:
    with contextlib.suppress(u.UplinkError):
        u.decode_map_tile(b"SNKM\x02" + data)


@settings(max_examples=200, deadline=None)
@given(
    st.integers(-500, 500), st.integers(-500, 500), st.integers(1, 300), st.integers(1, 300),
    st.sampled_from([1, 8, 64]),
)  # fmt: skip
def test_tile_span_covers_the_grid_exactly(ox: int, oy: int, w: int, h: int, t: int) -> None:
    tx0, ty0, tx1, ty1 = u.tile_span(ox, oy, w, h, t)
    covered = np.zeros((h, w), dtype=np.int32)
    for ty in range(ty0, ty1):
        for tx in range(tx0, tx1):
            x0, y0 = max(0, tx * t - ox), max(0, ty * t - oy)
            x1, y1 = min(w, tx * t + t - ox), min(h, ty * t + t - oy)
            assert x0 < x1 and y0 < y1  # every tile of the span overlaps the grid
            covered[y0:y1, x0:x1] += 1
    assert np.all(covered == 1)
