"""An asyncio event loop whose clock is simulated time (DESIGN §4).

``SimEventLoop`` is an ordinary ``asyncio.SelectorEventLoop`` over a ``selectors.PollSelector``
whose ``time()`` is simulated seconds. Sockets, ptys, transports, websockets, serial ports and
executors work unchanged; only the clock differs. Each loop iteration the selector's
``select(timeout)`` does, in order:

1. poll the real file descriptors with timeout 0; if anything is ready (or the loop has ready
   callbacks) return it at once, without moving the clock;
2. if an executor job (any future made by ``run_in_executor``, whichever executor: the default
   one, ``asyncio.to_thread`` and executors passed explicitly) has not been delivered, wait
   until every job has returned, then hand the results to their awaiting futures in
   submission order: **simulated time stands still while a job computes**, and neither a
   job's speed nor the order in which jobs finish changes what the program sees;
3. otherwise move the clock to the earlier of the next timer and the attached simulation's next
   event (``SimClockSource.next_event_time()``, e.g. a physics step); if the simulation's event
   is due there, run it (``advance_to``) **before** the due timers run, so a tick scheduled at
   the same instant as a physics step sees the step's data; then poll the real fds again.

Inline jobs (the default unless ``realtime``): a job runs at once, in the loop's thread, when
it is submitted (in a fresh ``contextvars.Context`` and with no running loop, as in a worker
thread); its result still waits for the next quiescent point. What the program sees is what
it sees with threads that finish at once, so results are the same, minus a thread hand-off
per job (two context switches, costly on a loaded machine). A job must therefore not wait
for the loop (e.g. ``run_coroutine_threadsafe(...).result()``); pass ``inline_jobs=False`` for
such programs: jobs then run in their executors' threads and the loop blocks on the real
selector, in short slices, until they return.

Jobs that wait in simulated time: a job can call ``job_clock()`` (``None`` outside a job of a
``SimEventLoop``) for the simulated instant it runs at (``now_s()``) and ``wait(seconds)`` to
take that much simulated time, as a blocking call in a worker thread does (the emulated USB
backend's read that finds nothing waits out its timeout so). The job still returns at once
in wall time; its result reaches the program ``waited`` simulated seconds after the job
started, while the simulation and the other tasks run on, and every other job is delivered
as before.

Why PollSelector: epoll sometimes misses pty data written just before a zero-timeout poll;
``poll`` runs the tty's buffer flush, so data a simulated device wrote is always seen in the same
iteration (measured, DESIGN §4).

Determinism: in the default mode the loop never reads the wall clock, so two runs of the same
program with the same seeds give bit-identical results, whatever the machine load. Work in
threads that do not go through ``run_in_executor`` is invisible to the loop and breaks this.

Same-instant timers: timers due at the same simulated instant run in the order of asyncio's
timer heap, which is *not* always the order they were scheduled in. Schedule periodic ticks
as ``t0 + k * period`` with ``loop.call_at`` / ``sleep_until``-style arithmetic rather than
chained relative sleeps, and do not rely on the order of two timers due at the same instant.

Real-time mode (``realtime=True``): the clock is paced to the wall clock (the loop sleeps in the
real selector until wall time catches up with the next event; ``speed`` > 1 runs faster than
real time), for interactive use with a host client outside the simulation. If the simulation
cannot keep up, it runs as fast as it can and the lag is capped at ``max_lag_s`` (it never
bursts to catch up). Real-time mode is not deterministic. A websockets peer outside the
simulation needs ``ping_interval=None`` (or large values) and long open/close timeouts.

Shutdown: ``shutdown_default_executor`` (called by ``asyncio.run``/``Runner`` before closing)
first detaches the simulation; otherwise the loop would step physics as fast as it could while
the executor's shutdown thread (not an executor job) is joined.

Use::

    result = simloop.run(main(), source=rig)              # like asyncio.run

    with asyncio.Runner(loop_factory=lambda: simloop.SimEventLoop(rig)) as runner:
        runner.run(main())

    simloop.current_sim_loop()        # inside a coroutine: the running SimEventLoop (or error)

With pytest (pytest-asyncio 1.x, ``asyncio_mode = "auto"``), three ways work:

* plain test functions calling ``simloop.run(coro())`` (what tests/simbackend uses: no plugin
  machinery, nothing deprecated);
* pytest-asyncio 1.5 (installed here): a ``pytest_asyncio_loop_factories(config, item)`` hook
  in a ``conftest.py`` returning ``{"sim": SimEventLoop}`` for the items that want it (the
  hook is ``firstresult`` and must return a non-empty mapping for *every* async item, e.g.
  ``{"asyncio": asyncio.new_event_loop}`` for the others); a test can also choose with
  ``@pytest.mark.asyncio(loop_factories=["sim"])``; attach the rig inside the test with
  ``simloop.current_sim_loop().attach(rig)``;
* overriding the ``event_loop_policy`` fixture to return ``SimEventLoopPolicy()`` still works
  in pytest-asyncio 1.x but emits a ``PytestDeprecationWarning``.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextvars
import heapq
import math
import selectors
import threading
import time
from collections.abc import Callable, Coroutine
from typing import Any, Protocol, TypeVar, runtime_checkable

__all__ = [
    "JobClock",
    "SimClockSource",
    "SimEventLoop",
    "SimEventLoopPolicy",
    "current_sim_loop",
    "job_clock",
    "run",
]

T = TypeVar("T")

# Real-time slice (s) while waiting for executor jobs; the job's completion wakes the loop
# earlier through the self-pipe, so this only bounds how often the loop re-checks.
_JOB_WAIT_SLICE_S = 0.05


class JobClock:
    """Simulated time as one executor job sees it (see the module docstring)."""

    __slots__ = ("_start_s", "waited_s")

    def __init__(self, start_s: float) -> None:
        self._start_s = start_s
        self.waited_s = 0.0

    def now_s(self) -> float:
        """The simulated instant (s) the job has reached: its start plus what it waited."""
        return self._start_s + self.waited_s

    def wait(self, seconds: float) -> None:
        """Take ``seconds`` of simulated time (the result reaches the program that much later)."""
        if seconds > 0.0:
            self.waited_s += seconds


_job_state = threading.local()


def job_clock() -> JobClock | None:
    """The clock of the executor job running in this thread, or None outside a job of a
    ``SimEventLoop``."""
    clock: JobClock | None = getattr(_job_state, "clock", None)
    return clock


def _clocked(clock: JobClock, func: Callable[..., T]) -> Callable[..., T]:
    def job(*args: Any) -> T:
        previous = getattr(_job_state, "clock", None)
        _job_state.clock = clock
        try:
            return func(*args)
        finally:
            _job_state.clock = previous

    return job


@runtime_checkable
class SimClockSource(Protocol):
    """A simulation driven by the loop's clock (the rig: physics steps plus device work).

    ``next_event_time()`` is the simulated time (s) of the next thing the simulation must do,
    ``math.inf`` if nothing; ``advance_to(t)`` performs every event due at or before ``t``
    (simulated seconds) and must leave ``next_event_time() > t``.
    """

    def next_event_time(self) -> float: ...

    def advance_to(self, time_s: float) -> None: ...


class _SimSelector(selectors.PollSelector):
    """A PollSelector whose ``select`` moves the owning loop's simulated clock."""

    def __init__(self) -> None:
        super().__init__()
        self.loop: SimEventLoop | None = None

    def select(self, timeout: float | None = None) -> list[tuple[selectors.SelectorKey, int]]:
        ready = super().select(0)
        loop = self.loop
        if ready or timeout == 0 or loop is None:
            return ready
        return loop._wait_or_advance(timeout, super().select)


class SimEventLoop(asyncio.SelectorEventLoop):
    """An asyncio loop whose ``time()`` is simulated seconds (see the module docstring).

    ``source`` is the simulation to drive (attach or swap it later with ``attach``);
    ``start_time_s`` the initial clock (s); ``realtime`` paces the clock to the wall clock at
    ``speed`` simulated seconds per wall second; ``max_lag_s`` caps how far (wall s) the
    simulation may fall behind in real-time mode before it stops trying to catch up;
    ``inline_jobs`` runs executor jobs in the loop's thread (default: ``not realtime``).
    """

    def __init__(
        self,
        source: SimClockSource | None = None,
        *,
        start_time_s: float = 0.0,
        realtime: bool = False,
        speed: float = 1.0,
        max_lag_s: float = 0.25,
        inline_jobs: bool | None = None,
    ) -> None:
        selector = _SimSelector()
        super().__init__(selector)
        selector.loop = self
        self._sim_time_s = 0.0
        self._source: SimClockSource | None = None
        # (inner, outer, clock) per executor job in submission order; see run_in_executor
        self._jobs: list[tuple[asyncio.Future[Any], asyncio.Future[Any], JobClock]] = []
        try:
            if not math.isfinite(start_time_s):
                raise ValueError(f"start_time_s must be finite, got {start_time_s!r}")
            if not (math.isfinite(speed) and speed > 0.0):
                raise ValueError(f"speed must be a positive number, got {speed!r}")
            if not (math.isfinite(max_lag_s) and max_lag_s >= 0.0):
                raise ValueError(f"max_lag_s must be >= 0, got {max_lag_s!r}")
            if source is not None and not isinstance(source, SimClockSource):
                raise TypeError(
                    f"source must have next_event_time() and advance_to(t), got {type(source)!r}"
                )
        except (ValueError, TypeError):
            self.close()
            raise
        self._sim_time_s = float(start_time_s)
        self._realtime = realtime
        self._inline_jobs = (not realtime) if inline_jobs is None else bool(inline_jobs)
        self._speed = float(speed)
        self._max_lag_s = float(max_lag_s)
        self._wall_origin_s = time.monotonic()
        self._sim_origin_s = self._sim_time_s
        if source is not None:
            self.attach(source)

    # -- clock -------------------------------------------------------------------------------

    def time(self) -> float:
        """Simulated seconds."""
        return self._sim_time_s

    @property
    def realtime(self) -> bool:
        return self._realtime

    @property
    def inline_jobs(self) -> bool:
        """True if executor jobs run in the loop's thread (see the module docstring)."""
        return self._inline_jobs

    @property
    def source(self) -> SimClockSource | None:
        """The attached simulation, or None."""
        return self._source

    def attach(self, source: SimClockSource) -> None:
        """Drive ``source`` from this loop's clock from now on (replaces any previous one)."""
        if not isinstance(source, SimClockSource):
            raise TypeError(
                f"source must have next_event_time() and advance_to(t), got {type(source)!r}"
            )
        self._source = source
        self._resync_wall()

    def detach(self) -> SimClockSource | None:
        """Stop driving the simulation; timers keep running in simulated time. Returns it."""
        source, self._source = self._source, None
        return source

    @property
    def jobs_in_flight(self) -> bool:
        """True while an executor job started with ``run_in_executor`` has not returned."""
        return any(not inner.done() for inner, _, _ in self._jobs)

    # -- executor jobs -----------------------------------------------------------------------

    def run_in_executor(  # type: ignore[override]
        self,
        executor: concurrent.futures.Executor | None,
        func: Callable[..., T],
        *args: Any,
    ) -> asyncio.Future[T]:
        """As asyncio's, but simulated time stands still while the job runs.

        The returned future is resolved only at a quiescent point of the loop (no callback
        ready, no fd ready) once *every* job in flight has returned, and results are delivered
        in submission order: how long a thread takes, or which of two threads finishes first,
        cannot change what the program sees. Cancelling the returned future does not stop the
        job (a thread cannot be stopped; a queued job still runs): its result is dropped.
        With ``inline_jobs`` the job has already run when this returns (``executor`` is then
        not used, but the default executor must not have been shut down). A job that waited
        in simulated time (``job_clock().wait``) is delivered that much later.
        """
        clock = JobClock(self._sim_time_s)
        job = _clocked(clock, func)
        inner = (
            self._run_inline(executor, job, *args)
            if self._inline_jobs
            else super().run_in_executor(executor, job, *args)
        )
        outer: asyncio.Future[T] = self.create_future()
        self._jobs.append((inner, outer, clock))
        return outer

    def _run_inline(
        self,
        executor: concurrent.futures.Executor | None,
        func: Callable[..., T],
        *args: Any,
    ) -> asyncio.Future[T]:
        """Run ``func(*args)`` now, as a worker thread would: fresh context, no running loop."""
        self._check_closed()  # type: ignore[attr-defined]
        if executor is None:
            self._check_default_executor()  # type: ignore[attr-defined]
        done: asyncio.Future[T] = self.create_future()
        running = asyncio.events._get_running_loop()
        asyncio.events._set_running_loop(None)
        try:
            result = contextvars.Context().run(func, *args)
        except StopIteration as exc:  # a future cannot hold it (as asyncio's wrap_future)
            done.set_exception(RuntimeError(f"executor job raised {exc!r}"))
        except Exception as exc:
            done.set_exception(exc)
        else:
            done.set_result(result)
        finally:
            asyncio.events._set_running_loop(running)
        return done

    def _deliver_jobs(self) -> None:
        jobs, self._jobs = self._jobs, []
        for inner, outer, clock in jobs:
            if clock.waited_s > 0.0 and not inner.cancelled():
                self.call_at(clock.now_s(), self._deliver_job, inner, outer)
            else:
                self._deliver_job(inner, outer)

    @staticmethod
    def _deliver_job(inner: asyncio.Future[Any], outer: asyncio.Future[Any]) -> None:
        if inner.cancelled():  # the executor dropped it (shutdown with cancel_futures)
            if not outer.done():
                outer.cancel()
            return
        exc = inner.exception()  # always retrieve it, even when nobody waits any more
        if outer.done():
            return
        if exc is not None:
            outer.set_exception(exc)
        else:
            outer.set_result(inner.result())

    async def shutdown_default_executor(self, *args: Any) -> None:
        """Detach the simulation, then shut the default executor down."""
        self.detach()
        await super().shutdown_default_executor(*args)

    # -- the selector's decision -------------------------------------------------------------

    def _next_timer_time(self) -> float:
        scheduled: list[asyncio.TimerHandle] = self._scheduled  # type: ignore[attr-defined]
        while scheduled and scheduled[0].cancelled():
            # Mirrors _run_once's own clean-up; keeps the heap head a live timer.
            handle = heapq.heappop(scheduled)
            handle._scheduled = False  # type: ignore[attr-defined]
            self._timer_cancelled_count -= 1  # type: ignore[attr-defined]
        return scheduled[0].when() if scheduled else math.inf

    def _wait_or_advance(
        self,
        timeout: float | None,
        real_select: Callable[[float | None], list[tuple[selectors.SelectorKey, int]]],
    ) -> list[tuple[selectors.SelectorKey, int]]:
        """Called by the selector when nothing is ready: wait for a job, or move the clock."""
        if self._jobs:
            if self.jobs_in_flight:
                return real_select(_JOB_WAIT_SLICE_S)
            self._deliver_jobs()
            return []
        source = self._source
        sim_next = source.next_event_time() if source is not None else math.inf
        target = min(self._next_timer_time(), sim_next)
        if target == math.inf:
            # Nothing will ever happen but real I/O (or a call_soon_threadsafe).
            return real_select(timeout)
        target = max(target, self._sim_time_s)
        if self._realtime:
            ready = self._pace_to(target, real_select)
            if ready:
                return ready
        self._sim_time_s = target
        if source is not None and sim_next <= target:
            source.advance_to(target)
            after = source.next_event_time()
            if not after > target:
                raise RuntimeError(
                    f"simulation source {source!r} did not advance past t={target!r} s "
                    f"(next_event_time() = {after!r})"
                )
        return real_select(0)

    def _resync_wall(self) -> None:
        self._wall_origin_s = time.monotonic()
        self._sim_origin_s = self._sim_time_s

    def _pace_to(
        self,
        target_s: float,
        real_select: Callable[[float | None], list[tuple[selectors.SelectorKey, int]]],
    ) -> list[tuple[selectors.SelectorKey, int]]:
        """Real-time mode: sleep in the real selector until wall time reaches ``target_s``.

        Returns ready events if real I/O arrived first (the clock is then moved to the wall
        clock's simulated equivalent, never past ``target_s``), else an empty list.
        """
        while True:
            wall_now = time.monotonic()
            wall_target = self._wall_origin_s + (target_s - self._sim_origin_s) / self._speed
            lag_s = wall_now - wall_target
            if lag_s >= 0.0:
                if lag_s > self._max_lag_s:
                    # Too slow to keep up: give the lag up instead of bursting later.
                    self._wall_origin_s += lag_s - self._max_lag_s
                return []
            ready = real_select(-lag_s)
            if ready:
                wall_equiv = self._sim_origin_s + (time.monotonic() - self._wall_origin_s) * (
                    self._speed
                )
                self._sim_time_s = max(self._sim_time_s, min(target_s, wall_equiv))
                return ready


class SimEventLoopPolicy(asyncio.DefaultEventLoopPolicy):
    """An event-loop policy whose new loops are ``SimEventLoop`` s (no simulation attached)."""

    def new_event_loop(self) -> SimEventLoop:
        return SimEventLoop()


def current_sim_loop() -> SimEventLoop:
    """The running loop, which must be a ``SimEventLoop`` (call from a coroutine)."""
    loop = asyncio.get_running_loop()
    if not isinstance(loop, SimEventLoop):
        raise RuntimeError(f"the running event loop is a {type(loop).__name__}, not a SimEventLoop")
    return loop


def run(
    main: Coroutine[Any, Any, T],
    *,
    source: SimClockSource | None = None,
    start_time_s: float = 0.0,
    realtime: bool = False,
    speed: float = 1.0,
    inline_jobs: bool | None = None,
    debug: bool | None = None,
    context: contextvars.Context | None = None,
) -> T:
    """Run ``main`` on a fresh ``SimEventLoop`` (like ``asyncio.run``) and close it after.

    ``source`` is attached before ``main`` starts and detached before the default executor
    shuts down; the loop's clock starts at ``start_time_s`` simulated seconds; see
    ``SimEventLoop`` for ``realtime``, ``speed`` and ``inline_jobs``.
    """

    def factory() -> SimEventLoop:
        return SimEventLoop(
            source,
            start_time_s=start_time_s,
            realtime=realtime,
            speed=speed,
            inline_jobs=inline_jobs,
        )

    with asyncio.Runner(debug=debug, loop_factory=factory) as runner:
        return runner.run(main, context=context)
