"""The onboard service: the asyncio runtime that wires the devices, the core and the uplink.

One ``asyncio.TaskGroup`` owns every long-running loop (STYLE §3):

- the three device drivers (LiDAR, IMU, FPGA), each reporting health and retrying on its own;
- the control loop at ``control_rate_hz`` (50 Hz), scheduled as t0 + k·period so it never
  drifts (DESIGN §4), sending joint targets to the FPGA each tick;
- the IMU consumer: every sample goes to the navigator (head stabilisation, yaw prediction)
  and is buffered for the SLAM;
- the SLAM worker: each scan is matched in a worker thread (``run_in_executor``) with the IMU
  samples that arrived since the last one, so the control loop never waits for it;
- the planner worker: planning jobs the navigator asks for, in a worker thread;
- telemetry to the uplink's subscribers; a health supervisor (staleness, battery, link
  loss); the systemd notifier (READY, WATCHDOG while the loop keeps its deadline, STOPPING);
  an event-loop lag monitor;
- the flight recorder (``onboard.recorder``, docs/recording.md): not a task but a thread of
  its own, handed each loop's results in one guarded line; it never makes a loop wait.

Time comes only from the event loop (``loop.time()``, ``asyncio.sleep``), so the same service
runs in simulated time against the simulation backend. Safety rules, each with its reason:

- a stale LiDAR (``lidar_stale_s``) or IMU (``imu_stale_s``) stops the gait and holds the
  posture (FAULT): without them the robot is blind or its head is no longer levelled;
- battery below ``battery_warn_v`` is reported; below ``battery_cutoff_v`` the robot stops
  (FAULT): a LiPo run flat is damaged and the joints lose torque mid-stride;
- e-stop sends the FPGA's e-stop when the command arrives (``estop_now``), not at the next tick;
- losing the operator's link for ``link_loss_timeout_s`` stops the robot (or lets it finish,
  by configuration): nobody would be watching it;
- SIGTERM stops the gait, saves the map atomically and closes the devices;
- a failing device never crashes the service: the drivers retry, the navigator holds.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import selectors
import signal
import sys
from collections import deque
from collections.abc import Awaitable, Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path as FsPath

import numpy as np

from onboard.aio import PreciseEpollSelector, wait_for
from onboard.config import OnboardConfig
from onboard.datatypes import CELL_UNKNOWN, ImuSample, LaserScan, OccupancyView, Path, Pose2D
from onboard.drivers import (
    DeviceState,
    FpgaDriver,
    ImuDevice,
    JointBus,
    LidarDevice,
    RplidarDriver,
    WitImuDriver,
)
from onboard.drivers.quality import Corruption, ScanQuality
from onboard.mapstore import load_map
from onboard.navigator import HOLD_MODES, Fault, Mode, Navigator
from onboard.navigator.explore import Explorer
from onboard.navigator.navigator import ExploreRequest
from onboard.planning import Planner, ReplanReason
from onboard.planning.frontiers import FrontierChoice, find_frontiers
from onboard.recorder import ServiceRecorder, open_service_recorder
from onboard.scheduling import Scheduling, enter_realtime, freeze_heap, normal_scheduling
from onboard.sdnotify import Notifier, watchdog_interval_s
from onboard.slam import HectorSlam, SlamUpdate
from onboard.supervisor import HealthObservation, health_verdict
from onboard.uplink import UplinkServer
from onboard.uplink.maptiles import MapChange
from onboard.uplink.params import UplinkParams
from onboard.uplink.port import RobotAdapter

log = logging.getLogger("onboard.service")


@dataclass(slots=True)
class LoopStats:
    """Control-loop and event-loop timing, seconds, over a sliding window."""

    lateness_s: deque[float]
    lag_s: deque[float]
    overruns: int = 0
    ticks: int = 0

    @staticmethod
    def new(window: int = 500) -> LoopStats:
        return LoopStats(deque(maxlen=window), deque(maxlen=window))

    def p99_lateness_ms(self) -> float:
        return _percentile_ms(self.lateness_s, 99.0)

    def p50_lateness_ms(self) -> float:
        return _percentile_ms(self.lateness_s, 50.0)

    def p99_lag_ms(self) -> float:
        return _percentile_ms(self.lag_s, 99.0)


def _percentile_ms(values: deque[float], q: float) -> float:
    """The q-th percentile of ``values`` (s) in ms, numpy's default (linear) definition; 0 for
    none. Plain ``sorted``: a fifth of ``np.percentile``'s cost on a 500-value window, and the
    status message asks twice, 10 times a second, on the event loop."""
    if not values:
        return 0.0
    ordered = sorted(values)
    pos = (len(ordered) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return (ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)) * 1e3


_SELECTORS: dict[str, Callable[[], selectors.BaseSelector]] = {
    "select": selectors.SelectSelector,
    "poll": selectors.PollSelector,
    "epoll": PreciseEpollSelector,
}


def new_event_loop(selector: str = "epoll") -> asyncio.AbstractEventLoop:
    """The event loop the service runs on (``service.event_loop_selector``).

    ``epoll`` (the default, asyncio's own choice on Linux) is ``onboard.aio``'s
    ``PreciseEpollSelector``: any number of descriptors, timeouts to the microsecond. Plain
    poll takes whole milliseconds and rounds up, so every 50 Hz tick wakes 0-1 ms late
    (0.76 ms median, 1.27 ms p99 for a bare loop here); select() takes microseconds but only
    descriptors below 1024, and a peer opening ~1,000 connections then kills the loop.
    """
    try:
        factory = _SELECTORS[selector]
    except KeyError:
        raise ValueError(f"unknown event loop selector {selector!r}") from None
    return asyncio.SelectorEventLoop(factory())


def _uplink_params(config: OnboardConfig) -> UplinkParams:
    """The uplink's parameters; ``welcome.robot_name`` is the robot's ``robot_name`` unless
    ``uplink.robot_name`` is set."""
    params = config.uplink
    if "robot_name" in params.model_fields_set or not config.robot_name:
        return params
    return params.model_copy(update={"robot_name": config.robot_name[:64]})


class OnboardService:
    """The program on the robot. ``await service.run()`` until ``request_shutdown()``.

    ``usb_backend`` is the pyusb backend for the FPGA (None: libusb from the libusb-package
    wheel); the simulation passes its emulated FPGA here, nothing else differs.
    """

    def __init__(
        self,
        config: OnboardConfig,
        *,
        usb_backend: object | None = None,
        notifier: Notifier | None = None,
        on_started: Callable[[int], None] | None = None,
    ) -> None:
        self.config = config
        self.notifier = notifier if notifier is not None else Notifier()
        self._on_started = on_started
        start = Pose2D(
            config.navigator.start_x_m,
            config.navigator.start_y_m,
            math.radians(config.navigator.start_yaw_deg),
        )
        if config.slam_map_file is not None:
            # localisation only: match against a saved map, never update it
            self.slam = HectorSlam.from_map(load_map(config.slam_map_file), config.slam, start)
        else:
            self.slam = HectorSlam(config.slam, initial_pose=start)
        self.planner = Planner(config.planner)
        self.navigator = Navigator(
            params=config.navigator.mission,
            gait=config.gait,
            los=config.los,
            steering=config.steering,
            head=config.head,
            target=config.target,
            planner=config.planner,
            start_pose=start,
            explore=config.frontiers,
            explorer=config.explore,
        )
        self.lidar: LidarDevice = RplidarDriver(config.devices.lidar)
        self.imu: ImuDevice = WitImuDriver(config.devices.imu)
        self.fpga: JointBus = FpgaDriver(config.devices.fpga, backend=usb_backend)
        self.robot = RobotAdapter(self)
        self.uplink = UplinkServer(
            _uplink_params(config),
            self.robot,
            link_loss_timeout_s=(
                config.service.link_loss_timeout_s
                if config.service.link_loss_action == "stop"
                else None
            ),
        )
        self.stats = LoopStats.new()
        self.view: OccupancyView | None = None
        self.bound_port: int | None = None
        self._shutdown = asyncio.Event()
        self._plan_wakeup = asyncio.Event()
        self._imu_for_slam: list[ImuSample] = []
        # Workers start at normal priority even when the loop's thread runs at real-time
        # priority (they inherit it from the thread that creates them): onboard.scheduling.
        self._slam_pool = ThreadPoolExecutor(
            1, thread_name_prefix="slam", initializer=normal_scheduling
        )
        self._plan_pool = ThreadPoolExecutor(
            1, thread_name_prefix="plan", initializer=normal_scheduling
        )
        self.scheduling = Scheduling("normal")
        self._estop_sent = False
        self._want_estop = False
        self._battery_warned = False
        self._last_targets_rad: list[float] = []
        self._imu_yaw_history: deque[tuple[float, float]] = deque(maxlen=400)
        self.map_saved_to: FsPath | None = None
        self.slam_updates = 0
        # The last plans' times (bounded: the robot may replan for hours); plans_done counts all.
        self.planning_times_s: deque[float] = deque(maxlen=10_000)
        self.plans_done = 0
        self.explorations = 0  # explorations finished (each one's map is saved)
        self._explore_saved: Explorer | None = None
        # (scan stamp, SLAM pose) of recent updates, for evaluation against ground truth
        self.slam_history: deque[tuple[float, Pose2D]] = deque(maxlen=200_000)
        self.pose_covariance: list[float] = [0.0] * 9
        self.last_slam_update: SlamUpdate | None = None
        self._targets_ready = asyncio.Event()
        self._pending_targets: tuple[np.ndarray, float] | None = None
        self._last_tick_s = -math.inf
        self._fpga_was_connected = False
        self._announced_status: str | None = None  # the STATUS= systemd last heard
        # the flight recorder (onboard.recorder): its own thread, started in run()
        self.recorder: ServiceRecorder | None = None
        self._device_states: dict[str, DeviceState] = {}  # as last written to the journal
        self._tg: asyncio.TaskGroup | None = None  # run()'s, for the e-stop's own task
        detection = config.service.detection
        self.scan_quality = ScanQuality(detection)
        self.corruption = {d: Corruption(d, detection) for d in ("lidar", "imu", "fpga")}

    # ------------------------------------------------------------------ control
    def set_on_started(self, callback: Callable[[int], None]) -> None:
        """Call ``callback(port)`` once the uplink is bound (port 0 picks a free one)."""
        self._on_started = callback

    def request_shutdown(self) -> None:
        self._shutdown.set()

    def now(self) -> float:
        return asyncio.get_running_loop().time()

    async def run(self) -> None:
        """Run until ``request_shutdown()`` (or SIGTERM when ``install_signals`` was called)."""
        # SLAM and planning run in worker threads; their Python parts hold the GIL until the
        # interpreter's switch interval expires, and the 50 Hz tick waits that long (Python's
        # 5 ms default showed as control lateness). Process-wide, so restored on the way out.
        switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(self.config.service.gil_switch_interval_ms / 1000.0)
        # The loop's thread at SCHED_FIFO when configured (onboard.scheduling: why, and what
        # a refusal does); restored on the way out, as the loop's thread is the caller's.
        self.scheduling, restore_scheduling = enter_realtime(self.config.service.realtime_priority)
        log.info("control loop thread: %s", self.scheduling.describe())
        # The start-up's objects out of the collector's way (onboard.scheduling: a full
        # collection over them held the loop off for 90-109 ms); restored on the way out.
        unfreeze = freeze_heap(self.config.service.gc_freeze)
        cfg = self.config
        self.recorder = open_service_recorder(
            self,
            cfg.recorder,
            cfg.service.state_directory,
            robot_name=cfg.robot_name,
            config_json=cfg.model_dump_json(),
        )
        self._clean_maps()
        try:
            async with asyncio.TaskGroup() as tg:
                self._tg = tg
                tg.create_task(self.lidar.run(), name="lidar")
                tg.create_task(self.imu.run(), name="imu")
                tg.create_task(self.fpga.run(), name="fpga")
                tg.create_task(self.uplink.serve(self._uplink_started), name="uplink")
                tg.create_task(self._control_loop(), name="control")
                tg.create_task(self._fpga_sender(), name="fpga-sender")
                tg.create_task(self._imu_loop(), name="imu-consumer")
                tg.create_task(self._slam_loop(), name="slam")
                tg.create_task(self._plan_loop(), name="planner")
                tg.create_task(self._supervisor(), name="supervisor")
                tg.create_task(self._lag_monitor(), name="lag")
                await self._shutdown.wait()
                await self._shutdown_sequence()
                raise _Shutdown
        except* _Shutdown:
            pass
        finally:
            self._slam_pool.shutdown(wait=True)
            self._plan_pool.shutdown(wait=True)
            if self.recorder is not None:
                self.recorder.recorder.stop()
            restore_scheduling()
            unfreeze()
            sys.setswitchinterval(switch_interval)

    def install_signals(self) -> None:
        """SIGTERM, SIGINT and SIGHUP stop the service cleanly (joints held, map saved).

        Call before ``run`` (which opens the devices), so a signal at any moment of the start
        finds its handler. SIGHUP stops rather than reloads: a new configuration may change
        devices, rates and limits mid-mission, and a restart applies it from a known state
        (deploy/README.md)."""
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
            loop.add_signal_handler(sig, self._on_signal, sig)

    def _on_signal(self, sig: signal.Signals) -> None:
        log.warning("%s: stopping (joints held, map saved)", sig.name)
        self.request_shutdown()

    def _clean_maps(self) -> None:
        """Remove what an interrupted map save left (temporary files, unnamed images)."""
        from onboard.mapstore import clean_map_directory

        for path in clean_map_directory(self.config.service.state_directory / "maps"):
            log.warning("removed %s, left by an interrupted map save", path)

    async def _shutdown_sequence(self) -> None:
        """SIGTERM: stop the gait, save the map atomically, leave the joints held."""
        self.notifier.stopping()
        t = self.now()
        self.navigator.stop(t, "shutting down")
        if self.config.service.save_map_on_exit:
            try:
                self.map_saved_to = await wait_for(self.save_map("shutdown"), 1.5)
            except Exception as exc:  # the map save must never block the shutdown
                log.error("map save at shutdown failed: %s", exc)
        # hold the posture we had: the last targets once more, then the loops stop
        if self._last_targets_rad:
            with contextlib.suppress(Exception):
                await wait_for(self.fpga.send_targets(self._last_targets_rad, 0.1), 0.3)
        else:
            await self._hold_measured_posture()

    async def _hold_measured_posture(self) -> None:
        """A stop before the first control tick: hold the joints where the FPGA measures them
        (waiting up to 0.5 s for it to report), so the unit never leaves a joint driven."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + 0.5
        while self.fpga.latest is None and loop.time() < deadline:  # noqa: ASYNC110
            await asyncio.sleep(0.01)  # the driver has no "first reading" event to await
        reading = self.fpga.latest
        if reading is None:
            log.warning("stopped before the FPGA reported: no hold frame sent")
            return
        with contextlib.suppress(Exception):
            await wait_for(self.fpga.send_targets(list(reading.angles_rad), 0.1), 0.3)

    def _uplink_started(self, port: int) -> None:
        self.bound_port = port
        if self._on_started is not None:
            self._on_started(port)

    # -------------------------------------------------------------- the loops
    async def _control_loop(self) -> None:
        """The 50 Hz tick: navigator -> joint targets -> FPGA; lateness measured per tick."""
        loop = asyncio.get_running_loop()
        period = 1.0 / self.config.service.control_rate_hz
        t0 = loop.time()
        k = 0
        ready_sent = False
        while True:
            k += 1
            due = t0 + k * period
            await asyncio.sleep(max(0.0, due - loop.time()))
            now = loop.time()
            late = now - due
            if late > period:
                # fell behind by a whole tick: skip the missed ticks rather than bursting
                self.stats.overruns += 1
                k = math.floor((now - t0) / period)
            self.stats.lateness_s.append(max(0.0, late))
            self.stats.ticks += 1
            self._rebase_after_reconnect(now)
            out = self.navigator.tick(now)
            if self.recorder is not None:
                self.recorder.on_tick(now, out)
            self._want_estop = out.estop
            self._pending_targets = (out.joint_targets_rad, period)
            self._targets_ready.set()
            self._last_targets_rad = [float(a) for a in out.joint_targets_rad]
            self.robot.publish_tick(now, self._last_targets_rad)
            self._last_tick_s = now
            if not ready_sent and self._ready_to_announce(now - t0):
                self._announced_status = self._device_status()
                self.notifier.ready(self._announced_status)
                ready_sent = True

    def _rebase_after_reconnect(self, now: float) -> None:
        """After the FPGA (re)connects, hold the posture it reports (the driver's first
        command holds the measured angles): the posture frozen before the outage may differ
        by the gait's motion until the fault was seen, and sending it would jerk the joints."""
        connected = self.fpga.connected
        reading = self.fpga.latest
        if connected and not self._fpga_was_connected and reading is not None:
            self.navigator.hold_posture(np.asarray(reading.angles_rad, dtype=np.float64), now)
        self._fpga_was_connected = connected

    async def _to_fpga(self, command: Awaitable[object]) -> None:
        """Await one FPGA command for at most two control periods. A command lost with a
        vanishing device must not hold back the next ticks' (which supersede it anyway), or
        the FPGA's watchdog starves after a reconnect."""
        with contextlib.suppress(TimeoutError):
            await wait_for(command, 2.0 / self.config.service.control_rate_hz)

    async def _fpga_sender(self) -> None:
        """Hands the newest joint targets to the FPGA driver; e-stop goes first, at once.

        A separate task so that a slow USB exchange never delays the control tick; only the
        newest targets matter, older ones are superseded (the FPGA interpolates anyway).
        While e-stopped the e-stop frame is repeated each tick: it is idempotent and keeps
        the FPGA's watchdog fed. Leaving e-stop or a fault sends ClearFault first, since the
        FPGA latches both.
        """
        was_holding = False
        while True:
            await self._targets_ready.wait()
            self._targets_ready.clear()
            if self._want_estop:
                await self._to_fpga(self.fpga.estop())
                self._estop_sent = True
                was_holding = True
                continue
            holding = self.navigator.mode in HOLD_MODES
            if was_holding and not holding:
                await self._to_fpga(self.fpga.clear_fault())
                self._estop_sent = False
            was_holding = holding
            pending, self._pending_targets = self._pending_targets, None
            if pending is not None:
                targets = [float(a) for a in pending[0]]
                await self._to_fpga(self.fpga.send_targets(targets, pending[1]))

    def _imu_yaw_at(self, stamp_s: float) -> float | None:
        """The IMU's yaw nearest to ``stamp_s`` (for propagating the SLAM yaw to now)."""
        best: float | None = None
        best_dt = math.inf
        for t, yaw in reversed(self._imu_yaw_history):
            dt = abs(t - stamp_s)
            if dt < best_dt:
                best, best_dt = yaw, dt
            elif t < stamp_s:
                break
        return best if best_dt < 0.05 else None

    async def _imu_loop(self) -> None:
        while True:
            sample = await self.imu.samples.get()
            self.navigator.on_imu(sample)
            if self.recorder is not None:
                self.recorder.on_imu(sample)
            self._imu_yaw_history.append((sample.stamp_s, sample.yaw_rad))
            self._imu_for_slam.append(sample)
            if len(self._imu_for_slam) > 2000:
                del self._imu_for_slam[:1000]

    async def _slam_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            scan = await self.lidar.scans.get()
            usable = _usable_returns(scan)
            if usable < self.config.service.detection.lidar_min_returns or self._lidar_suspect():
                # blind or corrupted scans would move the pose (dead reckoning, false matches)
                # and write the map wrongly: they are judged (blind or not) but not matched
                self.scan_quality.observe(scan.stamp_s, usable, True)
                continue
            self._guard_map()
            imu, self._imu_for_slam = self._imu_for_slam, []
            imu_span = self._imu_span(len(imu))
            update = await loop.run_in_executor(self._slam_pool, self._slam_job, scan, imu)
            self.slam_updates += 1
            self.slam_history.append((update.stamp_s, update.pose))
            self.last_slam_update = update
            self.scan_quality.observe(update.stamp_s, usable, update.match_ok)
            self.pose_covariance = [float(c) for c in np.asarray(update.covariance).ravel()]
            self.navigator.on_pose(update.pose, update.stamp_s, self._imu_yaw_at(update.stamp_s))
            self.navigator.on_scan(scan, loop.time())
            self.robot.on_scan(scan, update.pose)
            if self.recorder is not None:
                self.recorder.on_slam(
                    loop.time(), scan, update, imu_span, self.navigator.target_detection
                )
            if update.map_updated or self.view is None:
                check = self.navigator.needs_path_check()
                view, verdict, blocked, change = await loop.run_in_executor(
                    self._slam_pool, self._map_job, check
                )
                self.view = view
                checked = check[0] if check is not None else None
                self.navigator.on_map(view, loop.time(), verdict, blocked, checked)
                self.robot.on_map(view, change)
                if self.recorder is not None:
                    self.recorder.on_map(loop.time(), view)
            self._plan_wakeup.set()

    def _imu_span(self, count: int) -> tuple[int, int]:
        """The recorder's seq numbers of the ``count`` IMU samples going to the SLAM now (the
        newest ``count`` received: older ones may have been trimmed): what a replay feeds."""
        if self.recorder is None:
            return (0, 0)
        end = self.recorder.imu_seq
        return (end - count, end)

    def _lidar_suspect(self) -> bool:
        """The LiDAR's data is known bad: its stream degraded by corruption (a bit flip that
        passes the checks is a wrong point, and matched it moves the pose), or the robot holds
        for a blind or corrupted LiDAR. The corrupted share falls below the degraded level
        about as soon as below the fault's once the stream is clean: a resumed robot soon has
        its scans again."""
        if self.corruption["lidar"].degraded:
            return True
        bad = Fault.LIDAR_BLIND | Fault.LIDAR_CORRUPT
        return bool(self.navigator.faults & bad) and self.navigator.mode in HOLD_MODES

    def _guard_map(self) -> None:
        """Scans that no longer match are still matched (the fault clears when they match
        again) but not written into the map, unless the map is fixed anyway."""
        if self.config.slam_map_file is not None:
            return
        fixed = bool(self.navigator.faults & Fault.LIDAR_MISMATCH)
        if self.slam.localisation_only != fixed:
            self.slam.set_localisation_only(enabled=fixed)

    def _slam_job(self, scan: LaserScan, imu: list[ImuSample]) -> SlamUpdate:
        for sample in imu:
            self.slam.add_imu(sample)
        return self.slam.process_scan(scan)

    def _working_view(self) -> OccupancyView:
        """The map at the planner's and the uplink's resolution (the SLAM may be finer)."""
        fine = self.config.slam.map_resolution_m
        coarse = self.config.service.map_view_resolution_m
        factor = max(1, round(coarse / fine)) if coarse is not None else 1
        return self.slam.occupancy_view(fine * factor if factor > 1 else None)

    def _map_job(
        self, check: tuple[Path, tuple[float, float], int] | None
    ) -> tuple[OccupancyView, ReplanReason | None, int | None, MapChange | None]:
        """The worker's half of a map update: the working view, the tracked path's verdict on
        it (``navigator.needs_path_check``: path, robot xy, progress index) and the uplink's
        map change."""
        view = self._working_view()
        verdict = blocked = None
        if check is not None:
            path, robot_xy, progress = check
            verdict, blocked = self.planner.check_path_at(view, path, robot_xy, progress)
        # The uplink's map diff, here in the worker rather than in the control loop's thread,
        # over the tiles the SLAM's changed blocks touch.
        return view, verdict, blocked, self.uplink.prepare_map(view, self.slam.changed_blocks)

    async def _plan_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            await self._plan_wakeup.wait()
            self._plan_wakeup.clear()
            await self._explore_step(loop)
            req = self.navigator.take_plan_request()
            if req is None:
                continue
            view = self.view
            if view is None:
                view = await loop.run_in_executor(self._slam_pool, self._working_view)
                self.view = view
            result = await loop.run_in_executor(
                self._plan_pool, self.planner.plan, view, req.start, req.goal
            )
            self.planning_times_s.append(result.planning_time_s)
            self.plans_done += 1
            self.navigator.on_plan_result(req.request_id, result, loop.time())
            self._plan_wakeup.set()

    async def _explore_step(self, loop: asyncio.AbstractEventLoop) -> None:
        """A frontier decision when the exploration wants one, and the map saved once it is
        done (``onboard.navigator.explore``)."""
        nav = self.navigator
        ereq = nav.take_explore_request(loop.time())
        if ereq is not None:
            choice, known_m2 = await loop.run_in_executor(self._plan_pool, _frontier_job, ereq)
            nav.on_explore_result(ereq.request_id, choice, known_m2, loop.time())
            self._plan_wakeup.set()
        done = nav.exploration
        if done is not None and done.done_s is not None and done is not self._explore_saved:
            self._explore_saved = done
            self.explorations += 1
            path = await self.save_map(f"explore-{self.explorations}")
            self.robot.event(loop.time(), "map_saved", f"exploration map saved to {path}")

    def wake_planner(self) -> None:
        self._plan_wakeup.set()

    def estop_now(self) -> None:
        """Send the FPGA's e-stop as soon as the command arrives, not at the next control
        tick (up to a period later): the FPGA sender wakes now and sends it first. Call after
        ``navigator.estop``; the next ticks keep repeating it."""
        if self.navigator.mode is Mode.ESTOP:
            self._want_estop = True
            self._pending_targets = None
            self._targets_ready.set()
            # the sender may be in a USB exchange of targets: the driver puts an e-stop ahead
            # of everything, so hand it over now rather than after that exchange
            if self._tg is not None:
                self._tg.create_task(self._to_fpga(self.fpga.estop()), name="estop")

    async def _supervisor(self) -> None:
        """Device staleness, battery and link loss -> navigator faults and stops (10 Hz)."""
        cfg = self.config.service
        loop = asyncio.get_running_loop()
        started = loop.time()
        wd = watchdog_interval_s()
        last_wd = -math.inf
        while True:
            await asyncio.sleep(0.1)
            now = loop.time()
            self._judge_health(now, now - started < cfg.startup_grace_s)
            self._journal_device_states()
            self._check_link(now)
            for ev in self.navigator.drain_events():
                self.robot.event(ev.stamp_s, ev.kind, ev.message)
            ready = self._announced_status is not None
            if wd is not None and ready and self._control_healthy(now) and now - last_wd >= wd:
                self.notifier.watchdog()
                last_wd = now
            if self._announced_status is not None:
                status = self._device_status()
                if status != self._announced_status:
                    self._announced_status = status
                    self.notifier.status(status)
            self.robot.publish_status(now)
            if self.recorder is not None:
                self.recorder.on_status(now)

    def _judge_health(self, now: float, starting: bool) -> None:
        """The devices' health verdict (``onboard.supervisor``) to the navigator's faults,
        with the data-quality faults once the start-up grace is over; a low battery is an
        event, once."""
        seen = HealthObservation(
            now_s=now,
            starting=starting,
            lidar_last_data_s=self.lidar.health().last_data_s,
            imu_last_data_s=self.imu.health().last_data_s,
            fpga_ok=self.fpga.health().ok,
            fpga=self.fpga.latest,
        )
        verdict = health_verdict(seen, self.config.service)
        faults = verdict.faults
        if not starting:
            faults |= self._data_quality_faults(now)
        if verdict.battery_low and not self._battery_warned and seen.fpga is not None:
            self._battery_warned = True
            self.robot.event(now, "battery_low", f"battery at {seen.fpga.battery_v:.2f} V")
        self.navigator.set_faults(faults, now)

    def _data_quality_faults(self, now: float) -> Fault:
        """Faults of data that arrives but is no use (onboard.drivers.quality): a blind or
        mismatched LiDAR, corrupted streams; a degraded stream is an event (once a spell)."""
        faults = Fault.NONE
        q = self.scan_quality
        if q.blind(now):
            faults |= Fault.LIDAR_BLIND
        elif q.mismatched(now):
            faults |= Fault.LIDAR_MISMATCH
        flags = {"lidar": Fault.LIDAR_CORRUPT, "imu": Fault.IMU_CORRUPT, "fpga": Fault.FPGA_CORRUPT}
        for h in (self.lidar.health(), self.imu.health(), self.fpga.health()):
            monitor = self.corruption[h.device]
            was_degraded = monitor.degraded
            monitor.observe(now, h.counters)
            if monitor.faulted:
                faults |= flags[h.device]
            if monitor.degraded and not was_degraded:
                self.robot.event(
                    now,
                    "device_degraded",
                    f"{h.device} stream degraded: {monitor.share:.1%} corrupted",
                )
        return faults

    def _journal_device_states(self) -> None:
        """Each device's state change (opening, ok, failed, reconnecting...) to the journal."""
        for h in (self.lidar.health(), self.imu.health(), self.fpga.health()):
            before = self._device_states.get(h.device)
            if before is h.state:
                continue
            self._device_states[h.device] = h.state
            level = logging.INFO if h.ok or before is None else logging.WARNING
            fields = {"event": "device_state", "device": h.device, "state": h.state.value}
            if before is not None:
                fields["was"] = before.value
            detail = f" ({h.last_error})" if h.last_error and not h.ok else ""
            log.log(level, "%s %s%s", h.device, h.state.value, detail, extra={"fields": fields})

    def _control_healthy(self, now: float) -> bool:
        """True while the control loop keeps its deadline: p99 lateness below
        ``watchdog_max_lateness_ms`` and a tick no older than one period plus that margin
        (a loop that stopped ticking has no late ticks to count, so its silence counts)."""
        cfg = self.config.service
        margin_s = cfg.watchdog_max_lateness_ms / 1e3
        fresh = now - self._last_tick_s <= 1.0 / cfg.control_rate_hz + margin_s
        return fresh and self.stats.p99_lateness_ms() < cfg.watchdog_max_lateness_ms

    def _check_link(self, now: float) -> None:
        cfg = self.config.service
        last = self.uplink.operator_last_seen_s
        if last is None or cfg.link_loss_action == "continue":
            return
        moving = self.navigator.mode in (Mode.TRACKING, Mode.FOLLOWING, Mode.PLANNING, Mode.BACKING)
        if moving and now - last > cfg.link_loss_timeout_s:
            message = f"operator link lost for {now - last:.1f} s"
            self.robot.event(now, "link_lost", message)
            self.navigator.stop(now, message)

    async def _lag_monitor(self) -> None:
        loop = asyncio.get_running_loop()
        period = 0.05
        while True:
            t = loop.time()
            await asyncio.sleep(period)
            self.stats.lag_s.append(max(0.0, loop.time() - t - period))

    # -------------------------------------------------------------- services
    async def save_map(self, name: str | None = None) -> FsPath:
        """Save the current map (PGM + YAML, atomically) under the state directory.

        Returns the YAML's path: what ``load_map`` and ``slam_map_file`` take.
        """
        from onboard.mapstore import check_quota, save_map

        loop = asyncio.get_running_loop()
        view = await loop.run_in_executor(self._slam_pool, self.slam.occupancy_view)
        directory = self.config.service.state_directory / "maps"
        directory.mkdir(parents=True, exist_ok=True)
        yaml_path = directory / f"{name or 'map'}.yaml"
        check_quota(view, yaml_path, int(self.config.service.map_quota_mb * 1e6))
        await loop.run_in_executor(self._slam_pool, save_map, view, yaml_path)
        return yaml_path

    def _ready_to_announce(self, running_s: float) -> bool:
        """READY=1 once the uplink is bound and every device is open or known missing.

        A device still STARTING (opening, resetting, handshaking) is neither; after
        ``startup_grace_s`` READY goes out anyway and STATUS says which is still starting.
        """
        if self.bound_port is None:
            return False
        if running_s >= self.config.service.startup_grace_s:
            return True
        states = (h.state for h in (self.lidar.health(), self.imu.health(), self.fpga.health()))
        return all(state is not DeviceState.STARTING for state in states)

    def _device_status(self) -> str:
        parts = []
        for h in (self.lidar.health(), self.imu.health(), self.fpga.health()):
            parts.append(f"{h.device} {h.state.value}")
        if self.scheduling.refused:
            parts.append(f"control loop at {self.scheduling.describe()}")
        return ", ".join(parts)


def _usable_returns(scan: LaserScan) -> int:
    """Beams with a finite range inside the device's range (what the SLAM can use)."""
    r = scan.ranges_m
    with np.errstate(invalid="ignore"):
        return int(np.count_nonzero((r >= scan.range_min_m) & (r < scan.range_max_m)))


def _frontier_job(req: ExploreRequest) -> tuple[FrontierChoice, float]:
    """The worker's half of a frontier decision: the frontiers, and the area the map knows."""
    view = req.view
    known_m2 = float(np.count_nonzero(view.cells != CELL_UNKNOWN)) * view.resolution_m**2
    pose = req.pose
    choice = find_frontiers(view, (pose.x_m, pose.y_m), pose.yaw_rad, req.params, req.excluded)
    return choice, known_m2


class _Shutdown(Exception):
    """Raised inside the TaskGroup to cancel every loop once the shutdown sequence is done."""
