"""The recorder's writer: rotation, the bound on disk, dropping under pressure, a disk that
fails, and a file read while still being written (what a SIGKILL leaves)."""

from __future__ import annotations

import base64
import json
import threading
import time
from pathlib import Path
from typing import Any

import hypothesis.extra.numpy as hnp
import jsonschema
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from onboard.control.target import TargetDetection
from onboard.datatypes import LaserScan, OccupancyView
from onboard.recorder import Recorder, RecorderParams, hook, read_messages
from onboard.recorder.hook import RateGate
from onboard.recorder.reader import RecordingError, scan_from_message, undelta_bits
from protocol import foxglove as fg


def _log(v: tuple[float, str]) -> dict[str, Any]:
    return fg.log(v[0], "info", v[1])


def _wait_written(rec: Recorder, n: int) -> None:
    """Wait (wall clock, for the thread) until ``n`` messages are written; fails after 20 s."""
    deadline = time.monotonic() + 20.0
    while sum(rec.written.values()) < n:
        assert time.monotonic() < deadline, "the writer thread did not keep up"
        time.sleep(0.01)


def test_files_rotate_by_age_and_the_oldest_go_beyond_the_bound(tmp_path: Path) -> None:
    params = RecorderParams(max_file_age_s=2.0, max_total_mb=0.02, fsync=False)
    rec = Recorder(params, tmp_path)
    rec.start()
    text = "x" * 400
    for k in range(400):  # 40 s of the robot's clock, 10 messages a second
        rec.offer("/events", k * 0.1, _log, (k * 0.1, f"{k} {text}"))
    rec.stop()
    files = rec.files.files
    assert len(files) == 20  # a new file every 2 s of the robot's clock
    left = sorted(tmp_path.glob("*.mcap"))
    assert rec.files.deleted == files[: len(files) - len(left)]  # the oldest first
    assert sum(p.stat().st_size for p in left) <= 0.02 * 1024 * 1024
    assert left == files[len(files) - len(left) :]
    first = read_messages(left[0])
    assert first.complete
    assert len(first.messages) == 20


def test_files_rotate_by_size(tmp_path: Path) -> None:
    params = RecorderParams(max_file_mb=0.01, compression="none", fsync=False)
    rec = Recorder(params, tmp_path)
    rec.start()
    for k in range(300):  # 30 s, 10 messages (one chunk, ~2.6 kB) a second
        rec.offer("/events", k * 0.1, _log, (k * 0.1, "y" * 200))
    rec.stop()
    files = sorted(tmp_path.glob("*.mcap"))
    assert len(files) >= 5
    assert sum(len(read_messages(p).messages) for p in files) == 300
    # a file is closed at the first chunk beyond the size: one chunk (3.3 kB) and the
    # summary (2 kB) over at most
    assert all(p.stat().st_size < 0.01 * 1024 * 1024 + 6144 for p in files)


def test_a_full_queue_drops_and_counts_without_waiting(tmp_path: Path) -> None:
    gate = threading.Event()

    def slow(v: tuple[float, str]) -> dict[str, Any]:
        gate.wait(20.0)
        return _log(v)

    rec = Recorder(RecorderParams(queue_messages=16, fsync=False), tmp_path)
    rec.start()
    for k in range(200):
        rec.offer("/events", k * 0.01, slow, (k * 0.01, "m"))
    assert rec.offered == 200
    assert 200 - 17 <= rec.dropped <= 200 - 16
    gate.set()
    rec.stop()
    assert sum(rec.written.values()) + rec.dropped == 200


def test_a_failing_disk_stops_the_recording_not_the_caller(tmp_path: Path) -> None:
    blocker = tmp_path / "not-a-directory"
    blocker.write_text("")
    rec = Recorder(RecorderParams(fsync=False), blocker / "recordings")
    rec.start()
    for k in range(50):
        rec.offer("/events", k * 0.1, _log, (k * 0.1, "m"))
    rec.stop()
    assert rec.failed is not None and "recording stopped" in rec.failed
    assert not rec.written


def test_a_message_that_cannot_be_built_is_dropped_alone(tmp_path: Path) -> None:
    def broken(_: object) -> dict[str, Any]:
        raise KeyError("a bug in a builder")

    rec = Recorder(RecorderParams(fsync=False, file=tmp_path / "one.mcap"), tmp_path)
    rec.start()
    rec.offer("/events", 0.0, _log, (0.0, "before"))
    rec.offer("/events", 0.1, broken, None)
    rec.offer("/no/such/topic", 0.2, _log, (0.2, "unknown topic"))
    rec.offer("/events", 0.3, _log, (0.3, "after"))
    rec.stop()
    assert rec.errors == 2 and rec.failed is None
    got = read_messages(tmp_path / "one.mcap")
    assert [m.data["message"] for m in got.messages] == ["[info] before", "[info] after"]


def test_an_open_file_reads_up_to_its_last_chunk(tmp_path: Path) -> None:
    """What a SIGKILL leaves: no summary, no footer; every chunk flushed a second apart."""
    path = tmp_path / "live.mcap"
    rec = Recorder(RecorderParams(file=path, chunk_s=1.0), tmp_path)
    rec.start()
    for k in range(55):  # 5.4 s of the robot's clock
        rec.offer("/events", k * 0.1, _log, (k * 0.1, f"m{k}"))
    _wait_written(rec, 55)
    got = read_messages(path)  # the writer is still open
    assert not got.complete
    # chunks closed at 1.0, 2.0, ... 5.0 s: the messages up to 5.0 s are on the disk
    assert [m.data["message"] for m in got.messages] == [f"[info] m{k}" for k in range(51)]
    rec.stop()
    assert read_messages(path).complete


def test_not_an_mcap_file_is_one_clear_error(tmp_path: Path) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"hello, this is not mcap at all")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_messages(bad)


def test_the_rate_gate_passes_once_per_period_and_never_bursts() -> None:
    gate = RateGate(25.0)
    ticks = [k * 0.02 for k in range(500)]  # 10 s at 50 Hz
    assert sum(gate(t) for t in ticks) == 250
    gate = RateGate(10.0)
    passed = [t for t in (0.0, 0.05, 0.31, 0.32, 0.4, 0.45) if gate(t)]
    assert passed == [0.0, 0.31, 0.4]


def _validate(name: str, message: dict[str, Any]) -> None:
    jsonschema.Draft7Validator(fg.schema(name)).validate(message)


def test_each_builder_fits_its_schema_and_the_scan_round_trips() -> None:
    angles = np.linspace(-np.pi, np.pi, 400, endpoint=False)[::-1].copy()
    ranges = np.full(400, 2.5)
    ranges[::7] = np.nan
    ranges[3] = np.inf
    scan = LaserScan(
        stamp_s=12.5,
        angles_rad=angles,
        ranges_m=ranges,
        quality=np.full(400, 47, dtype=np.uint8),
        point_times_s=np.linspace(12.4, 12.5, 400),
    )
    msg = hook._scan((scan, True))
    _validate("foxglove.LaserScan", msg)
    back = scan_from_message(json.loads(fg.encode(msg)))
    assert np.array_equal(back.angles_rad, scan.angles_rad)
    assert np.array_equal(back.point_times_s, scan.point_times_s)  # type: ignore[arg-type]
    assert np.array_equal(back.valid_mask(), scan.valid_mask())
    assert np.array_equal(back.ranges_m[back.valid_mask()], ranges[scan.valid_mask()])
    assert msg["end_angle"] - msg["start_angle"] == pytest.approx(-2 * np.pi * 399 / 400)
    cells = np.full((6, 8), -1, dtype=np.int8)
    cells[2, 3], cells[4, 5] = 0, 100
    view = OccupancyView(cells, 0.05, 1.0, 2.0, 7)
    grid = hook._grid((3.0, view))
    _validate("foxglove.Grid", grid)
    # cropped to the known cells: rows 2-4, columns 3-5, the origin moved with them
    assert grid["column_count"] == 3 and len(base64.b64decode(grid["data"])) == 9
    assert grid["pose"]["position"]["x"] == pytest.approx(1.15)
    assert grid["pose"]["position"]["y"] == pytest.approx(2.10)
    assert grid["map_version"] == 7
    target = TargetDetection(3.0, 0.5, 0.1, 0.1, 0.002, 12)
    _validate("snake.Target", hook._target(target))
    _validate("snake.Steering", hook._steering((3.0, "tracking", 0.1, 0.2, 0.1, float("nan"), 1.0)))
    _validate("snake.Steering", hook._steering((3.0, "idle", 0.0)))
    _validate("foxglove.Log", fg.log(3.0, "fault_raised", "lidar stale"))
    assert fg.log(3.0, "fault_raised", "x")["level"] == fg.LOG_ERROR
    _validate("foxglove.PosesInFrame", fg.poses_in_frame(3.0, [(0.0, 0.0), (1.0, 1.0)]))
    _validate("foxglove.FrameTransform", hook._tf_head((3.0, 1.0, 2.0, 0.1, -0.1, 1.5)))


@given(
    hnp.arrays(
        np.float64,
        st.integers(0, 300),
        elements=st.floats(allow_nan=True, allow_infinity=True, width=64),
    )
)
def test_delta_bits_round_trips_every_float64_bit_for_bit(values: np.ndarray[Any, Any]) -> None:
    back = undelta_bits(hook.delta_bits(values))
    assert back.dtype == np.float64
    assert back.view(np.uint64).tolist() == values.view(np.uint64).tolist()
