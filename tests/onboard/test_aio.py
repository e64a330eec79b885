"""onboard.aio.wait_for: a timeout that never loses the caller's cancellation (Python 3.11's
asyncio.wait_for does, in the loop iteration where the awaited future completes), and the FPGA
driver, whose USB jobs finish in its worker thread at any moment, ending when cancelled."""

from __future__ import annotations

import asyncio
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from typing import Any

import pytest

from onboard.aio import wait_for
from onboard.drivers import FpgaDriver

Waiter = Callable[[Awaitable[int], float], Awaitable[int]]


async def _cancel_as_it_completes(wait: Waiter) -> str:
    """Cancel a task in the same loop iteration as the future it waits for completes."""
    loop = asyncio.get_running_loop()
    fut: asyncio.Future[int] = loop.create_future()
    task = asyncio.create_task(wait(fut, 10.0))  # type: ignore[arg-type]
    await asyncio.sleep(0)  # the task now waits for fut
    fut.set_result(1)
    task.cancel()
    try:
        return f"returned {await task}"
    except asyncio.CancelledError:
        return "cancelled"


def test_a_cancellation_as_the_awaited_future_completes_is_not_lost() -> None:
    assert asyncio.run(_cancel_as_it_completes(wait_for)) == "cancelled"
    if sys.version_info < (3, 12):  # the window is real: the standard library's falls in it
        assert asyncio.run(_cancel_as_it_completes(asyncio.wait_for)) == "returned 1"


def test_results_pass_and_a_timeout_cancels_what_it_waited_for() -> None:
    async def main() -> tuple[int, bool]:
        assert await wait_for(asyncio.sleep(0.0, result=7), 1.0) == 7
        slow = asyncio.ensure_future(asyncio.sleep(10.0))
        with pytest.raises(TimeoutError):
            await wait_for(slow, 0.01)
        await asyncio.sleep(0)
        return await wait_for(asyncio.sleep(0.0, result=3), None), slow.cancelled()

    assert asyncio.run(main()) == (3, True)


def test_the_fpga_driver_ends_when_cancelled_as_a_usb_job_finishes() -> None:
    """The service's TaskGroup cancels the driver once (SIGTERM, or the uplink failing at
    start) and then waits for it: a driver that ran on would hang the service."""
    inside, release = threading.Event(), threading.Event()

    def slow_open() -> Any:
        inside.set()
        release.wait(5.0)
        return None  # the USB job is done; its result lands in the loop's queue

    async def main() -> bool:
        driver = FpgaDriver(backend=object())
        driver._usb_half.open = slow_open  # type: ignore[method-assign]
        task = asyncio.create_task(driver.run())
        assert await asyncio.to_thread(inside.wait, 5.0)
        release.set()
        # Block the loop on purpose: the worker finishes and queues its result, so the cancel
        # below lands in the same loop iteration as the USB job's completion.
        time.sleep(0.2)  # noqa: ASYNC251
        task.cancel()
        done, _ = await asyncio.wait([task], timeout=3.0)
        if not done:  # the old code ran on: stop it for good before failing
            task.cancel()
            await asyncio.wait([task], timeout=3.0)
        return bool(done) and task.cancelled()

    assert asyncio.run(main())
