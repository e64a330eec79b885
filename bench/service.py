"""The onboard service in real time against the simulation: loop timing and memory.

Runs :class:`onboard.service.OnboardService` on the ordinary asyncio event loop (as on the
robot: wall-clock time) against the simulation rig (pybullet world, emulated LiDAR, IMU and
FPGA) stepped at 240 Hz, paced to the wall clock; an operator client sends a scene's goal so
the robot creeps, maps and plans while we measure. By default the rig runs in its own process
(``simbackend.remote.RigProcess``: the ports are its ptys, the FPGA is reached through a pyusb
backend over a socket), as the devices are other hardware on the robot; ``--sim thread`` steps
it in a thread of this process instead, where its physics and ray casts compete with the event
loop for the interpreter lock. Reports:

- control-loop lateness p50 / p99 (ms): how late each 50 Hz tick ran after its due time
  (t0 + k·period), from the service's own ``LoopStats``;
- event-loop lag p99 (ms): how late a 50 ms sleep returns, the service's lag monitor;
- the peer, in the same run: a bare asyncio loop in a subprocess with the same 50 Hz timer and
  50 ms sleep, nothing else on it, at the same scheduling as ours, so the machine's own jitter
  shows beside ours;
- peak resident memory of this process (with ``--sim thread`` pybullet and the rig are in it,
  so it over-counts), and the onboard-only peak in a subprocess that builds the service with
  the default 50 m x 50 m map without importing pybullet or simbackend, feeds the SLAM scans
  and plans once.

The service runs with the deployed configuration's ``service.realtime_priority``
(``deploy/config.example.toml``: the loop's thread at SCHED_FIFO, its workers at normal
priority, ``onboard.scheduling``); ``--realtime-priority 0`` runs it at normal priority.

The flight recorder's cost (issue 28): ``--recorder both`` (the default) alternates runs with
the recorder at its default settings and without it, and prints them side by side: control
lateness, event-loop lag, the CPU this process used (user + system, % of one core: the
service, its worker threads and the recorder's thread; the simulation is another process
unless ``--sim thread``), and the recorder's bytes on disk per minute and the messages it
dropped. ``--recorder on`` / ``off`` runs one kind only.

``--flood`` runs each scene twice, without and then with a hostile client: an authenticated
observer that sends pings as fast as its socket takes them for the whole run (issue 26); a
second observer counts its pose telemetry, and the two runs print side by side. Every run
ends with e-stops (each released before the next): the wall-clock time from the command's
arrival at the service to the FPGA driver's completed e-stop exchange.

Goals (DESIGN §12, issues 7 and 26): p99 lateness <= 2 ms (with the flood too), lag <= 5 ms,
onboard memory < 300 MB, e-stop arrival to FPGA a few ms.

Absolute times drift with the load of this shared machine: read ours beside the peer's.

    .venv/bin/python bench/service.py                 # 60 s, scene "open"
    .venv/bin/python bench/service.py --duration 20   # shorter while developing
    .venv/bin/python bench/service.py --sim thread    # the rig in a thread of this process
    .venv/bin/python bench/service.py --realtime-priority 0   # the loop at normal priority
    .venv/bin/python bench/service.py --browsers 3    # three dashboards open (observers)
    .venv/bin/python bench/service.py --duration 30 --runs 2  # recorder on/off, twice each
    .venv/bin/python bench/service.py --flood --duration 20   # with and without a ping flood
    .venv/bin/python bench/service.py --scene bench/long/explore_building.toml \
        --duration 1860 --recorder on                         # a 30-minute exploration

A scene with ``[explore]`` is explored (``set_mode explore``) instead of driven to its first
goal. Runs of two minutes or more also print each minute's control-lateness p99 and this
process's resident memory at its end (``minutes`` in the JSON), so drift over a long run shows.
"""

from __future__ import annotations

import argparse
import asyncio
import collections
import contextlib
import json
import math
import os
import resource
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

# Run as a script, this file's folder comes first on sys.path and bench/protocol.py would
# shadow the ``protocol`` package; drop that entry before importing it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from hostlink.client import CommandError, RobotClient  # noqa: E402
from onboard.config import OnboardConfig, load_config  # noqa: E402
from onboard.datatypes import CELL_UNKNOWN  # noqa: E402
from onboard.service import LoopStats, OnboardService, new_event_loop  # noqa: E402
from protocol.uplink import PROTOCOL_VERSION, Role  # noqa: E402
from simbackend.mission import MissionOptions, build_config  # noqa: E402
from simbackend.remote import RealtimeStepper, RigProcess  # noqa: E402
from simbackend.rig import SimRig  # noqa: E402
from simbackend.scenes import load_scene  # noqa: E402

DEPLOYED_CONFIG = Path(__file__).resolve().parents[1] / "deploy" / "config.example.toml"

PEER_CODE = r"""
import asyncio, json, sys
import numpy as np
from onboard.scheduling import enter_realtime

async def main(duration_s):
    loop = asyncio.get_running_loop()
    late, lag = [], []
    async def ticks():
        period = 0.02
        t0 = loop.time(); k = 0
        while True:
            k += 1
            due = t0 + k * period
            await asyncio.sleep(max(0.0, due - loop.time()))
            late.append(max(0.0, loop.time() - due))
    async def lags():
        while True:
            t = loop.time()
            await asyncio.sleep(0.05)
            lag.append(max(0.0, loop.time() - t - 0.05))
    tasks = [asyncio.create_task(ticks()), asyncio.create_task(lags())]
    await asyncio.sleep(duration_s)
    for t in tasks:
        t.cancel()
    pct = lambda v, q: float(np.percentile(v, q) * 1e3) if v else float("nan")
    print(json.dumps({"p50_ms": pct(late, 50), "p99_ms": pct(late, 99),
                      "lag_p99_ms": pct(lag, 99), "ticks": len(late),
                      "scheduling": scheduling.describe()}))

from onboard.service import new_event_loop  # the service's own loop factory

scheduling, _ = enter_realtime(int(sys.argv[3]) or None)
with asyncio.Runner(loop_factory=lambda: new_event_loop(sys.argv[2])) as runner:
    runner.run(main(float(sys.argv[1])))
"""

ONBOARD_MEMORY_CODE = r"""
import json, math, sys, tempfile
from pathlib import Path
import numpy as np
from onboard.config import config_from_mapping
from onboard.datatypes import LaserScan
from onboard.service import OnboardService

state = tempfile.mkdtemp(prefix="snake-bench-")
config = config_from_mapping({"service": {"state_directory": state}}, env={})
assert tuple(config.slam.map_size_m) == (50.0, 50.0), config.slam.map_size_m
service = OnboardService(config)
# a 10 m x 8 m room seen from a creeping robot: 1600 beams per scan, 10 Hz, 30 s of scans
angles = np.linspace(-math.pi, math.pi, 1600, endpoint=False)
rng = np.random.default_rng(0)
for k in range(300):
    x = 0.01 * k
    c, s = np.cos(angles), np.sin(angles)
    with np.errstate(divide="ignore"):
        tx = np.where(c > 0, (6.0 - x) / c, (-4.0 - x) / np.where(c < 0, c, -1))
        ty = np.where(s > 0, 4.0 / s, -4.0 / np.where(s < 0, s, -1))
    ranges = np.minimum(np.abs(tx), np.abs(ty)) + rng.normal(0, 0.01, angles.size)
    service.slam.process_scan(LaserScan(stamp_s=0.1 * k, angles_rad=angles, ranges_m=ranges))
view = service.slam.occupancy_view()
service.planner.plan(view, service.slam.pose, (3.0, 2.0))
# VmHWM, not ru_maxrss: Linux carries ru_maxrss over exec from the (pybullet) parent
hwm_kb = next(int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM:"))
print(json.dumps({
    "peak_rss_mb": hwm_kb / 1024.0,
    "map_cells": int(view.cells.size),
    "pybullet_loaded": "pybullet" in sys.modules,
    "simbackend_loaded": any(m.startswith("simbackend") for m in sys.modules),
}))
"""


BROWSER_CODE = r"""
import json, os, sys, tempfile, time
from playwright.sync_api import sync_playwright
os.nice(10)  # the browsers belong to other computers: here they yield the CPU to the robot's
url, n = sys.argv[1], int(sys.argv[2])
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]
BYTES = "[window.snakeDashboard.link.bytesIn, window.snakeDashboard.link.messagesIn]"
with sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
    ctx = p.chromium.launch_persistent_context(
        profile, executable_path="/usr/bin/chromium", args=ARGS, headless=True,
        viewport={"width": 1280, "height": 800})
    ctx.set_default_timeout(180000)
    pages = []
    for k in range(n):
        page = ctx.new_page()
        page.on("console", lambda m: print("tab:", m.text, file=sys.stderr))
        page.on("pageerror", lambda e: print("tab error:", e, file=sys.stderr))
        page.goto(url)
        page.select_option("[data-testid=role]", "observer")
        page.click("[data-testid=login]")
        page.wait_for_selector("[data-testid=link][data-state=up]", timeout=60000)
        pages.append(page)
    start = [pg.evaluate(BYTES) for pg in pages]
    t0 = time.monotonic()
    print("ready", flush=True)
    sys.stdin.readline()  # until the bench says stop
    end = [pg.evaluate(BYTES) for pg in pages]
    dt = time.monotonic() - t0
    up = [pg.get_attribute("[data-testid=link]", "data-state") == "up" for pg in pages]
    print(json.dumps({"seconds": dt, "up": up,
                      "bytes_per_s": [(e[0] - s[0]) / dt for s, e in zip(start, end)],
                      "messages_per_s": [(e[1] - s[1]) / dt for s, e in zip(start, end)]}))
    ctx.close()
"""
"""Headless Chromium (Debian's /usr/bin/chromium, Playwright) with ``n`` dashboard tabs logged
in as observers, in a process of its own (the browsers are on the operator's computers, not on
the robot); reports each tab's received WebSocket payload (bytes and messages a second) over the
window between its "ready" and the bench's "stop"."""


FLOOD_CODE = r"""
import asyncio, json, sys, time
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

async def main(url, token, duration_s, version):
    sent = replies = 0
    ws = await connect(url, ping_interval=None, compression=None, proxy=None)
    hello = {"type": "hello", "protocol": version, "token": token, "role": "observer"}
    await ws.send(json.dumps(hello))
    welcome = json.loads(await ws.recv())
    if welcome.get("type") != "welcome":
        sys.exit(f"the flood client was refused: {welcome}")
    t0 = time.monotonic()
    async def read():
        nonlocal replies
        async for raw in ws:
            if isinstance(raw, str) and ('"ack"' in raw or '"error"' in raw):
                replies += 1
    reader = asyncio.create_task(read())
    try:
        async with asyncio.timeout(duration_s):  # a send waits while the robot paces us
            while True:
                await ws.send(json.dumps({"type": "ping", "id": sent}))
                sent += 1
                if sent % 100 == 0:
                    await asyncio.sleep(0)
    except (TimeoutError, ConnectionClosed):
        pass
    elapsed = time.monotonic() - t0
    reader.cancel()
    ws.transport.abort()  # its backlog is queued before any close frame
    print(json.dumps({"sent_per_s": sent / elapsed, "replies_per_s": replies / elapsed}))

asyncio.run(main(sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])))
"""


class _Recorded(collections.deque[float]):
    """A bounded deque that also keeps every value appended to it (``everything``) and the
    monotonic time it was appended at (``times``)."""

    def __init__(self, maxlen: int | None) -> None:
        super().__init__(maxlen=maxlen)
        self.everything: list[float] = []
        self.times: list[float] = []

    def append(self, value: float) -> None:
        super().append(value)
        self.everything.append(value)
        self.times.append(time.monotonic())


def _pct(values: Any, q: float) -> float:
    arr = np.fromiter(values, dtype=np.float64)
    return float(np.percentile(arr, q) * 1e3) if arr.size else math.nan


async def _start_tabs(port: int, token: str, browsers: int) -> asyncio.subprocess.Process:
    """BROWSER_CODE with ``browsers`` tabs on the dashboard; returns once all are logged in."""
    tabs = await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        BROWSER_CODE,
        f"http://127.0.0.1:{port}/#token={token}",
        str(browsers),
        stdin=asyncio.subprocess.PIPE,
        stdout=asyncio.subprocess.PIPE,
    )
    assert tabs.stdout is not None
    ready = await asyncio.wait_for(tabs.stdout.readline(), 600.0)
    if ready.strip() != b"ready":
        raise RuntimeError("the browsers did not log in to the dashboard")
    return tabs


async def _stop_tabs(tabs: asyncio.subprocess.Process) -> dict[str, Any]:
    """Tell BROWSER_CODE to stop; its figures (bytes and messages a second per tab)."""
    assert tabs.stdin is not None
    tabs.stdin.write(b"stop\n")
    await tabs.stdin.drain()
    out, _ = await asyncio.wait_for(tabs.communicate(), 60.0)
    result: dict[str, Any] = json.loads(out.decode().strip().splitlines()[-1])
    return result


async def _resume_after_startup(client: RobotClient, service: OnboardService) -> None:
    """Starting the browsers on this machine (on the robot they are other computers) can starve
    the devices' readers long enough for a staleness fault: resume once it has cleared."""
    for _ in range(40):
        if service.navigator.mode.value != "fault":
            return
        with contextlib.suppress(CommandError):
            await client.resume()
        await asyncio.sleep(0.5)


async def _run_service(
    rig: SimRig | RigProcess,
    scene_name: str,
    duration_s: float,
    tmp: Path,
    overrides: dict[str, Any],
    flood: bool = False,
    browsers: int = 0,
) -> dict[str, Any]:
    scene = rig.scene
    token = secrets.token_urlsafe(24)
    token_file = tmp / "token"
    token_file.write_text(token + "\n", encoding="utf-8")
    token_file.chmod(0o600)
    opts = MissionOptions(config_overrides=overrides)
    config = build_config(scene, rig, opts, tmp / "state", token_file)
    service = OnboardService(config, usb_backend=rig.usb_backend)
    # Keep every tick of the run beside the service's own window (its status message takes
    # percentiles of that window 10 times a second: a window of the whole run would make the
    # service's work grow with the run).
    window = LoopStats.new().lateness_s.maxlen
    lateness, lag = _Recorded(maxlen=window), _Recorded(maxlen=window)
    service.stats = LoopStats(lateness, lag)
    loop = asyncio.get_running_loop()
    port_ready: asyncio.Future[int] = loop.create_future()

    def started(port: int) -> None:
        if not port_ready.done():
            port_ready.set_result(port)

    service.set_on_started(started)
    cpu0 = _cpu_s()
    estop_arrivals, estop_started, estop_done = _instrument_estop(service)
    peer = await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        PEER_CODE,
        str(duration_s),
        config.service.event_loop_selector,
        str(config.service.realtime_priority or 0),
        stdout=asyncio.subprocess.PIPE,
    )
    measured: dict[str, Any] = {}
    async with asyncio.TaskGroup() as tg:
        svc_task = tg.create_task(service.run())
        port = await asyncio.wait_for(port_ready, 10.0)
        url = f"ws://127.0.0.1:{port}/"
        async with (
            RobotClient(url, token, Role.OPERATOR) as client,
            RobotClient(url, token, Role.OBSERVER, name="watcher") as watcher,
        ):
            poses: list[float] = []
            counter = tg.create_task(_count_poses(watcher, poses))
            memory: list[tuple[float, float]] = []
            sampler = tg.create_task(_sample_rss(memory, min(30.0, duration_s / 10.0)))
            flooder = await _start_flood(url, token, duration_s - 1.0) if flood else None
            tabs = await _start_tabs(port, token, browsers) if browsers else None
            await asyncio.sleep(2.0)  # the devices start and the first map is made
            if browsers:
                await _resume_after_startup(client, service)
            goal_refused = None
            try:
                if scene.explore is not None:
                    await client.set_mode("explore", return_home=scene.explore.return_home)
                else:
                    await client.set_goal(scene.goals[0].x, scene.goals[0].y)
            except CommandError as exc:  # e.g. a device fault while the rig starts up
                goal_refused = str(exc)
            await asyncio.sleep(2.0)
            # the window measured: from 2 s after the goal (and every tab logged in) to the end
            measured["t0"] = time.monotonic()
            measured["cpu0"] = time.process_time()
            await asyncio.sleep(max(1.0, duration_s - 4.0))
            measured["t1"] = time.monotonic()
            measured["cpu1"] = time.process_time()
            if tabs is not None:
                measured["browsers"] = await _stop_tabs(tabs)
            flood_stats = await _stop_flood(flooder)
            counter.cancel()
            sampler.cancel()
            for _ in range(5):
                await client.estop()
                await asyncio.sleep(0.2)
                with contextlib.suppress(CommandError):
                    await client.release_estop()
                await asyncio.sleep(0.1)
        service.request_shutdown()
        await svc_task
    cpu_s = _cpu_s() - cpu0
    peer_out, _ = await peer.communicate()
    recording = _recording_figures(service, duration_s)
    stats = service.stats
    t0 = lateness.times[0] if lateness.times else 0.0
    worst = sorted(zip(lateness.everything, lateness.times, strict=True), reverse=True)[:5]
    pose = service.navigator.pose
    in_window = [
        late
        for late, t in zip(lateness.everything, lateness.times, strict=True)
        if measured["t0"] <= t <= measured["t1"]
    ]
    seconds = measured["t1"] - measured["t0"]
    explorer = service.navigator.exploration
    return {
        "minutes": _per_minute(lateness, memory, measured["t0"], measured["t1"]),
        "explore": None
        if explorer is None
        else {
            "frontiers_chosen": len(explorer.chosen),
            "done": explorer.done_s is not None,
            "known_m2": round(_known_m2(service), 1),
        },
        "browsers": browsers,
        "window_s": seconds,
        "cpu_percent": 100.0 * (measured["cpu1"] - measured["cpu0"]) / seconds,
        "window_lateness_p99_ms": _pct(in_window, 99),
        "window_lateness_max_ms": _pct(in_window, 100),
        "tabs": measured.get("browsers"),
        "scene": scene_name,
        "duration_s": duration_s,
        "ticks": stats.ticks,
        "overruns": stats.overruns,
        "lateness_p50_ms": _pct(lateness.everything, 50),
        "lateness_p99_ms": _pct(lateness.everything, 99),
        "lateness_max_ms": _pct(lateness.everything, 100),
        "lag_p99_ms": _pct(lag.everything, 99),
        "worst_ticks": [(round(t - t0, 2), round(late * 1e3, 2)) for late, t in worst],
        "switch_interval_ms": config.service.gil_switch_interval_ms,
        "selector": config.service.event_loop_selector,
        "scheduling": service.scheduling.describe(),
        "slam_updates": service.slam_updates,
        "plans": service.plans_done,
        "final_mode": service.navigator.mode.value,
        "fpga": {
            k: service.fpga.health().counters[k]
            for k in ("exchanges", "lost_frames", "crc_errors", "usb_errors")
        },
        "moved_m": math.hypot(pose.x_m - scene.start.x, pose.y_m - scene.start.y),
        "flood": flood_stats,
        "goal_refused": goal_refused,
        "watcher_pose_hz": _rate_hz(poses, 2.0),
        "estop_to_driver_ms": _estop_latencies_ms(estop_arrivals, estop_started),
        "estop_ms": _estop_latencies_ms(estop_arrivals, estop_done),
        "peer": json.loads(peer_out.decode() or "{}"),
        "cpu_pct": 100.0 * cpu_s / duration_s,
        "recorder": recording,
    }


def _rss_mb() -> float:
    """This process's resident memory now (VmRSS), MB."""
    with contextlib.suppress(OSError), open("/proc/self/status", encoding="ascii") as f:
        for line in f:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    return math.nan


async def _sample_rss(samples: list[tuple[float, float]], every_s: float) -> None:
    """(monotonic time, RSS MB) every ``every_s`` until cancelled."""
    while True:
        samples.append((time.monotonic(), _rss_mb()))
        await asyncio.sleep(every_s)


def _known_m2(service: OnboardService) -> float:
    view = service.view
    if view is None:
        return 0.0
    known = int(np.count_nonzero(view.cells != CELL_UNKNOWN))
    return known * view.resolution_m**2


def _per_minute(
    lateness: _Recorded, memory: list[tuple[float, float]], t0: float, t1: float
) -> list[dict[str, float]]:
    """Each whole minute of the measured window: its control-lateness p99 and max (ms) and
    this process's RSS (MB) at its end, so a long run shows drift that one p99 would hide."""
    times = np.asarray(lateness.times)
    values = np.asarray(lateness.everything)
    rows = []
    start = t0
    while start + 60.0 <= t1 + 1e-6:
        inside = values[(times >= start) & (times < start + 60.0)]
        rss = [mb for t, mb in memory if t <= start + 60.0]
        rows.append(
            {
                "p99_ms": _pct(inside, 99),
                "max_ms": _pct(inside, 100),
                "rss_mb": rss[-1] if rss else math.nan,
            }
        )
        start += 60.0
    return rows


def _cpu_s() -> float:
    """User + system CPU seconds of this process (every thread) so far."""
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _recording_figures(service: OnboardService, duration_s: float) -> dict[str, Any] | None:
    """The recorder's files (bytes per minute of run), messages written and dropped."""
    hook = service.recorder
    if hook is None:
        return None
    rec = hook.recorder
    size = sum(p.stat().st_size for p in rec.files.files if p.exists())
    return {
        "bytes_per_min": size * 60.0 / duration_s,
        "files": len(rec.files.files),
        "written": sum(rec.written.values()),
        "dropped": rec.dropped,
        "failed": rec.failed,
    }


def _instrument_estop(
    service: OnboardService,
) -> tuple[list[float], list[float], list[float]]:
    """Record the wall time of each e-stop's arrival (``estop_now``), of each e-stop handed to
    the FPGA driver (which queues it ahead of everything and writes it to USB at once) and of
    each e-stop exchange it completes, the FPGA's answer read back (the sender repeats the
    e-stop every tick while e-stopped)."""
    arrivals: list[float] = []
    started: list[float] = []
    done: list[float] = []
    estop_now = service.estop_now
    fpga_estop = service.fpga.estop

    def recording_estop_now() -> None:
        arrivals.append(time.monotonic())
        estop_now()

    async def recording_fpga_estop() -> Any:
        started.append(time.monotonic())
        reading = await fpga_estop()
        done.append(time.monotonic())
        return reading

    service.estop_now = recording_estop_now  # type: ignore[method-assign]
    service.fpga.estop = recording_fpga_estop  # type: ignore[method-assign]
    return arrivals, started, done


def _estop_latencies_ms(arrivals: list[float], done: list[float]) -> list[float]:
    out = []
    for t in arrivals:
        after = [d for d in done if d >= t]
        if after:
            out.append((min(after) - t) * 1e3)
    return out


async def _count_poses(client: RobotClient, stamps: list[float]) -> None:
    async for _ in client.telemetry(kinds=["pose"]):
        stamps.append(time.monotonic())


def _rate_hz(stamps: list[float], skip_s: float) -> float:
    """Messages per second over ``stamps`` after the first ``skip_s`` seconds."""
    if len(stamps) < 2:
        return math.nan
    kept = [t for t in stamps if t >= stamps[0] + skip_s]
    if len(kept) < 2:
        return math.nan
    return (len(kept) - 1) / (kept[-1] - kept[0])


async def _start_flood(url: str, token: str, duration_s: float) -> asyncio.subprocess.Process:
    """The hostile client, in its own process (as it would be on another machine): its own
    sending must not be charged to the service's event loop."""
    return await asyncio.create_subprocess_exec(
        sys.executable,
        "-c",
        FLOOD_CODE,
        url,
        token,
        str(duration_s),
        str(PROTOCOL_VERSION),
        stdout=asyncio.subprocess.PIPE,
    )


async def _stop_flood(proc: asyncio.subprocess.Process | None) -> dict[str, float] | None:
    if proc is None:
        return None
    out, _ = await proc.communicate()
    if proc.returncode != 0 or not out.strip():
        raise RuntimeError(f"the flood client failed (exit {proc.returncode})")
    result: dict[str, float] = json.loads(out.decode())
    return result


def _peak_rss_mb() -> float:
    """This process's peak resident memory (VmHWM), MB."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _onboard_memory() -> dict[str, Any]:
    proc = subprocess.run(
        [sys.executable, "-c", ONBOARD_MEMORY_CODE],
        capture_output=True,
        text=True,
        timeout=600,
        check=False,
        cwd=Path(__file__).resolve().parents[1],
    )
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr else "failed"}
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="wall seconds (default 60)")
    parser.add_argument("--scene", default="open")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--runs", type=int, default=1, help="back-to-back runs, each with its own rig and peer"
    )
    parser.add_argument(
        "--switch-interval-ms",
        type=float,
        default=None,
        help="service.gil_switch_interval_ms for this run (default: the config's)",
    )
    parser.add_argument(
        "--realtime-priority",
        type=int,
        default=None,
        help="service.realtime_priority: SCHED_FIFO priority of the loop's thread, 0 for "
        f"normal priority (default: {DEPLOYED_CONFIG.relative_to(DEPLOYED_CONFIG.parents[1])}'s)",
    )
    parser.add_argument(
        "--sim",
        choices=("process", "thread"),
        default="process",
        help="where the simulation runs: its own process, as hardware is to the robot "
        "(default), or a thread of the service's process (its physics then competes with "
        "the event loop for the interpreter lock)",
    )
    parser.add_argument(
        "--selector",
        choices=("select", "poll", "epoll"),
        default=None,
        help="service.event_loop_selector for the service and the peer (default: the config's)",
    )
    parser.add_argument(
        "--recorder",
        choices=("both", "on", "off"),
        default="both",
        help="the flight recorder at its defaults, without it, or both alternated (default)",
    )
    parser.add_argument(
        "--flood",
        action="store_true",
        help="run each scene twice, without and with a client flooding the uplink with pings, "
        "and print the two side by side",
    )
    parser.add_argument(
        "--browsers",
        type=int,
        default=0,
        help="dashboard tabs open (observers, headless Chromium in another process) during "
        "the run: the service's CPU and each tab's bytes a second",
    )
    args = parser.parse_args(argv)
    overrides: dict[str, Any] = {}
    if args.switch_interval_ms is not None:
        overrides["service.gil_switch_interval_ms"] = args.switch_interval_ms
    if args.realtime_priority is None:
        args.realtime_priority = load_config(DEPLOYED_CONFIG, env={}).service.realtime_priority or 0
    if not 0 <= args.realtime_priority <= 99:
        parser.error("--realtime-priority must be 0 (normal priority) to 99")
    overrides["service.realtime_priority"] = args.realtime_priority or None
    selector = args.selector or OnboardConfig().service.event_loop_selector
    overrides["service.event_loop_selector"] = selector
    if args.duration < 5.0:
        parser.error("--duration must be at least 5 s")
    if args.runs < 1:
        parser.error("--runs must be at least 1")
    runs = []
    kinds = {"both": [True, False], "on": [True], "off": [False]}[args.recorder]
    for k in range(args.runs):
        # alternate which goes first, so a drift of the machine's load is shared out
        for recording in kinds if k % 2 == 0 else kinds[::-1]:
            run_overrides = {**overrides, "recorder.enabled": recording}
            run = _one_run(args, selector, run_overrides)
            run["recording"] = recording
            runs.append(run)
            print(f"run {k + 1} of {args.runs}, recorder {'on' if recording else 'off'}")
            _print_run(run, args)
            if args.flood:
                flooded = _one_run(args, selector, run_overrides, flood=True)
                run["with_flood"] = flooded
                _print_run(flooded, args)
                _print_flood(run, flooded)
    if len(runs) > 1:
        _print_spread(runs)
    if args.recorder == "both":
        _print_recorder_cost(runs)
    mem = _onboard_memory()
    if "error" in mem:
        print(f"onboard-only memory: failed: {mem['error']}")
    else:
        print(
            f"onboard-only peak RSS (50 m x 50 m map, {mem['map_cells']} cells, pybullet loaded: "
            f"{mem['pybullet_loaded']}): {mem['peak_rss_mb']:.0f} MB  (goal < 300)"
        )
    with contextlib.suppress(OSError):
        print(json.dumps({"runs": runs, "onboard_only": mem}))
    return 0


def _one_run(
    args: argparse.Namespace, selector: str, overrides: dict[str, Any], flood: bool = False
) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="snake-bench-") as tmp:

        def measure(rig: SimRig | RigProcess) -> dict[str, Any]:
            with asyncio.Runner(loop_factory=lambda: new_event_loop(selector)) as runner:
                return runner.run(
                    asyncio.wait_for(
                        _run_service(
                            rig,
                            args.scene,
                            args.duration,
                            Path(tmp),
                            overrides,
                            flood,
                            browsers=args.browsers,
                        ),
                        args.duration + 60.0 + 200.0 * args.browsers,
                    )
                )

        if args.sim == "process":
            with RigProcess(load_scene(args.scene), seed=args.seed) as remote:
                run = measure(remote)
            stats = remote.stats
            run["sim_max_behind_s"] = stats.max_behind_s if stats else math.nan
            run["sim_time_s"] = stats.sim_time_s if stats else math.nan
        else:
            with SimRig(load_scene(args.scene), seed=args.seed) as rig:
                stepper = RealtimeStepper(rig)
                stepper.start()
                try:
                    run = measure(rig)
                finally:
                    stepper.stop_event.set()
                    stepper.join(timeout=5.0)
                run["sim_max_behind_s"] = stepper.max_behind_s
                run["sim_time_s"] = rig.time_s
    run["sim"] = args.sim
    run["peak_rss_mb"] = _peak_rss_mb()
    return run


def _print_run(run: dict[str, Any], args: argparse.Namespace) -> None:
    peer = run["peer"]
    print(
        f"service in real time, scene {args.scene}, {args.duration:.0f} s, pid {os.getpid()}, "
        f"thread switch interval {run['switch_interval_ms']:g} ms, "
        f"selector {run['selector']} (the peer's too), control loop thread at "
        f"{run['scheduling']} (the peer's: {peer.get('scheduling', '?')}), simulation in "
        + ("its own process" if args.sim == "process" else "a thread of this process")
    )
    print(f"{'':28s}{'ours':>10s}{'bare loop':>12s}{'goal':>8s}")
    print(
        f"{'control lateness p50 (ms)':28s}{run['lateness_p50_ms']:10.3f}"
        f"{peer.get('p50_ms', math.nan):12.3f}"
    )
    print(
        f"{'control lateness p99 (ms)':28s}{run['lateness_p99_ms']:10.3f}"
        f"{peer.get('p99_ms', math.nan):12.3f}{'<= 2':>8s}"
    )
    print(
        f"{'event-loop lag p99 (ms)':28s}{run['lag_p99_ms']:10.3f}"
        f"{peer.get('lag_p99_ms', math.nan):12.3f}{'<= 5':>8s}"
    )
    print(f"control lateness max {run['lateness_max_ms']:.1f} ms, overruns {run['overruns']}")
    if run.get("goal_refused"):
        print(f"the goal was refused: {run['goal_refused']}")
    print(
        "worst ticks (s into the run: ms late): "
        + ", ".join(f"{t:.1f}: {ms:.1f}" for t, ms in run["worst_ticks"])
    )
    print(
        f"ticks {run['ticks']}, SLAM updates {run['slam_updates']}, plans {run['plans']}, "
        f"moved {run['moved_m']:.2f} m, final mode {run['final_mode']}"
    )
    fpga = run["fpga"]
    print(
        f"FPGA: {fpga['exchanges']} exchanges, {fpga['lost_frames']} lost, "
        f"{fpga['crc_errors']} CRC errors, {fpga['usb_errors']} USB errors"
    )
    print(
        f"simulation kept up: max {run['sim_max_behind_s'] * 1e3:.0f} ms behind the wall clock "
        f"({run['sim_time_s']:.1f} s simulated)"
    )
    tabs = run["tabs"]
    print(
        f"measured window {run['window_s']:.1f} s with {run['browsers']} dashboard tab(s): "
        f"this process {run['cpu_percent']:.1f}% of one core, control lateness p99 "
        f"{run['window_lateness_p99_ms']:.2f} ms, max {run['window_lateness_max_ms']:.1f} ms"
    )
    if tabs:
        rates = ", ".join(
            f"{b / 1e3:.1f} kB/s ({m:.1f} msg/s)"
            for b, m in zip(tabs["bytes_per_s"], tabs["messages_per_s"], strict=True)
        )
        print(f"  each tab received: {rates}; links up at the end: {tabs['up']}")
    inside = " (pybullet and the rig inside)" if args.sim == "thread" else ""
    print(f"peak RSS of this process{inside}: {run['peak_rss_mb']:.0f} MB")
    print(f"CPU of this process: {run['cpu_pct']:.1f} % of one core")
    minutes = run["minutes"]
    if len(minutes) >= 2:
        p99 = [m["p99_ms"] for m in minutes]
        worst = int(np.argmax(p99))
        print(
            f"per minute ({len(minutes)}): control lateness p99 median {np.median(p99):.2f} ms, "
            f"worst {p99[worst]:.2f} ms (minute {worst + 1}); RSS after minute 1 "
            f"{minutes[0]['rss_mb']:.0f} MB, at the end {minutes[-1]['rss_mb']:.0f} MB, "
            f"max {max(m['rss_mb'] for m in minutes):.0f} MB"
        )
    if run["explore"] is not None:
        ex = run["explore"]
        print(
            f"exploration: {ex['frontiers_chosen']} frontiers chosen, "
            f"{'done' if ex['done'] else 'still exploring'}, {ex['known_m2']:.1f} m² known"
        )
    rec = run["recorder"]
    if rec is not None:
        print(
            f"recorder: {rec['bytes_per_min'] / 1e6:.1f} MB per minute in {rec['files']} "
            f"file(s), {rec['written']} messages written, {rec['dropped']} dropped"
            + (f", FAILED: {rec['failed']}" if rec["failed"] else "")
        )


def _print_recorder_cost(runs: list[dict[str, Any]]) -> None:
    """The recorder on beside off: every run's figure, then the medians."""
    on = [r for r in runs if r["recording"]]
    off = [r for r in runs if not r["recording"]]
    print("the flight recorder's cost (each run's figure; median):")
    print(f"  {'':28s}{'recorder on':>24s}{'recorder off':>24s}")
    for label, key in (
        ("control lateness p50 (ms)", "lateness_p50_ms"),
        ("control lateness p99 (ms)", "lateness_p99_ms"),
        ("event-loop lag p99 (ms)", "lag_p99_ms"),
        ("CPU (% of one core)", "cpu_pct"),
    ):
        cells = []
        for group in (on, off):
            values = [r[key] for r in group]
            cells.append(" ".join(f"{v:.2f}" for v in values) + f"; {np.median(values):.2f}")
        print(f"  {label:28s}{cells[0]:>24s}{cells[1]:>24s}")
    per_min = [r["recorder"]["bytes_per_min"] / 1e6 for r in on if r["recorder"]]
    dropped = [r["recorder"]["dropped"] for r in on if r["recorder"]]
    print(f"  disk: {' '.join(f'{v:.1f}' for v in per_min)} MB per minute; dropped {dropped}")


def _print_flood(calm: dict[str, Any], flooded: dict[str, Any]) -> None:
    """The control loop, an observer's telemetry and e-stop latency without and with the flood."""
    flood = flooded.get("flood") or {}
    print(
        f"ping flood from one authenticated client: {flood.get('sent_per_s', math.nan):.0f} "
        f"messages/s sent, {flood.get('replies_per_s', math.nan):.0f} replies/s"
    )
    print(f"{'':30s}{'no flood':>10s}{'flood':>10s}{'goal':>8s}")
    rows = (
        ("control lateness p50 (ms)", "lateness_p50_ms", ""),
        ("control lateness p99 (ms)", "lateness_p99_ms", "<= 2"),
        ("control lateness max (ms)", "lateness_max_ms", ""),
        ("event-loop lag p99 (ms)", "lag_p99_ms", "<= 5"),
        ("observer pose rate (Hz)", "watcher_pose_hz", "20"),
    )
    for label, key, goal in rows:
        print(f"{label:30s}{calm[key]:10.3f}{flooded[key]:10.3f}{goal:>8s}")
    for label, run in (("no flood", calm), ("flood", flooded)):
        for what, key in (("the FPGA driver", "estop_to_driver_ms"), ("its answer", "estop_ms")):
            ms = run[key]
            print(
                f"e-stop arrival to {what} ({label}, {len(ms)} e-stops, ms): "
                + ", ".join(f"{m:.2f}" for m in ms)
            )


def _print_spread(runs: list[dict[str, Any]]) -> None:
    """One line per figure: every run's value, ours beside the peer's."""

    def row(label: str, ours: str, peer: str) -> None:
        mine = " ".join(f"{r[ours]:.2f}" for r in runs)
        theirs = " ".join(f"{r['peer'].get(peer, math.nan):.2f}" for r in runs)
        print(f"  {label:26s} ours {mine}   bare loop {theirs}")

    print(f"over {len(runs)} runs (ms):")
    row("control lateness p50", "lateness_p50_ms", "p50_ms")
    row("control lateness p99", "lateness_p99_ms", "p99_ms")
    row("event-loop lag p99", "lag_p99_ms", "lag_p99_ms")


if __name__ == "__main__":
    sys.exit(main())
