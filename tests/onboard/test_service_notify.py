"""sd_notify from the running service: READY once, WATCHDOG only while the control loop keeps
its deadline, STOPPING on shutdown (DESIGN §10), read from a notify socket the test binds."""

from __future__ import annotations

import asyncio
import itertools
import os
import selectors
import sys
from pathlib import Path

import pytest

from onboard.aio import PreciseEpollSelector
from onboard.config import ConfigError, OnboardConfig, config_from_mapping
from onboard.service import new_event_loop
from tests.onboard.test_service_harness import Harness, run_service


def test_watchdog_only_while_the_control_loop_ticks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("WATCHDOG_USEC", "1000000")  # systemd's WatchdogSec=1s: ping every 0.5 s
    monkeypatch.setenv("WATCHDOG_PID", str(os.getpid()))
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        await h.until(lambda: len(h.notified("WATCHDOG=1")) >= 6, 6.0, "healthy pings")
        # the control loop dies (as if hung) while everything else runs on
        control = next(task for task in asyncio.all_tasks() if task.get_name() == "control")
        control.cancel()
        t["hung"] = h.now()
        await asyncio.sleep(3.0)
        t["end"] = h.now()

    h = run_service(tmp_path, scenario)
    ready = h.notified("READY=1")
    assert len(ready) == 1
    pings = [t_s for t_s, _ in h.notified("WATCHDOG=1")]
    assert pings[0] >= ready[0][0], "no WATCHDOG before READY"
    healthy = [p for p in pings if p <= t["hung"]]
    gaps = [b - a for a, b in itertools.pairwise(healthy)]
    assert all(0.45 <= g <= 0.65 for g in gaps), gaps
    # the supervisor kept running but never vouched for the dead loop again, and the FPGA's
    # own watchdog stopped the joints once no targets came
    assert [p for p in pings if p > t["hung"] + 0.15] == []
    assert all(s.fpga_holding for s in h.samples_between(t["hung"] + 0.5, t["end"]))
    stopping = h.notified("STOPPING=1")
    assert len(stopping) == 1 and stopping[0][0] >= t["end"]


def test_no_watchdog_pings_unless_systemd_asks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.delenv("WATCHDOG_USEC", raising=False)

    async def scenario(h: Harness) -> None:
        await h.until(lambda: bool(h.notified("READY=1")), 5.0, "READY=1")
        await asyncio.sleep(1.5)

    h = run_service(tmp_path, scenario)
    assert h.notified("WATCHDOG=1") == []
    assert len(h.notified("READY=1")) == 1 and len(h.notified("STOPPING=1")) == 1


def test_the_thread_switch_interval_is_the_configured_one_while_running_and_restored(
    tmp_path: Path,
) -> None:
    seen: dict[str, float] = {}
    before = sys.getswitchinterval()

    async def scenario(h: Harness) -> None:
        await h.until(lambda: bool(h.notified("READY=1")), 5.0, "READY=1")
        seen["running"] = sys.getswitchinterval()

    run_service(tmp_path, scenario)
    expected = OnboardConfig().service.gil_switch_interval_ms / 1000.0
    assert seen["running"] == pytest.approx(expected)
    assert expected != pytest.approx(before)  # the test would not see a change otherwise
    assert sys.getswitchinterval() == pytest.approx(before)


@pytest.mark.parametrize("name", ["select", "poll", "epoll"])
def test_the_service_loop_uses_the_configured_selector(name: str) -> None:
    loop = new_event_loop(name)
    try:
        selector = loop._selector  # type: ignore[attr-defined]
        expected = {
            "select": selectors.SelectSelector,
            "poll": selectors.PollSelector,
            "epoll": PreciseEpollSelector,
        }[name]
        assert type(selector) is expected
        assert loop.run_until_complete(asyncio.sleep(0.001, result="ran")) == "ran"
    finally:
        loop.close()


def test_an_unknown_selector_is_refused_by_the_config_and_by_the_loop_factory() -> None:
    with pytest.raises(ConfigError, match="event_loop_selector"):
        config_from_mapping({"service": {"event_loop_selector": "kqueue"}}, env={})
    with pytest.raises(ValueError, match="kqueue"):
        new_event_loop("kqueue")
