"""A simulated mission's flight recording read back with the ``mcap`` library, cut short as a
power cut leaves it, and replayed through the SLAM (``snake-onboard replay``)."""

from __future__ import annotations

import base64
import csv
import itertools
import json
import math
import random
from collections import defaultdict
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from mcap.reader import make_reader

from onboard.cli import main as onboard_main
from onboard.mapstore import load_map
from onboard.recorder import read_messages
from onboard.recorder.reader import Recording
from onboard.recorder.replay import recorded_config, replay_recording
from protocol import fpga, rplidar
from protocol import imu as wit
from protocol.foxglove import CHANNELS, schema
from simbackend.mission import MissionOptions, MissionResult, run_mission
from simbackend.scenes import load_scene

SCENE = """
name = "tiny"
time_limit_s = 60.0
[arena]
size_m = [5.0, 3.0]
friction = 1.0
walls = true
[start]
x = 2.0
y = 1.5
yaw_deg = 0.0
[[goals]]
x = 2.7
y = 1.5
[[obstacles]]
shape = "box"
center = [4.2, 1.5]
size = [0.2, 1.0, 0.4]
yaw_deg = 0.0
"""

# rates of our own, not the defaults, so the counts show the configuration is obeyed
RATES = {
    "recorder.pose_rate_hz": 20.0,
    "recorder.joints_rate_hz": 10.0,
    "recorder.steering_rate_hz": 5.0,
    "recorder.status_rate_hz": 4.0,
    "recorder.raw_devices": True,
}
EXPECTED_SCHEMAS = {
    "/scan": "foxglove.LaserScan",
    "/map": "foxglove.Grid",
    "/tf": "foxglove.FrameTransform",
    "/pose": "foxglove.PoseInFrame",
    "/path": "foxglove.PosesInFrame",
    "/events": "foxglove.Log",
    "/imu": "snake.Imu",
    "/joints": "snake.Joints",
    "/steering": "snake.Steering",
    "/status": "snake.Status",
    "/slam": "snake.SlamStep",
    "/truth/pose": "foxglove.PoseInFrame",
    "/raw/lidar": "snake.RawBytes",
    "/raw/imu": "snake.RawBytes",
    "/raw/fpga": "snake.RawBytes",
}


@pytest.fixture(scope="module")
def mission(tmp_path_factory: pytest.TempPathFactory) -> tuple[MissionResult, Path]:
    tmp = tmp_path_factory.mktemp("recording")
    scene = tmp / "tiny.toml"
    scene.write_text(SCENE, encoding="utf-8")
    path = tmp / "run.mcap"
    result = run_mission(
        load_scene(scene), MissionOptions(seed=3, record=path, config_overrides=RATES)
    )
    assert result.report["success"]
    return result, path


@pytest.fixture(scope="module")
def recording(mission: tuple[MissionResult, Path]) -> Recording:
    return read_messages(mission[1])


def test_every_channel_is_there_with_its_foxglove_schema(recording: Recording) -> None:
    assert recording.complete
    assert recording.schemas() == EXPECTED_SCHEMAS
    for topic, name in EXPECTED_SCHEMAS.items():
        assert CHANNELS[topic].schema_name == name


def test_the_mcap_library_reads_the_file_and_every_message_fits_its_schema(
    mission: tuple[MissionResult, Path],
) -> None:
    validators: dict[str, jsonschema.Draft7Validator] = {}
    counts: dict[str, int] = defaultdict(int)
    with mission[1].open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        for sch, channel, message in reader.iter_messages(log_time_order=False):
            assert sch is not None
            assert sch.encoding == "jsonschema" and channel.message_encoding == "json"
            if counts[channel.topic] < 40:  # a sample of each channel: the schemas are slow
                v = validators.setdefault(
                    sch.name, jsonschema.Draft7Validator(json.loads(sch.data))
                )
                v.validate(json.loads(message.data))
            counts[channel.topic] += 1
    assert sum(counts.values()) == summary.statistics.message_count
    assert set(counts) == set(EXPECTED_SCHEMAS)
    # the schemas we ship are Foxglove's: the same titles
    for name in {n for n in EXPECTED_SCHEMAS.values() if n.startswith("foxglove.")}:
        assert schema(name)["title"] == name


def _span_s(times_ns: list[int]) -> float:
    return (times_ns[-1] - times_ns[0]) / 1e9


def test_message_counts_follow_the_configured_rates(
    recording: Recording, mission: tuple[MissionResult, Path]
) -> None:
    by_topic: dict[str, list[int]] = defaultdict(list)
    for m in recording.messages:
        by_topic[m.topic].append(m.log_time_ns)
    rates = {
        "/pose": 20.0,
        "/joints": 10.0,
        "/steering": 5.0,
        "/status": 4.0,
        "/truth/pose": 20.0,
    }
    for topic, rate in rates.items():
        times = by_topic[topic]
        expected = _span_s(times) * rate + 1
        assert abs(len(times) - expected) <= 1.0, (topic, len(times), expected)
    assert len(by_topic["/tf"]) == 2 * len(by_topic["/pose"])  # map -> head, head -> lidar
    # every scan and every SLAM step (10 Hz LiDAR), every IMU sample, none dropped
    assert len(by_topic["/scan"]) == len(by_topic["/slam"])
    assert abs(len(by_topic["/scan"]) - _span_s(by_topic["/scan"]) * 10.0) <= 2
    seqs = [m.data["seq"] for m in recording.topic("/imu")]
    assert seqs == list(range(len(seqs)))
    assert recording.topic("/status")[-1].data["recorder_dropped"] == 0
    # the map at most once a second, each a new one
    maps = by_topic["/map"]
    assert maps and all(b - a >= 1e9 for a, b in itertools.pairwise(maps))
    versions = [m.data["map_version"] for m in recording.topic("/map")]
    assert versions == sorted(set(versions))
    kinds = [m.data["message"] for m in recording.topic("/events")]
    assert any("[goal_reached]" in k for k in kinds)


def test_timestamps_are_the_robots_clock_and_monotonic_per_channel(
    recording: Recording, mission: tuple[MissionResult, Path]
) -> None:
    sim_s = mission[0].report["sim_time_s"]
    last: dict[str, int] = {}
    for m in recording.messages:
        assert 0 <= m.log_time_ns <= (sim_s + 5.0) * 1e9
        assert m.log_time_ns >= last.get(m.topic, 0), m.topic
        last[m.topic] = m.log_time_ns
    for m in recording.topic("/scan"):  # a scan is logged at its own stamp
        ts = m.data["timestamp"]
        assert abs(ts["sec"] * 1e9 + ts["nsec"] - m.log_time_ns) <= 1
        assert abs(m.data["stamp_s"] * 1e9 - m.log_time_ns) <= 1
    for m in recording.topic("/imu"):
        assert abs(m.data["stamp_s"] * 1e9 - m.log_time_ns) <= 1


def test_a_file_cut_at_a_random_byte_reads_up_to_its_last_complete_chunk(
    mission: tuple[MissionResult, Path], tmp_path: Path, recording: Recording
) -> None:
    data = mission[1].read_bytes()
    with mission[1].open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 20  # one a second of the robot's clock
    for c in chunks:  # what a crash can lose: one chunk, about a second (chunk_s)
        assert (c.message_end_time - c.message_start_time) / 1e9 <= 1.3
    rng = random.Random(28)
    cut = tmp_path / "cut.mcap"
    for _ in range(8):
        at = rng.randrange(chunks[0].chunk_start_offset, len(data) - 1)
        cut.write_bytes(data[:at])
        got = read_messages(cut)
        assert not got.complete
        whole = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= at]
        # the same file cut right after its last complete chunk holds exactly those chunks
        end = whole[-1].chunk_start_offset + whole[-1].chunk_length if whole else 0
        cut.write_bytes(data[:end])
        at_chunk = read_messages(cut) if whole else Recording()
        assert len(got.messages) == len(at_chunk.messages) > 0 or not whole
        assert got.messages == recording.messages[: len(got.messages)]
        assert got.messages == at_chunk.messages


def test_replay_gives_the_runs_trajectory_and_map(
    mission: tuple[MissionResult, Path], recording: Recording, tmp_path: Path
) -> None:
    result, path = mission
    map_out, traj_out = tmp_path / "m.yaml", tmp_path / "t.csv"
    code = onboard_main(
        ["replay", str(path), "--map-out", str(map_out), "--trajectory-out", str(traj_out)]
    )
    assert code == 0
    assert map_out.exists()
    assert load_map(map_out).cells.size > 0  # the YAML names its image (mapstore: NAME.N.pgm)
    with traj_out.open() as f:
        rows = list(csv.DictReader(f))
    steps = recording.topic("/slam")
    assert len(rows) == len(steps) > 100
    for row, step in zip(rows, steps, strict=True):
        assert float(row["x_m"]) == pytest.approx(step.data["x"], abs=1e-6)
        assert float(row["y_m"]) == pytest.approx(step.data["y"], abs=1e-6)
    # exactly, and the run's final map (the planner's view) cell for cell
    replay = replay_recording(recording, recorded_config(recording))
    assert replay.agrees and replay.maps_compared >= 1
    final = result.recording.final_view
    assert final is not None
    config = recorded_config(recording)
    factor = round(final.resolution_m / config.slam.map_resolution_m)
    mine = replay.slam.occupancy_view(config.slam.map_resolution_m * factor if factor > 1 else None)
    assert mine.cells.shape == final.cells.shape
    assert np.array_equal(mine.cells, final.cells)
    assert math.isclose(mine.origin_x_m, final.origin_x_m)


def test_the_raw_device_bytes_decode_to_what_the_drivers_delivered(recording: Recording) -> None:
    def rx(topic: str) -> bytes:
        return b"".join(
            base64.b64decode(m.data["data"])
            for m in recording.topic(topic)
            if m.data["direction"] == "rx"
        )

    # the LiDAR's bytes through the RPLIDAR decoder: every revolution the driver turned
    # into a /scan (the decoder may hold the last, unfinished one)
    events = rplidar.ResponseDecoder().feed(rx("/raw/lidar"))
    revolutions = [e for e in events if isinstance(e, rplidar.Revolution)]
    scans = recording.topic("/scan")
    assert len(scans) <= len(revolutions) <= len(scans) + 2
    # the IMU's bytes through the WIT decoder: an angle frame for each /imu sample, once the
    # driver streams (before, it finds the factory-fresh unit's baud and configures it: the
    # register answers it read, and the unit's 10 Hz frames, come before the first sample)
    samples = recording.topic("/imu")
    first_ns = samples[0].log_time_ns
    streamed = b"".join(
        base64.b64decode(m.data["data"])
        for m in recording.topic("/raw/imu")
        if m.data["direction"] == "rx" and m.log_time_ns >= first_ns
    )
    frames = wit.FrameDecoder().feed(streamed)
    angles = [f for f in frames if isinstance(f, wit.Angles)]
    assert abs(len(angles) - len(samples)) <= 2
    answers = [
        f for f in wit.FrameDecoder().feed(rx("/raw/imu")) if isinstance(f, wit.RegisterValues)
    ]
    assert answers  # the driver's reads are answered, and recorded
    writes = b"".join(
        base64.b64decode(m.data["data"])
        for m in recording.topic("/raw/imu")
        if m.data["direction"] == "tx"
    )
    assert wit.encode_save() in writes  # its configuration commands are recorded too
    # the FPGA: the joint targets sent (tx) and the states answered (rx), frame for frame
    tx = [m for m in recording.topic("/raw/fpga") if m.data["direction"] == "tx"]
    replies = fpga.FrameDecoder().feed(rx("/raw/fpga"))
    assert len(tx) > 100 and len(replies) >= len(tx) - 5
    times = [m.log_time_ns for m in recording.topic("/raw/lidar")]
    assert times == sorted(times)


def test_a_follow_run_records_the_fitted_target_beside_the_truth(tmp_path: Path) -> None:
    path = tmp_path / "follow.mcap"
    run_mission(load_scene("target"), MissionOptions(seed=1, record=path, time_limit_s=12.0))
    rec = read_messages(path)
    assert rec.schemas()["/target"] == "snake.Target"
    assert rec.schemas()["/truth/target"] == "foxglove.PoseInFrame"
    fits = rec.topic("/target")
    assert len(fits) >= 0.5 * len(rec.topic("/scan"))
    truth_pose = rec.topic("/truth/pose")
    truth_target = rec.topic("/truth/target")
    for fit in fits[::10]:  # the fitted distance against the true one at that moment
        k = min(
            range(len(truth_pose)), key=lambda i: abs(truth_pose[i].log_time_ns - fit.log_time_ns)
        )
        lidar = truth_pose[k].data["pose"]["position"]
        target = truth_target[k].data["pose"]["position"]
        true_m = math.hypot(target["x"] - lidar["x"], target["y"] - lidar["y"])
        assert fit.data["distance"] == pytest.approx(true_m, abs=0.05)
        jsonschema.Draft7Validator(schema("snake.Target")).validate(fit.data)


def test_a_cut_recording_replays_up_to_its_last_chunk(
    mission: tuple[MissionResult, Path], recording: Recording, tmp_path: Path
) -> None:
    data = mission[1].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3 + 17])
    got = read_messages(cut)
    replay = replay_recording(got, recorded_config(got))
    steps = len(recording.topic("/slam"))
    assert 0.5 * steps < len(replay.updates) < steps
    assert replay.agrees and replay.imu_missing == 0 and replay.scans_missing == 0
