"""onboard.scheduling: the loop's thread at SCHED_FIFO, worker threads at normal priority, a
refused priority logged rather than fatal; and the service wiring it up."""

from __future__ import annotations

import asyncio
import logging
import os
import threading
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, TypeVar

import pytest

from onboard.scheduling import Scheduling, enter_realtime, freeze_heap, normal_scheduling
from tests.onboard.test_service_harness import Harness, run_service

T = TypeVar("T")

SCHED = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no sched_setscheduler")


def in_thread(func: Callable[[], T]) -> T:
    """Run ``func`` in a thread of its own (the test's thread never changes policy)."""
    out: list[Any] = []

    def body() -> None:
        try:
            out.append(func())
        except BaseException as exc:  # handed back to the test
            out.append(exc)

    thread = threading.Thread(target=body)
    thread.start()
    thread.join(10.0)
    if isinstance(out[0], BaseException):
        raise out[0]
    result: T = out[0]
    return result


def fifo_permitted() -> bool:
    def probe() -> bool:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
        except OSError:
            return False
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        return True

    return hasattr(os, "sched_setscheduler") and in_thread(probe)


def policy() -> tuple[int, int]:
    return os.sched_getscheduler(0), os.sched_getparam(0).sched_priority


@SCHED
def test_no_priority_leaves_the_thread_as_it_is() -> None:
    def body() -> tuple[Scheduling, tuple[int, int], tuple[int, int]]:
        before = policy()
        got, restore = enter_realtime(None)
        during = policy()
        restore()
        assert policy() == before
        return got, before, during

    got, before, during = in_thread(body)
    assert got == Scheduling("normal") and got.describe() == "normal priority"
    assert during == before


@pytest.mark.skipif(not fifo_permitted(), reason="this machine refuses SCHED_FIFO")
def test_the_caller_runs_at_fifo_and_pool_workers_at_normal_priority() -> None:
    def body() -> dict[str, Any]:
        got, restore = enter_realtime(7)
        seen: dict[str, Any] = {"got": got, "loop": policy()}
        plain: list[tuple[int, int]] = []
        t = threading.Thread(target=lambda: plain.append(policy()))
        t.start()
        t.join()
        seen["inherited"] = plain[0]
        with ThreadPoolExecutor(1, initializer=normal_scheduling) as pool:
            seen["worker"] = pool.submit(policy).result()
        restore()
        seen["after"] = policy()
        return seen

    seen = in_thread(body)
    assert seen["got"] == Scheduling("fifo", 7)
    assert seen["got"].describe() == "SCHED_FIFO 7"
    assert seen["loop"] == (os.SCHED_FIFO, 7)
    # a thread the loop's thread creates inherits its policy: why the pools need the
    # initializer
    assert seen["inherited"] == (os.SCHED_FIFO, 7)
    assert seen["worker"] == (os.SCHED_OTHER, 0)
    assert seen["after"] == (os.SCHED_OTHER, 0)


@SCHED
def test_a_refused_priority_runs_at_normal_priority_and_says_why(
    monkeypatch: pytest.MonkeyPatch, caplog: pytest.LogCaptureFixture
) -> None:
    def refuse(pid: int, policy: int, param: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with caplog.at_level(logging.WARNING, logger="onboard.scheduling"):
        got, restore = in_thread(lambda: enter_realtime(20))
    restore()  # nothing to undo, and no error
    assert got.policy == "normal" and got.priority == 0
    assert "SCHED_FIFO 20 refused: Operation not permitted" in got.refused
    assert "LimitRTPRIO" in got.refused
    assert got.describe().startswith("normal priority (SCHED_FIFO 20 refused")
    assert "SCHED_FIFO 20 refused" in caplog.text


def test_a_system_without_sched_fifo_runs_at_normal_priority(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.delattr(os, "SCHED_FIFO", raising=False)
    got, _ = enter_realtime(20)
    assert got.policy == "normal"
    assert "not available" in got.refused
    normal_scheduling()  # nothing to do, and no error


@SCHED
def test_the_worker_initializer_never_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    def broken(pid: int) -> int:
        raise OSError(3, "No such process")

    monkeypatch.setattr(os, "sched_getscheduler", broken)
    with ThreadPoolExecutor(1, initializer=normal_scheduling) as pool:
        assert pool.submit(lambda: "ran").result(5.0) == "ran"  # the pool is not broken


def test_the_priority_must_be_a_real_time_one() -> None:
    from onboard.config import config_from_mapping
    from onboard.errors import ConfigError

    for bad in (0, 100, -1):
        with pytest.raises(ConfigError, match="realtime_priority"):
            config_from_mapping({"service": {"realtime_priority": bad}}, env={})
    ok = config_from_mapping({"service": {"realtime_priority": 99}}, env={})
    assert ok.service.realtime_priority == 99


def test_the_service_raises_its_loop_thread_and_keeps_its_workers_normal(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The service asks for the configured priority on its loop's thread, restores the
    thread's policy on the way out, starts every worker through ``normal_scheduling`` and
    says in STATUS that the priority was refused. (The simulated-time service runs the
    physics on its loop's thread, so the kernel is not asked for real: the test stands in.)"""
    import onboard.service

    calls: list[tuple[str, Any]] = []
    loop_thread = threading.get_ident()

    def fake_enter(priority: int | None) -> tuple[Scheduling, Callable[[], None]]:
        calls.append(("enter", (priority, threading.get_ident())))
        refused = Scheduling("normal", 0, f"SCHED_FIFO {priority} refused: test")
        return refused, lambda: calls.append(("restore", threading.get_ident()))

    monkeypatch.setattr(onboard.service, "enter_realtime", fake_enter)
    initializers: dict[str, object] = {}

    async def scenario(h: Harness) -> None:
        await h.until(lambda: bool(h.notified("READY=1")), 5.0, "READY=1")
        # In simulated time the loop runs executor jobs inline, so no worker thread starts
        # here: each pool's initializer is what a real-time loop's workers would run first.
        fpga_pool = h.service.fpga._executor
        assert fpga_pool is not None
        for name, pool in (
            ("slam", h.service._slam_pool),
            ("plan", h.service._plan_pool),
            ("fpga-usb", fpga_pool),
        ):
            initializers[name] = pool._initializer
        await asyncio.sleep(0.5)

    h = run_service(tmp_path, scenario, overrides={"service.realtime_priority": 5})
    assert calls[0] == ("enter", (5, loop_thread))
    assert calls[-1] == ("restore", loop_thread)
    assert initializers == dict.fromkeys(("slam", "plan", "fpga-usb"), normal_scheduling)
    status = " ".join(text for _, text in h.notified("READY=1"))
    assert "control loop at normal priority (SCHED_FIFO 5 refused: test)" in status


@pytest.mark.skipif(not fifo_permitted(), reason="this machine refuses SCHED_FIFO")
def test_on_a_real_loop_the_loop_thread_is_fifo_and_the_workers_are_not(tmp_path: Path) -> None:
    """The production arrangement (bench/service.py's): an ordinary event loop, the rig in
    another process; the kernel really grants the priority, and the SLAM and USB threads,
    created by the loop's thread, run at normal priority."""
    import time

    from onboard.service import OnboardService
    from simbackend.mission import MissionOptions, build_config
    from simbackend.remote import RigProcess

    token_file = tmp_path / "token"
    token_file.write_text("t" * 32 + "\n", encoding="utf-8")
    token_file.chmod(0o600)
    seen: dict[str, Any] = {}
    with RigProcess("open", seed=3) as rig:
        opts = MissionOptions(config_overrides={"service.realtime_priority": 9})
        config = build_config(rig.scene, rig, opts, tmp_path / "state", token_file)
        service = OnboardService(config, usb_backend=rig.usb_backend)

        async def main() -> None:
            task = asyncio.create_task(service.run())
            deadline = time.monotonic() + 60.0
            while time.monotonic() < deadline and not (
                service.slam_updates >= 3 and service.fpga.latest is not None
            ):
                assert not task.done(), task
                await asyncio.sleep(0.1)
            seen["loop"] = policy()
            seen["workers"] = {
                t.name.split("_")[0]: os.sched_getscheduler(t.native_id or 0)
                for t in threading.enumerate()
                if t.name.startswith(("slam", "fpga-usb"))
            }
            service.request_shutdown()
            await asyncio.wait_for(task, 30.0)
            seen["after"] = policy()

        in_thread(lambda: asyncio.run(main()))
    assert service.scheduling == Scheduling("fifo", 9)
    assert seen["loop"] == (os.SCHED_FIFO, 9)
    assert seen["workers"] == {"slam": os.SCHED_OTHER, "fpga-usb": os.SCHED_OTHER}
    assert seen["after"] == (os.SCHED_OTHER, 0)


def test_freeze_heap_takes_the_objects_alive_out_of_the_collectors_way_until_undone() -> None:
    import gc

    assert gc.get_freeze_count() == 0
    alive = [object() for _ in range(100)]  # something that exists at "start-up"
    unfreeze = freeze_heap()
    try:
        assert gc.get_freeze_count() >= len(alive)
    finally:
        unfreeze()
    assert gc.get_freeze_count() == 0
    # disabled, it leaves the collector as it is
    freeze_heap(enabled=False)()
    assert gc.get_freeze_count() == 0


def test_the_running_service_keeps_its_start_up_objects_frozen_and_thaws_them_after(
    tmp_path: Path,
) -> None:
    import gc

    frozen: list[int] = []

    async def scenario(h: Harness) -> None:
        await h.until(lambda: bool(h.notified("READY=1")), 5.0, "READY=1")
        frozen.append(gc.get_freeze_count())

    run_service(tmp_path, scenario)
    assert frozen and frozen[0] > 10_000  # the modules, functions and models of a service
    assert gc.get_freeze_count() == 0
    frozen.clear()
    (tmp_path / "off").mkdir()
    run_service(tmp_path / "off", scenario, overrides={"service.gc_freeze": False})
    assert frozen == [0]
