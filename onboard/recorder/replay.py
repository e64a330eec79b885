"""``snake-onboard replay FILE.mcap``: the SLAM over a flight recording, as on the robot.

Reads the recording (:mod:`onboard.recorder.reader`; a file cut short by a crash replays up
to its last complete chunk), builds :class:`onboard.slam.HectorSlam` from the configuration
the service recorded (the ``snake-onboard`` metadata: SLAM parameters, start pose), and feeds
it what the service fed it: before each scan (``/slam`` step), the IMU samples the service
handed over with it (``/imu`` by seq), then the scan (``/scan``, exact beams). So a run from
the robot becomes a regression test:

- every replayed pose is compared with the pose the robot's SLAM gave (``/slam``);
- every recorded map (``/map``, the planner's view, cropped to its known cells) is compared
  cell for cell with the replayed map at the same map version, resolution and crop.

Writes the map (ROS map_server YAML + PGM), the trajectory CSV and the plot as
``slam-replay`` does (:mod:`onboard.tools.slam_replay`'s writers). Exit status 0 when the replay
agrees with the recording, 3 when it does not, 1 on an unreadable file, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from onboard.config import OnboardConfig
from onboard.datatypes import ImuSample, LaserScan, OccupancyView, Pose2D
from onboard.mapstore import atomic_write_bytes, save_map
from onboard.recorder import METADATA_NAME
from onboard.recorder.hook import crop_known
from onboard.recorder.reader import (
    RecordedMessage,
    Recording,
    RecordingError,
    imu_from_message,
    read_messages,
    scan_from_message,
)
from onboard.slam import HectorSlam, SlamUpdate
from onboard.tools.slam_replay import plot_map, trajectory_csv
from protocol.mapfile import MapFileError


@dataclass(slots=True)
class ReplayResult:
    """What the replay gave and how it compares with the recording.

    ``pose_error_m`` / ``yaw_error_rad``: the largest difference between a replayed pose and
    the robot's; ``maps_compared`` recorded maps checked, ``map_cells_differing`` cells that
    differ over all of them; ``imu_missing`` IMU samples a step wanted but the file lacked
    (the recorder dropped them, or the file starts after them).
    """

    slam: HectorSlam
    updates: list[SlamUpdate] = field(default_factory=list)
    recorded_poses: list[Pose2D] = field(default_factory=list)
    pose_error_m: float = 0.0
    yaw_error_rad: float = 0.0
    maps_compared: int = 0
    map_cells_differing: int = 0
    map_cells_compared: int = 0
    imu_missing: int = 0
    scans_missing: int = 0

    @property
    def agrees(self) -> bool:
        return (
            self.pose_error_m == 0.0
            and self.yaw_error_rad == 0.0
            and (self.map_cells_differing == 0)
        )


def recorded_config(recording: Recording) -> OnboardConfig:
    """The service's configuration from the file's metadata (defaults if it has none)."""
    meta = recording.metadata.get(METADATA_NAME)
    if meta is None or "config" not in meta:
        return OnboardConfig()
    try:
        return OnboardConfig.model_validate_json(meta["config"])
    except ValueError as exc:
        raise RecordingError(f"the recorded configuration does not validate: {exc}") from None


def _grid_view(msg: RecordedMessage) -> OccupancyView:
    import base64

    d = msg.data
    cols = int(d["column_count"])
    cells = np.frombuffer(base64.b64decode(d["data"]), dtype=np.int8)
    return OccupancyView(
        cells=cells.reshape(-1, cols) if cols else cells.reshape(0, 0),
        resolution_m=float(d["cell_size"]["x"]),
        origin_x_m=float(d["pose"]["position"]["x"]),
        origin_y_m=float(d["pose"]["position"]["y"]),
        version=int(d.get("map_version", -1)),
    )


def replay_recording(recording: Recording, config: OnboardConfig) -> ReplayResult:
    """Run the SLAM over ``recording`` as the service ran it (see the module docstring)."""
    if config.slam_map_file is not None:
        raise RecordingError("the run localised in a saved map: replay needs a mapping run")
    nav = config.navigator
    start = Pose2D(nav.start_x_m, nav.start_y_m, math.radians(nav.start_yaw_deg))
    result = ReplayResult(HectorSlam(config.slam, initial_pose=start))
    slam = result.slam
    imu: dict[int, ImuSample] = {}
    scans: dict[float, LaserScan] = {}
    maps: dict[int, list[OccupancyView]] = {}
    steps: list[RecordedMessage] = []
    for m in recording.messages:
        if m.topic == "/imu":
            imu[int(m.data["seq"])] = imu_from_message(m.data)
        elif m.topic == "/scan" and "stamp_s" in m.data:
            scans[float(m.data["stamp_s"])] = scan_from_message(m.data)
        elif m.topic == "/slam":
            steps.append(m)
        elif m.topic == "/map" and "map_version" in m.data:
            view = _grid_view(m)
            maps.setdefault(view.version, []).append(view)
    fine = config.slam.map_resolution_m
    for step in steps:
        d = step.data
        scan = scans.get(float(d["scan_stamp_s"]))
        if scan is None:
            result.scans_missing += 1
            continue
        for seq in range(int(d["imu_from"]), int(d["imu_to"])):
            sample = imu.get(seq)
            if sample is None:
                result.imu_missing += 1
            else:
                slam.add_imu(sample)
        update = slam.process_scan(scan)
        result.updates.append(update)
        recorded = Pose2D(float(d["x"]), float(d["y"]), float(d["yaw"]))
        result.recorded_poses.append(recorded)
        result.pose_error_m = max(
            result.pose_error_m,
            math.hypot(update.pose.x_m - recorded.x_m, update.pose.y_m - recorded.y_m),
        )
        dyaw = math.remainder(update.pose.yaw_rad - recorded.yaw_rad, math.tau)
        result.yaw_error_rad = max(result.yaw_error_rad, abs(dyaw))
        for view in maps.pop(update.map_version, []):
            _compare(result, slam, view, fine)
    return result


def _compare(result: ReplayResult, slam: HectorSlam, view: OccupancyView, fine: float) -> None:
    factor = max(1, round(view.resolution_m / fine))
    mine = crop_known(slam.occupancy_view(fine * factor if factor > 1 else None))
    result.maps_compared += 1
    if mine.cells.shape != view.cells.shape or (
        (mine.origin_x_m, mine.origin_y_m) != (view.origin_x_m, view.origin_y_m)
    ):
        result.map_cells_differing += int(max(mine.cells.size, view.cells.size))
        result.map_cells_compared += int(max(mine.cells.size, view.cells.size))
        return
    result.map_cells_differing += int(np.count_nonzero(mine.cells != view.cells))
    result.map_cells_compared += int(view.cells.size)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="snake-onboard replay",
        description="Run the SLAM over a flight recording (MCAP) and compare it with the run.",
    )
    parser.add_argument("recording", type=Path, help="the .mcap file")
    parser.add_argument("--map-out", type=Path, help="map YAML to write (+ .pgm)")
    parser.add_argument("--trajectory-out", type=Path, help="trajectory CSV to write")
    parser.add_argument("--plot", type=Path, help="PNG of the map with the trajectory")
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        recording = read_messages(args.recording)
        config = recorded_config(recording)
        result = replay_recording(recording, config)
    except (RecordingError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    if not result.updates:
        print(f"error: {args.recording}: no scans with their SLAM steps to replay", file=sys.stderr)
        return 1
    view = result.slam.occupancy_view()
    try:
        if args.map_out is not None:
            save_map(view, args.map_out)
        if args.trajectory_out is not None:
            atomic_write_bytes(args.trajectory_out, trajectory_csv(result.updates).encode("ascii"))
        if args.plot is not None:
            plot_map(view, result.updates, args.plot, f"{args.recording.name} (replay)")
    except ImportError:
        print("error: --plot needs matplotlib (pip install matplotlib)", file=sys.stderr)
        return 1
    except (OSError, MapFileError) as exc:
        print(f"error: cannot write the outputs: {exc}", file=sys.stderr)
        return 1
    final = result.updates[-1].pose
    print(
        f"scans replayed: {len(result.updates)} (missing: {result.scans_missing} scans, "
        f"{result.imu_missing} IMU samples){'' if recording.complete else '; file cut short'}"
    )
    print(
        f"final pose: x {final.x_m:.3f} m, y {final.y_m:.3f} m, "
        f"yaw {math.degrees(final.yaw_rad):.1f} deg"
    )
    print(
        f"against the run: poses within {result.pose_error_m:.3g} m and "
        f"{math.degrees(result.yaw_error_rad):.3g} deg; {result.maps_compared} maps, "
        f"{result.map_cells_differing} of {result.map_cells_compared} cells differ"
    )
    print("the replay agrees with the run" if result.agrees else "the replay DIFFERS from the run")
    return 0 if result.agrees else 3


if __name__ == "__main__":
    raise SystemExit(main())
