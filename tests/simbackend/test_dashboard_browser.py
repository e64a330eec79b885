"""The dashboard in a real browser (headless Chromium, Playwright) against ``snake-sim serve``.

One simulated robot (scene "open", paced to the wall clock) serves the page; the tests log in
as an operator, check that the map canvas draws the arena's walls where the scene has them,
click a goal, watch the path appear and the robot move, e-stop it, then log in as an observer
whose click is refused, and stop and restart the server under the page. Screenshots go to
``out/browser/`` (or ``$SNAKE_TEST_ARTIFACTS``) for a person to look at.

Needs Debian's ``chromium`` (``/usr/bin/chromium``; tools/test.sh installs it when it runs as
root) and the ``playwright`` package (the ``dev`` extra); skipped with the reason otherwise.
Playwright's own browser downloads are never used. These tests wait on the wall clock for a
robot that runs in real time; they assert what happens, never how long it took.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from simbackend.scenes import load_scene

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
ROOT = Path(__file__).resolve().parents[2]
SCENE = "open"
LOAD_TOLERANT = {
    "SNAKE_ONBOARD__SERVICE__IMU_STALE_S": "1.0",
    "SNAKE_ONBOARD__SERVICE__LIDAR_STALE_S": "2.0",
    "SNAKE_ONBOARD__SERVICE__REALTIME_PRIORITY": "20",
}
"""The robot's staleness limits (0.1 s IMU, 0.5 s LiDAR) fault a real-time simulation that a
busy test machine starves for a moment, and the FPGA's 0.2 s watchdog latches when the control
loop stalls that long; the tests are about the page, so the served robot gets more patience
and, as deployed (deploy/config.example.toml), its control loop at SCHED_FIFO 20 where the
test may (as root; elsewhere the service says it was refused and runs at normal priority),
through the SNAKE_ONBOARD__* overrides ``serve`` honours."""
START_TIMEOUT_S = 90.0

sync_api = pytest.importorskip("playwright.sync_api", reason="playwright is not installed")
if not CHROMIUM.exists():
    pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)", allow_module_level=True)


def _artifacts() -> Path:
    out = Path(os.environ.get("SNAKE_TEST_ARTIFACTS", ROOT / "out")) / "browser"
    out.mkdir(parents=True, exist_ok=True)
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Served:
    port: int
    token_file: Path
    proc: subprocess.Popen[str] | None = None
    url: str = ""

    def start(self) -> None:
        env = dict(
            os.environ,
            PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
            **LOAD_TOLERANT,
        )
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "simbackend.cli",
                "serve",
                SCENE,
                "--port",
                str(self.port),
                "--token-file",
                str(self.token_file),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
            cwd=ROOT,
        )
        assert self.proc.stdout is not None
        deadline = time.monotonic() + START_TIMEOUT_S
        seen = []
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            seen.append(line)
            m = re.search(r"dashboard\s+(\S+)", line)
            if m:
                self.url = m.group(1)
                return
        self.stop()
        raise AssertionError("snake-sim serve did not start:\n" + "".join(seen[-20:]))

    def stop(self) -> None:
        proc = self.proc
        if proc is None:
            return
        self.proc = None
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)  # Ctrl-C: the service's shutdown sequence
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
        if proc.stdout is not None:
            proc.stdout.close()


@pytest.fixture(scope="module")
def served() -> Iterator[Served]:
    with tempfile.TemporaryDirectory(prefix="snake-dashboard-") as tmp:
        s = Served(port=_free_port(), token_file=Path(tmp) / "token")
        s.start()
        try:
            yield s
        finally:
            s.stop()


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    with sync_api.sync_playwright() as p, tempfile.TemporaryDirectory() as profile:
        # a fresh profile each run; Debian's chromium, never a downloaded one
        ctx = p.chromium.launch_persistent_context(
            profile,
            executable_path=str(CHROMIUM),
            args=CHROMIUM_ARGS,
            headless=True,
            viewport={"width": 1280, "height": 800},
        )
        try:
            yield ctx
        finally:
            ctx.close()


def _world_to_screen(page: Any, x: float, y: float) -> tuple[float, float]:
    sx, sy = page.evaluate("([x, y]) => window.snakeDashboard.map.worldToScreen(x, y)", [x, y])
    return float(sx), float(sy)


def _click_world(page: Any, x: float, y: float) -> None:
    """A click on the map at world (x, y): canvas coordinates plus the canvas's place."""
    sx, sy = _world_to_screen(page, x, y)
    box = page.locator("[data-testid=map]").bounding_box()
    page.mouse.click(box["x"] + sx, box["y"] + sy)


def _pixels(page: Any, points: list[tuple[float, float]]) -> list[list[int]]:
    """RGB of the map canvas at world points (m), in one call into the page."""
    return page.evaluate(
        """(pts) => {
            const m = window.snakeDashboard.map;
            const c = document.querySelector('[data-testid=map]');
            const ctx = c.getContext('2d');
            const k = c.width / c.getBoundingClientRect().width;
            return pts.map(([x, y]) => {
                const [sx, sy] = m.worldToScreen(x, y);
                const px = ctx.getImageData(Math.round(sx * k), Math.round(sy * k), 1, 1);
                return Array.from(px.data.slice(0, 3));
            });
        }""",
        [list(p) for p in points],
    )


def _dark_near(page: Any, centres: list[tuple[float, float]], radius_m: float) -> list[bool]:
    """For each world point: whether a map pixel within radius_m of it is dark (occupied)."""
    steps = 6
    offsets = [
        (radius_m * i / steps, radius_m * j / steps)
        for i in range(-steps, steps + 1)
        for j in range(-steps, steps + 1)
    ]
    pts = [(x + dx, y + dy) for x, y in centres for dx, dy in offsets]
    rgb = _pixels(page, pts)
    n = len(offsets)
    return [any(max(c) < 90 for c in rgb[k * n : (k + 1) * n]) for k in range(len(centres))]


def _login(page: Any, url: str, role: str) -> None:
    page.goto(url + ("&role=observer" if role == "observer" else ""))
    # the fragment with the token leaves the address bar at once; the form holds it
    assert "token" not in page.url
    page.select_option("[data-testid=role]", role)
    page.click("[data-testid=login]")
    page.wait_for_selector("[data-testid=link][data-state=up]", timeout=20_000)
    assert page.inner_text("#role") == role


def _wait(page: Any, js: str, timeout_s: float, arg: Any = None) -> Any:
    """wait_for_function; on a timeout, fails with what the page shows (mode, events)."""
    try:
        return page.wait_for_function(js, arg=arg, timeout=timeout_s * 1000).json_value()
    except sync_api.TimeoutError:
        shown = page.evaluate(
            """() => [document.querySelector('[data-testid=mode]').textContent,
                      document.getElementById('s-pose').textContent,
                      document.getElementById('s-loop').textContent,
                      document.getElementById('events').innerText.slice(0, 1500)]"""
        )
        page.screenshot(path=str(_artifacts() / "timeout.png"))
        raise AssertionError(f"timed out waiting for {js!r}; the page shows {shown}") from None


def test_operator_sees_the_walls_sets_a_goal_and_estops(served: Served, browser: Any) -> None:
    shots = _artifacts()
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    sent: list[str] = []
    page.on("websocket", lambda ws: ws.on("framesent", lambda payload: sent.append(str(payload))))
    _login(page, served.url, "operator")
    assert page.evaluate("sessionStorage.length") == 1  # the tab's own storage, nothing else
    assert page.evaluate("localStorage.length") == 0
    assert page.inner_text("#robot-name") == f"sim-{SCENE}"
    # the map: walls where the scene has them, free floor inside
    _wait(page, "() => { const m = window.snakeDashboard.map; return m.grid && m.pose; }", 30)
    page.wait_for_timeout(2500)  # a map update or two
    arena = load_scene(SCENE).arena
    w, h = arena.size_m
    faces = []
    for k in range(1, 8):
        f = k / 8
        faces += [(0.0, f * h), (w, f * h), (f * w, 0.0), (f * w, h)]
    dark = _dark_near(page, faces, 0.12)
    page.screenshot(path=str(shots / "operator-map.png"))
    assert sum(dark) >= 0.9 * len(faces), f"walls missing on the canvas at {faces}: {dark}"
    inside = [(1.0 + 6.0 * i / 5, 1.0 + 6.0 * j / 5) for i in range(6) for j in range(6)]
    light = [min(rgb) > 200 for rgb in _pixels(page, inside)]
    assert sum(light) >= 0.8 * len(inside), "the arena's floor is not drawn free"
    assert _dark_near(page, [(4.0, 4.0)], 0.5) == [False]

    if page.inner_text("[data-testid=mode]") == "fault":
        # a start-up transient on a busy machine (a device read late): resume, as an operator
        # does once the fault has cleared
        page.wait_for_function(
            "() => document.getElementById('s-faults').textContent === 'none'", timeout=20_000
        )
        page.click("[data-testid=resume]")
        _wait(
            page, "() => document.querySelector('[data-testid=mode]').textContent !== 'fault'", 10
        )
    start = page.evaluate(
        "[window.snakeDashboard.map.pose.x_m, window.snakeDashboard.map.pose.y_m]"
    )
    goal = (start[0] + 2.0, start[1] + 0.5)
    _click_world(page, *goal)
    path = _wait(
        page, "() => window.snakeDashboard.map.path && window.snakeDashboard.map.path.curve", 30
    )
    goals = [m for m in sent if '"set_goal"' in m]
    assert len(goals) == 1
    x_m = float(re.search(r'"x_m":\s*([-\d.]+)', goals[0]).group(1))
    y_m = float(re.search(r'"y_m":\s*([-\d.]+)', goals[0]).group(1))
    assert math.hypot(x_m - goal[0], y_m - goal[1]) < 0.05
    end = path[-1]
    assert math.hypot(end[0] - x_m, end[1] - y_m) < 0.3
    # the path is drawn: the blue of the path line at its middle
    mid = path[len(path) // 2]
    blue = _pixels(page, [(mid[0], mid[1])])[0]
    assert blue[2] > 180 and blue[0] < 100, blue
    # the robot moves
    moved = _wait(
        page,
        """([x0, y0]) => { const p = window.snakeDashboard.map.pose;
            return Math.hypot(p.x_m - x0, p.y_m - y0) > 0.04 ? [p.x_m, p.y_m] : null; }""",
        60,
        start,
    )
    assert moved
    assert page.inner_text("[data-testid=mode]") in ("tracking", "backing", "planning")
    page.screenshot(path=str(shots / "operator-moving.png"))
    # e-stop: the big button; mode says so
    page.click("[data-testid=estop]")
    _wait(page, "() => document.querySelector('[data-testid=mode]').textContent === 'estop'", 10)
    assert page.inner_text("#s-estop") == "ENGAGED"
    # the estop event and mode must not take the big button's look (class names collide)
    assert page.locator(".estop").count() == 1
    # the last scans before the stop may still be on their way through the SLAM (later on a
    # loaded machine): wait until the pose has been still for a second, then watch it hold
    _wait(
        page,
        """() => { const p = window.snakeDashboard.map.pose, now = performance.now();
            const s = window.__still;
            if (!s || Math.hypot(p.x_m - s.x, p.y_m - s.y) > 0.005) {
                window.__still = {x: p.x_m, y: p.y_m, t: now}; return false; }
            return now - s.t > 1000; }""",
        30,
    )
    held = page.evaluate("[window.snakeDashboard.map.pose.x_m, window.snakeDashboard.map.pose.y_m]")
    page.wait_for_timeout(2000)
    after = page.evaluate(
        "[window.snakeDashboard.map.pose.x_m, window.snakeDashboard.map.pose.y_m]"
    )
    assert math.hypot(after[0] - held[0], after[1] - held[1]) < 0.02  # it holds still
    page.screenshot(path=str(shots / "operator-estop.png"))
    # release, as on the robot: the e-stop's release leaves it stopped, not moving
    page.click("[data-testid=release-estop]")
    _wait(page, "() => document.querySelector('[data-testid=mode]').textContent !== 'estop'", 10)
    assert errors == []
    page.close()


def test_observer_click_is_refused_with_a_visible_message_and_it_may_estop(
    served: Served, browser: Any
) -> None:
    page = browser.new_page()
    sent: list[str] = []
    page.on("websocket", lambda ws: ws.on("framesent", lambda payload: sent.append(str(payload))))
    _login(page, served.url, "observer")
    _wait(page, "() => window.snakeDashboard.map.grid !== null", 30)
    _click_world(page, 4.0, 4.0)
    toast = page.wait_for_selector("[data-testid=toast]:not([hidden])", timeout=10_000)
    text = toast.inner_text()
    assert "refused" in text and "operator" in text, text
    assert any('"set_goal"' in m for m in sent)  # the robot said no, not the page
    page.screenshot(path=str(_artifacts() / "observer-refused.png"))
    # an observer may e-stop: the space bar
    page.keyboard.press("Space")
    _wait(page, "() => document.querySelector('[data-testid=mode]').textContent === 'estop'", 10)
    assert any('"estop"' in m for m in sent)
    page.close()


def test_link_indicator_follows_the_server(served: Served, browser: Any) -> None:
    page = browser.new_page()
    _login(page, served.url, "observer")
    served.stop()
    page.wait_for_selector("[data-testid=link][data-state=down]", timeout=15_000)
    assert page.inner_text("[data-testid=link]") == "link down"
    page.screenshot(path=str(_artifacts() / "link-down.png"))
    served.start()  # the same port and token: the page reconnects by itself
    page.wait_for_selector("[data-testid=link][data-state=up]", timeout=30_000)
    assert page.inner_text("[data-testid=link]") == "connected"
    with contextlib.suppress(Exception):
        page.screenshot(path=str(_artifacts() / "link-up-again.png"))
    page.close()
