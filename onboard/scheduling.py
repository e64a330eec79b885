"""Real-time scheduling for the control loop's thread; every worker thread kept at normal.

Why: the 50 Hz control loop, the drivers' reads and the head stabiliser all run on the event
loop's thread, and on the robot's 2-core computer that thread shares the cores with the SLAM
and planning workers, the FPGA's USB thread and every other process. Under Linux's normal
scheduler (SCHED_OTHER) a timer that fires while both cores are busy waits its turn behind
them: ``bench/service.py`` measured control-loop lateness p99 of 1.4–3.5 ms that way. With
the loop's thread at SCHED_FIFO the kernel runs it the moment its timer fires: 0.35–1.90 ms
p99 over twelve runs of the same benchmark (README.md, component figures).

Only the event loop's thread is raised. A Linux thread inherits the policy of the thread that
creates it, and the service's worker pools create their threads from the loop's thread, so
every pool of the service starts its threads with :func:`normal_scheduling`: a SLAM worker
matching a scan for 30 ms at real-time priority would hold a core against every normal
process on the machine.

A priority the kernel refuses (an unprivileged user without ``LimitRTPRIO``, a cgroup with no
real-time budget, a system without SCHED_FIFO) is not an error: the service runs at normal
priority and says why, in its log and in systemd's STATUS.

The garbage collector is the other thing that holds the loop's thread off. Its full
collections (generation 2) walk every object the process holds, with the interpreter lock
held throughout. A started service holds about 80,000 objects (modules, functions, pydantic
models), and one full collection took 90-109 ms on the development machine: a control tick was
that late, once or twice an hour (``bench/service.py``; 42-167 ms near 730 s in each 21-31
minute exploration). :func:`freeze_heap` moves what exists at start-up into the collector's
permanent generation (``gc.freeze``, meant for this), so a full collection walks only what the
run created since (2,400 objects in 90 s): 0.4 ms.
"""

from __future__ import annotations

import gc
import logging
import os
from collections.abc import Callable
from dataclasses import dataclass

log = logging.getLogger("onboard.scheduling")


@dataclass(frozen=True)
class Scheduling:
    """What the control loop's thread runs at: ``policy`` "fifo" (with ``priority``) or
    "normal"; ``refused`` says why a requested real-time priority was not granted."""

    policy: str
    priority: int = 0
    refused: str = ""

    def describe(self) -> str:
        if self.policy == "fifo":
            return f"SCHED_FIFO {self.priority}"
        return f"normal priority ({self.refused})" if self.refused else "normal priority"


def _supported() -> bool:
    return all(hasattr(os, name) for name in ("sched_setscheduler", "SCHED_FIFO", "SCHED_OTHER"))


def enter_realtime(priority: int | None) -> tuple[Scheduling, Callable[[], None]]:
    """Run the calling thread at SCHED_FIFO ``priority`` (1–99; None: leave it as it is).

    Returns what the thread got and a function that puts the thread's previous policy back
    (call it from the same thread). Never raises for a refusal: see the module docstring.
    """
    if priority is None:
        return Scheduling("normal"), _nothing
    if not _supported():
        return _refused(priority, "SCHED_FIFO is not available on this system"), _nothing
    try:
        old_policy = os.sched_getscheduler(0)
        old_param = os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        hint = " (raise LimitRTPRIO= in the unit)" if isinstance(exc, PermissionError) else ""
        return _refused(priority, f"{exc.strerror or exc}{hint}"), _nothing

    def restore() -> None:
        try:
            os.sched_setscheduler(0, old_policy, old_param)
        except OSError as exc:  # lowering is always allowed; a vanished thread is not ours
            log.warning("could not restore the loop thread's scheduling: %s", exc)

    return Scheduling("fifo", priority), restore


def normal_scheduling() -> None:
    """Put the calling thread at normal priority if it inherited a real-time one: the
    initializer of every worker pool the service creates. Never raises (a pool whose
    initializer raises is broken for good)."""
    if not _supported():
        return
    try:
        if os.sched_getscheduler(0) != os.SCHED_OTHER:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError as exc:
        log.warning("a worker thread kept its inherited scheduling: %s", exc)


def freeze_heap(enabled: bool = True) -> Callable[[], None]:
    """Collect, then move every object alive now into the garbage collector's permanent
    generation (``gc.freeze``), so later full collections do not walk them; returns what puts
    them back (``gc.unfreeze``), for when the service stops (its objects may be garbage then,
    and a process that starts another service must not keep them for good). Does nothing
    when not ``enabled``."""
    if not enabled:
        return _nothing
    gc.collect()
    gc.freeze()
    log.info("garbage collector: %d start-up objects frozen", gc.get_freeze_count())
    return gc.unfreeze


def _refused(priority: int, why: str) -> Scheduling:
    log.warning("control loop at normal priority: SCHED_FIFO %d refused: %s", priority, why)
    return Scheduling("normal", 0, f"SCHED_FIFO {priority} refused: {why}")


def _nothing() -> None:
    return None
