"""The service's side of the recorder: what each loop hands over, and at which rate.

:class:`ServiceRecorder` is called from the service's loops (one line each): the control
tick, every IMU sample, every SLAM step, each new map view, every event, the status. On the
event loop it only gates by rate and snapshots a few floats into a tuple; the JSON is built
on the writer thread from those values (:mod:`protocol.foxglove` for the messages).

Channels (docs/recording.md): ``/pose`` ``/tf`` at ``pose_rate_hz``, ``/joints``,
``/steering``, ``/status`` at theirs; ``/imu`` every sample, ``/scan`` and ``/slam`` every scan
(the replay needs each), ``/target`` each scan a target was fitted in, ``/map`` on change at
most ``map_rate_hz``, ``/path`` on change, ``/events`` each event; with ``raw_devices``
``/raw/lidar``, ``/raw/imu``, ``/raw/fpga``: the drivers' bytes both ways as they pass.
Rate gates are due at t0 + k·period on the robot's clock, so a recording of N seconds holds
about N·rate messages.
"""

from __future__ import annotations

import asyncio
import base64
import math
from pathlib import Path as FsPath
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from onboard.datatypes import ImuSample, LaserScan, OccupancyView, Path
from onboard.drivers.interfaces import RawTap
from onboard.recorder.params import RecorderParams
from onboard.recorder.writer import Recorder
from protocol import foxglove as fg

if TYPE_CHECKING:
    from onboard.control.target import TargetDetection
    from onboard.drivers.interfaces import ImuDevice, JointBus, LidarDevice
    from onboard.navigator import Navigator
    from onboard.navigator.navigator import TickOutput
    from onboard.slam import SlamUpdate
    from onboard.uplink import UplinkServer
    from onboard.uplink.port import LoopTiming, RobotAdapter


class RecordedService(Protocol):
    """What :class:`ServiceRecorder` reads of the service (the service implements it)."""

    @property
    def navigator(self) -> Navigator: ...

    @property
    def lidar(self) -> LidarDevice: ...

    @property
    def imu(self) -> ImuDevice: ...

    @property
    def fpga(self) -> JointBus: ...

    @property
    def stats(self) -> LoopTiming: ...

    @property
    def uplink(self) -> UplinkServer: ...

    @property
    def robot(self) -> RobotAdapter: ...


class RateGate:
    """True at most once per period: due at t0 + k·period (t0 = the first call)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_s = 1.0 / rate_hz
        self._due = -math.inf
        self._t0: float | None = None
        self._k = 0

    def __call__(self, t_s: float) -> bool:
        if self._t0 is None:
            self._t0 = t_s
        if t_s < self._due:
            return False
        # the next slot after t_s (skipping missed ones, never bursting)
        self._k = max(self._k + 1, math.floor((t_s - self._t0) / self.period_s) + 1)
        self._due = self._t0 + self._k * self.period_s - 1e-9
        return True


def recording_directory(params: RecorderParams, state_directory: FsPath) -> FsPath:
    return params.directory if params.directory is not None else state_directory / "recordings"


class ServiceRecorder:
    """Hands the service's state to a :class:`Recorder` (which must be started)."""

    def __init__(
        self, params: RecorderParams, recorder: Recorder, service: RecordedService
    ) -> None:
        self.params = params
        self.recorder = recorder
        self._svc = service
        self._pose = RateGate(params.pose_rate_hz)
        self._joints = RateGate(params.joints_rate_hz)
        self._steering = RateGate(params.steering_rate_hz)
        self._status = RateGate(params.status_rate_hz)
        self._map_period_s = 1.0 / params.map_rate_hz
        self._map_last_s = -math.inf
        self._map_pending: OccupancyView | None = None
        self._map_written: OccupancyView | None = None
        self._last_path: Path | None = None
        self._imu_seq = 0
        self._last_imu: ImuSample | None = None

    @property
    def imu_seq(self) -> int:
        """IMU samples seen so far (the next sample's seq)."""
        return self._imu_seq

    def tap_devices(self) -> None:
        """Record the devices' bytes (``raw_devices``): each driver's ``raw_tap``, stamped
        with the event loop's time when they pass (call from the running loop)."""
        loop = asyncio.get_running_loop()
        svc = self._svc
        for topic, driver in (
            ("/raw/lidar", svc.lidar),
            ("/raw/imu", svc.imu),
            ("/raw/fpga", svc.fpga),
        ):
            driver.raw_tap = self._tap(loop, topic)

    def _tap(self, loop: asyncio.AbstractEventLoop, topic: str) -> RawTap:
        offer = self.recorder.offer

        def tap(direction: str, data: bytes) -> None:
            t = loop.time()
            offer(topic, t, _raw, (t, direction, data))

        return tap

    def on_tick(self, t_s: float, out: TickOutput) -> None:
        svc = self._svc
        rec = self.recorder
        nav = svc.navigator
        if self._pose(t_s):
            pose = nav.pose
            imu = self._last_imu
            roll, pitch = (imu.roll_rad, imu.pitch_rad) if imu is not None else (0.0, 0.0)
            rec.offer("/pose", t_s, _pose, (t_s, pose.x_m, pose.y_m, pose.yaw_rad))
            rec.offer("/tf", t_s, _tf_head, (t_s, pose.x_m, pose.y_m, roll, pitch, pose.yaw_rad))
            rec.offer("/tf", t_s, _tf_lidar, t_s)
        if self._joints(t_s):
            reading = svc.fpga.latest
            value = (
                t_s,
                tuple(float(a) for a in out.joint_targets_rad),
                reading.angles_rad if reading is not None else (),
                reading.status if reading is not None else -1,
                reading.faults if reading is not None else -1,
                reading.battery_v if reading is not None else math.nan,
                svc.fpga.connected,
            )
            rec.offer("/joints", t_s, _joints, value)
        if self._steering(t_s):
            los = out.los
            steer: tuple[Any, ...] = (t_s, nav.mode.value, out.steering_rad)
            if los is not None:
                steer += (
                    los.psi_los_rad,
                    los.heading_error_rad,
                    los.cross_track_m,
                    los.lookahead_m,
                )
            rec.offer("/steering", t_s, _steering, steer)
        path = nav.path
        if path is not self._last_path:
            self._last_path = path
            rec.offer("/path", t_s, _path, (t_s, path))
        if self._map_pending is not None and t_s - self._map_last_s >= self._map_period_s:
            self._write_map(t_s, self._map_pending)

    def on_imu(self, sample: ImuSample) -> None:
        seq = self._imu_seq
        self._imu_seq += 1
        self._last_imu = sample
        self.recorder.offer("/imu", sample.stamp_s, _imu, (seq, sample))

    def on_slam(
        self,
        t_s: float,
        scan: LaserScan,
        update: SlamUpdate,
        imu_span: tuple[int, int],
        target: TargetDetection | None,
    ) -> None:
        rec = self.recorder
        rec.offer("/scan", scan.stamp_s, _scan, (scan, self.params.scan_exact))
        rec.offer("/slam", t_s, _slam, (t_s, scan.stamp_s, imu_span, update))
        if target is not None and target.stamp_s == scan.stamp_s:
            rec.offer("/target", scan.stamp_s, _target, target)

    def on_map(self, t_s: float, view: OccupancyView) -> None:
        if view is self._map_written:
            return
        if t_s - self._map_last_s >= self._map_period_s:
            self._write_map(t_s, view)
        else:
            self._map_pending = view

    def _write_map(self, t_s: float, view: OccupancyView) -> None:
        self._map_pending = None
        self._map_written = view
        self._map_last_s = t_s
        self.recorder.offer("/map", t_s, _grid, (t_s, view))

    def on_event(self, t_s: float, kind: str, message: str) -> None:
        self.recorder.offer("/events", t_s, _log, (t_s, kind, message))

    def on_status(self, t_s: float) -> None:
        if not self._status(t_s):
            return
        svc = self._svc
        nav = svc.navigator
        reading = svc.fpga.latest
        los = nav.last_los
        status = {
            "mode": nav.mode.value,
            "estopped": nav.mode.value == "estop",
            "battery_v": _finite(reading.battery_v) if reading is not None else None,
            "faults": [str(f.name).lower() for f in type(nav.faults) if f and f in nav.faults],
            "loop_lateness_p99_ms": svc.stats.p99_lateness_ms(),
            "loop_lag_ms": svc.stats.p99_lag_ms(),
            "operator_present": svc.uplink.counters().operator_present,
            "speed_mps": svc.robot.speed_mps(),
            "cross_track_m": _finite(los.cross_track_m) if los is not None else None,
            "goal": list(nav.goal) if nav.goal is not None else None,
            "recorder_dropped": self.recorder.dropped,
        }
        self.recorder.offer("/status", t_s, _status, (t_s, status))


# ------------------------------------------------------------- builders (writer thread)


def _finite(v: float) -> float | None:
    return float(v) if math.isfinite(v) else None


def _pose(v: tuple[float, float, float, float]) -> dict[str, Any]:
    return fg.pose_in_frame(v[0], v[1], v[2], v[3])


def _tf_head(v: tuple[float, ...]) -> dict[str, Any]:
    t, x, y, roll, pitch, yaw = v
    return fg.frame_transform(
        t, fg.MAP_FRAME, fg.HEAD_FRAME, x, y, 0.0, fg.quaternion(roll, pitch, yaw)
    )


def _tf_lidar(t_s: float) -> dict[str, Any]:
    # The SLAM estimates the LiDAR's planar pose and the service uses it as the head's: the
    # LiDAR sits on the head's axis, level with it.
    return fg.frame_transform(t_s, fg.HEAD_FRAME, fg.LIDAR_FRAME, 0.0, 0.0, 0.0, fg.quaternion())


def _joints(v: tuple[Any, ...]) -> dict[str, Any]:
    t, commanded, measured, status, faults, battery, connected = v
    return {
        "timestamp": fg.timestamp(t),
        "commanded": list(commanded),
        "measured": [float(a) for a in measured],
        "fpga_status": int(status),
        "fpga_faults": int(faults),
        "battery_v": _finite(battery),
        "connected": bool(connected),
    }


def _steering(v: tuple[Any, ...]) -> dict[str, Any]:
    msg: dict[str, Any] = {"timestamp": fg.timestamp(v[0]), "mode": v[1], "u": float(v[2])}
    names = ("psi_los", "heading_error", "cross_track", "lookahead")
    for name, value in zip(names, v[3:], strict=False):
        msg[name] = _finite(value)
    return msg


def _path(v: tuple[float, Path | None]) -> dict[str, Any]:
    t, path = v
    points = [] if path is None else [(float(x), float(y)) for x, y in path.curve]
    return fg.poses_in_frame(t, points)


def _imu(v: tuple[int, ImuSample]) -> dict[str, Any]:
    seq, s = v
    return {
        "timestamp": fg.timestamp(s.stamp_s),
        "seq": seq,
        "stamp_s": s.stamp_s,
        "roll": s.roll_rad,
        "pitch": s.pitch_rad,
        "yaw": s.yaw_rad,
        "rate": list(s.rate_radps),
        "accel": list(s.accel_mps2),
    }


def _scan(v: tuple[LaserScan, bool]) -> dict[str, Any]:
    """foxglove.LaserScan of every beam; beams without a return are 0 (below any
    ``range_min``: the replay reads them as NaN), the intensities are the device's quality
    values. JSON numbers round-trip a float64 exactly, so the ranges are the scan's own.
    Foxglove draws the beams at equal steps from the first beam's angle over the
    revolution's (unwrapped) span; with ``exact`` the beams' own angles and times follow
    (:func:`delta_bits`), so the replay sees the very scan the SLAM saw."""
    scan, exact = v
    r = np.where(np.isfinite(scan.ranges_m), scan.ranges_m, 0.0)
    a = scan.angles_rad
    start = end = 0.0
    if a.size:
        start = float(a[0])
        end = start + float(np.unwrap(a)[-1] - a[0])
    intensities = [] if scan.quality is None else scan.quality.tolist()
    extra: dict[str, Any] = {"range_min": scan.range_min_m, "range_max": scan.range_max_m}
    if exact:
        extra["stamp_s"] = scan.stamp_s
        extra["angles_delta_bits"] = delta_bits(a)
        if scan.point_times_s is not None:
            extra["point_times_delta_bits"] = delta_bits(scan.point_times_s)
    return fg.laser_scan(scan.stamp_s, r.tolist(), start, end, intensities, extra=extra)


def delta_bits(values: np.ndarray[Any, Any]) -> str:
    """float64 values exactly, and small: base64 of the differences between consecutive values'
    IEEE-754 bit patterns as little-endian uint64 (modulo 2**64; the first against 0). A
    revolution's angles and times step evenly, so the differences repeat and zstd packs them
    7-25 times smaller than the values themselves (1.1 kB and 0.5 kB a scan, not 7.5 and 12).
    :func:`onboard.recorder.reader.undelta_bits` reverses it bit for bit."""
    bits = np.ascontiguousarray(values, dtype="<f8").view("<u8")
    steps = np.diff(bits, prepend=np.zeros(1, dtype="<u8"))
    return base64.b64encode(steps.astype("<u8").tobytes()).decode("ascii")


def _slam(v: tuple[float, float, tuple[int, int], SlamUpdate]) -> dict[str, Any]:
    t, stamp, (lo, hi), u = v
    return {
        "timestamp": fg.timestamp(t),
        "scan_stamp_s": stamp,
        "imu_from": lo,
        "imu_to": hi,
        "x": u.pose.x_m,
        "y": u.pose.y_m,
        "yaw": u.pose.yaw_rad,
        "match_ok": bool(u.match_ok),
        "map_updated": bool(u.map_updated),
        "map_version": int(u.map_version),
    }


def _target(d: TargetDetection) -> dict[str, Any]:
    return {
        "timestamp": fg.timestamp(d.stamp_s),
        "frame_id": fg.LIDAR_FRAME,
        "x": d.x_m,
        "y": d.y_m,
        "radius": d.radius_m,
        "residual": d.residual_m,
        "distance": d.distance_m,
        "points": d.point_count,
    }


def crop_known(view: OccupancyView) -> OccupancyView:
    """The smallest part of ``view`` holding every known cell (one unknown cell if none):
    what ``/map`` carries. The SLAM's grid is sized for the largest map (50 m x 50 m, 1 M
    cells at 5 cm); a run knows a small part of it, and a 2 MB base64 string a second would
    cost the writer thread milliseconds of the interpreter lock and the disk megabytes."""
    known = view.cells != -1
    rows = np.flatnonzero(known.any(axis=1))
    cols = np.flatnonzero(known.any(axis=0))
    if rows.size == 0:
        r0 = c0 = 0
        r1 = c1 = 1
    else:
        r0, r1, c0, c1 = int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1
    res = view.resolution_m
    return OccupancyView(
        cells=view.cells[r0:r1, c0:c1],
        resolution_m=res,
        origin_x_m=view.origin_x_m + c0 * res,
        origin_y_m=view.origin_y_m + r0 * res,
        version=view.version,
    )


def _grid(v: tuple[float, OccupancyView]) -> dict[str, Any]:
    t, view = v
    view = crop_known(view)
    cols = view.shape[1]
    cells = np.ascontiguousarray(view.cells, dtype=np.int8).tobytes()
    msg = fg.grid(t, view.origin_x_m, view.origin_y_m, view.resolution_m, cols, cells)
    msg["map_version"] = view.version  # ours: which SLAM step's map this is (the replay's check)
    return msg


def _raw(v: tuple[float, str, bytes]) -> dict[str, Any]:
    t, direction, data = v
    return {
        "timestamp": fg.timestamp(t),
        "direction": direction,
        "data": base64.b64encode(data).decode("ascii"),
    }


def _log(v: tuple[float, str, str]) -> dict[str, Any]:
    return fg.log(v[0], v[1], v[2])


def _status(v: tuple[float, dict[str, Any]]) -> dict[str, Any]:
    t, status = v
    return {"timestamp": fg.timestamp(t), **status}
