"""The simulated-time event loop: timers, executor freezing, pty and websocket I/O, determinism."""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextvars
import functools
import math
import os
import threading
import time
import tty

import numpy as np
import pytest
import serial_asyncio_fast
from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve

from simbackend import simloop
from simbackend.simloop import SimEventLoop, SimEventLoopPolicy

DT_S = 1.0 / 240.0


class StepCounter:
    """A fake simulation: an event every ``dt_s`` (first at ``dt_s``), each drawing a number."""

    def __init__(self, dt_s: float = DT_S, seed: int = 0) -> None:
        self.dt_s = dt_s
        self.steps = 0
        self.rng = np.random.default_rng(seed)
        self.state = 0.0
        self.step_times: list[float] = []

    def next_event_time(self) -> float:
        return (self.steps + 1) * self.dt_s

    def advance_to(self, time_s: float) -> None:
        while self.next_event_time() <= time_s:
            self.steps += 1
            self.state += float(self.rng.normal())
            self.step_times.append(time_s)


def test_sleep_and_timers_run_in_simulated_time() -> None:
    fired: list[tuple[str, float]] = []

    async def main() -> float:
        loop = asyncio.get_running_loop()
        loop.call_at(5.0, lambda: fired.append(("at5", loop.time())))
        loop.call_later(2.0, lambda: fired.append(("later2", loop.time())))
        loop.call_at(1.0, lambda: fired.append(("at1", loop.time())))
        await asyncio.sleep(3600.0)
        return loop.time()

    wall0 = time.monotonic()
    assert simloop.run(main()) == 3600.0
    assert fired == [("at1", 1.0), ("later2", 2.0), ("at5", 5.0)]
    # an hour of simulated sleeping takes no real hour (generous bound: never flaky)
    assert time.monotonic() - wall0 < 600.0


def test_start_time_and_wait_for_timeout_in_simulated_time() -> None:
    async def main() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        with pytest.raises(TimeoutError):
            await asyncio.wait_for(asyncio.Event().wait(), timeout=7.5)
        return t0, loop.time()

    assert simloop.run(main(), start_time_s=100.0) == (100.0, 107.5)


@pytest.mark.parametrize("inline_jobs", [True, False])
@pytest.mark.parametrize("executor_kind", ["default", "explicit", "to_thread"])
def test_executor_job_freezes_simulated_time(executor_kind: str, inline_jobs: bool) -> None:
    ticks: list[float] = []

    async def ticker() -> None:
        loop = asyncio.get_running_loop()
        k = 0
        while True:
            k += 1
            await asyncio.sleep(k * 0.001 - loop.time())
            ticks.append(loop.time())

    async def main() -> tuple[float, float, int, int, int]:
        loop = asyncio.get_running_loop()
        task = asyncio.create_task(ticker())
        await asyncio.sleep(0.0105)
        before, ticks_before = loop.time(), len(ticks)
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        try:
            if executor_kind == "default":
                job = loop.run_in_executor(None, time.sleep, 0.05)
            elif executor_kind == "explicit":
                job = loop.run_in_executor(pool, time.sleep, 0.05)
            else:
                job = asyncio.ensure_future(asyncio.to_thread(time.sleep, 0.05))
            # The timeout cannot expire: no simulated time passes while the thread runs.
            await asyncio.wait_for(job, timeout=0.001)
        finally:
            pool.shutdown()
        after, ticks_after = loop.time(), len(ticks)
        await asyncio.sleep(0.002)
        task.cancel()
        return before, after, ticks_before, ticks_after, len(ticks)

    before, after, n_before, n_after, n_end = simloop.run(main(), inline_jobs=inline_jobs)
    assert before == after == 0.0105
    assert n_before == n_after == 10
    assert n_end == 12


@pytest.mark.parametrize("inline_jobs", [True, False])
def test_a_job_can_wait_in_simulated_time(inline_jobs: bool) -> None:
    """job_clock().wait(s): the job's result arrives s later while timers run on; a job
    that waits not is delivered at once; outside a job there is no clock."""

    def waiting(seconds: float) -> tuple[float, float]:
        clock = simloop.job_clock()
        assert clock is not None
        start = clock.now_s()
        clock.wait(seconds)
        return start, clock.now_s()

    async def main() -> list[tuple[str, float]]:
        loop = asyncio.get_running_loop()
        seen: list[tuple[str, float]] = []
        loop.call_at(0.05, lambda: seen.append(("timer", loop.time())))
        await asyncio.sleep(0.01)
        start, end = await loop.run_in_executor(None, waiting, 0.1)
        seen.append((f"job {start:.2f}-{end:.2f}", loop.time()))
        await loop.run_in_executor(None, waiting, 0.0)
        seen.append(("no wait", loop.time()))
        return seen

    assert simloop.job_clock() is None
    seen = simloop.run(main(), inline_jobs=inline_jobs)
    assert seen == [
        ("timer", pytest.approx(0.05)),
        ("job 0.01-0.11", pytest.approx(0.11)),
        ("no wait", pytest.approx(0.11)),
    ]


def test_inline_jobs_run_like_threads_that_finish_at_once() -> None:
    """Inline jobs: in the loop's thread, in a fresh context, with no running loop; errors and
    results reach their awaiters in submission order at the next quiescent point."""
    var: contextvars.ContextVar[str] = contextvars.ContextVar("var", default="unset")

    def job(tag: str) -> tuple[str, str, bool, str]:
        try:
            asyncio.get_running_loop()
            loop_visible = True
        except RuntimeError:
            loop_visible = False
        seen = var.get()
        var.set("leaked")
        return tag, threading.current_thread().name, loop_visible, seen

    def fails() -> None:
        raise ValueError("bad job")

    async def main() -> list[object]:
        loop = asyncio.get_running_loop()
        var.set("task")
        order: list[object] = []
        first = loop.run_in_executor(None, job, "a")
        second = loop.run_in_executor(None, fails)
        third = asyncio.ensure_future(asyncio.to_thread(job, "c"))
        assert not first.done()  # delivered later, at a quiescent point, as from a thread
        order.append(await first)
        with pytest.raises(ValueError, match="bad job"):
            await second
        order.append(await third)
        order.append(var.get())
        order.append(loop.time())
        return order

    inline = simloop.run(main(), inline_jobs=True)
    assert inline[0] == ("a", threading.main_thread().name, False, "unset")
    assert inline[1] == ("c", threading.main_thread().name, False, "task")  # to_thread copies
    assert inline[2:] == ["task", 0.0]
    threaded = simloop.run(main(), inline_jobs=False)
    assert threaded[0][1] != threading.main_thread().name  # type: ignore[index]
    assert [r[::2] for r in threaded[:2]] == [r[::2] for r in inline[:2]]  # type: ignore[index]


def test_cancelled_executor_job_still_holds_the_clock() -> None:
    async def main() -> tuple[float, float]:
        loop = asyncio.get_running_loop()
        job = loop.run_in_executor(None, time.sleep, 0.05)
        await asyncio.sleep(0)
        job.cancel()
        t0 = loop.time()
        await asyncio.sleep(0.001)
        return t0, loop.time()

    loop = SimEventLoop()
    try:
        t0, t1 = loop.run_until_complete(main())
        # the sleep ended at 0.001, and only once the thread had returned
        assert (t0, t1) == (0.0, 0.001)
        assert not loop.jobs_in_flight
    finally:
        loop.run_until_complete(loop.shutdown_default_executor())
        loop.close()


def test_simulation_is_stepped_before_timers_due_at_the_same_instant() -> None:
    source = StepCounter()
    seen: list[tuple[int, int]] = []

    async def main() -> None:
        loop = asyncio.get_running_loop()
        for k in (1, 2, 24, 240):
            loop.call_at(k * DT_S, functools.partial(lambda k: seen.append((k, source.steps)), k))
        await asyncio.sleep(1.0)

    simloop.run(main(), source=source)
    assert seen == [(1, 1), (2, 2), (24, 24), (240, 240)]
    # one step per event, each at its own time: the clock stopped at every physics step
    assert source.step_times[:3] == [DT_S, 2 * DT_S, 3 * DT_S]


def test_simulation_detached_before_executor_shutdown() -> None:
    source = StepCounter()

    async def main() -> None:
        await asyncio.to_thread(time.sleep, 0.01)  # creates the default executor
        await asyncio.sleep(0.5)

    simloop.run(main(), source=source)
    assert source.steps == 120


def test_source_that_does_not_advance_is_an_error() -> None:
    class Stuck:
        def next_event_time(self) -> float:
            return 0.5

        def advance_to(self, time_s: float) -> None:
            del time_s

    async def main() -> None:
        await asyncio.sleep(1.0)

    with pytest.raises(RuntimeError, match="did not advance"):
        simloop.run(main(), source=Stuck())


def test_bad_arguments_are_rejected() -> None:
    with pytest.raises(TypeError):
        SimEventLoop(source=object())  # type: ignore[arg-type]
    for kwargs in ({"speed": 0.0}, {"start_time_s": math.nan}, {"max_lag_s": -1.0}):
        with pytest.raises(ValueError):
            SimEventLoop(**kwargs)  # type: ignore[arg-type]


def test_current_sim_loop_and_policy() -> None:
    async def inside() -> SimEventLoop:
        return simloop.current_sim_loop()

    with pytest.raises(RuntimeError, match="not a SimEventLoop"):
        asyncio.run(inside())
    assert isinstance(simloop.run(inside()), SimEventLoop)
    loop = SimEventLoopPolicy().new_event_loop()
    try:
        assert isinstance(loop, SimEventLoop)
        assert loop.time() == 0.0
    finally:
        loop.close()


def _open_raw_pty() -> tuple[int, int, str]:
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    return master, slave, os.ttyname(slave)


def test_pty_io_through_serial_asyncio_fast() -> None:
    master, slave, name = _open_raw_pty()
    written: list[float] = []
    received: list[tuple[float, bytes]] = []
    requests: list[tuple[float, bytes]] = []

    async def device() -> None:
        loop = asyncio.get_running_loop()
        for k in range(1, 11):
            await asyncio.sleep(k * 0.01 - loop.time())
            os.write(master, b"frame%02d\n" % k)
            written.append(loop.time())

    async def main() -> None:
        loop = asyncio.get_running_loop()
        loop.add_reader(master, lambda: requests.append((loop.time(), os.read(master, 64))))
        reader, writer = await serial_asyncio_fast.open_serial_connection(url=name, baudrate=115200)
        dev = asyncio.create_task(device())
        for _ in range(10):
            line = await asyncio.wait_for(reader.readline(), timeout=1.0)
            received.append((loop.time(), line))
        writer.write(b"ack\n")
        await writer.drain()
        await asyncio.sleep(0.01)
        await dev
        loop.remove_reader(master)
        writer.close()

    try:
        simloop.run(main())
    finally:
        os.close(master)
        os.close(slave)
    # each frame was read at the simulated instant it was written
    assert [t for t, _ in received] == written
    assert [line for _, line in received] == [b"frame%02d\n" % k for k in range(1, 11)]
    assert requests == [(0.1, b"ack\n")]


def test_websockets_server_and_client_in_process() -> None:
    async def echo(conn: ServerConnection) -> None:
        async for message in conn:
            await asyncio.sleep(0.25)
            await conn.send(f"{message!s}@{asyncio.get_running_loop().time():.3f}")

    async def main() -> list[str]:
        replies: list[str] = []
        async with serve(echo, "127.0.0.1", 0, ping_interval=None) as server:
            port = server.sockets[0].getsockname()[1]
            async with connect(f"ws://127.0.0.1:{port}", ping_interval=None) as ws:
                for k in range(3):
                    await ws.send(str(k))
                    replies.append(str(await asyncio.wait_for(ws.recv(), timeout=5.0)))
                    await asyncio.sleep(1.0)
        return replies

    assert simloop.run(main()) == ["0@0.250", "1@1.500", "2@2.750"]


def _program(job_wall_s: float, seed: int) -> list[tuple[float, str]]:
    """A mixed program: simulation source, executor jobs, pty I/O, websockets."""
    source = StepCounter(seed=seed)
    master, slave, name = _open_raw_pty()
    log: list[tuple[float, str]] = []

    def heavy(x: float) -> float:
        time.sleep(job_wall_s)  # wall time must not matter
        return float(np.sin(x) * 1e3)

    async def control() -> None:
        loop = asyncio.get_running_loop()
        for k in range(1, 101):
            await asyncio.sleep(k * 0.02 - loop.time())
            log.append((loop.time(), f"tick {source.steps} {source.state!r}"))
            if k % 10 == 0:
                value = await loop.run_in_executor(None, heavy, source.state)
                log.append((loop.time(), f"job {value!r}"))

    async def imu_device() -> None:
        loop = asyncio.get_running_loop()
        for k in range(1, 201):
            await asyncio.sleep(k * 0.01 - loop.time())
            os.write(master, f"{source.state:.6f}\n".encode())

    async def echo(conn: ServerConnection) -> None:
        async for message in conn:
            await conn.send(f"echo {message!s}")

    async def main() -> None:
        loop = asyncio.get_running_loop()
        reader, writer = await serial_asyncio_fast.open_serial_connection(url=name, baudrate=115200)
        async with serve(echo, "127.0.0.1", 0, ping_interval=None) as server:
            port = server.sockets[0].getsockname()[1]
            async with connect(f"ws://127.0.0.1:{port}", ping_interval=None) as ws:
                tasks = [asyncio.create_task(control()), asyncio.create_task(imu_device())]
                for _ in range(200):
                    line = await reader.readline()
                    await ws.send(line.decode().strip())
                    log.append((loop.time(), str(await ws.recv())))
                await asyncio.gather(*tasks)
        writer.close()

    try:
        simloop.run(main(), source=source)
    finally:
        os.close(master)
        os.close(slave)
    log.append((float(source.steps), repr(source.state)))
    return log


def test_two_runs_are_bit_identical() -> None:
    first = _program(job_wall_s=0.0, seed=3)
    second = _program(job_wall_s=0.02, seed=3)
    assert len(first) > 300
    assert first == second
    assert _program(job_wall_s=0.0, seed=4) != first


def test_realtime_mode_paces_to_the_wall_clock() -> None:
    source = StepCounter()

    async def main() -> float:
        loop = asyncio.get_running_loop()
        await asyncio.sleep(0.2)
        return loop.time()

    wall0 = time.monotonic()
    assert simloop.run(main(), source=source, realtime=True) == 0.2
    # a lower bound only (pacing means never faster than the wall clock): cannot flake
    assert time.monotonic() - wall0 >= 0.19
    assert source.steps == 48
