"""Mailbox: the newest item wins when full, get waits (with or without a timeout) and returns
at once when an item is queued."""

from __future__ import annotations

import asyncio

import pytest

from onboard.drivers.mailbox import Mailbox


async def test_full_box_drops_the_oldest_and_counts_it() -> None:
    box: Mailbox[int] = Mailbox(2)
    for i in range(5):
        box.put(i)
    assert box.overwritten == 3 and box.latest == 4 and box.qsize() == 2
    assert await box.get() == 3
    assert await box.get(timeout_s=0.0) == 4
    assert box.delivered == 2 and box.get_nowait() is None


async def test_get_waits_for_a_put() -> None:
    box: Mailbox[str] = Mailbox()
    waiter = asyncio.create_task(box.get())
    timed = asyncio.create_task(box.get(timeout_s=5.0))
    await asyncio.sleep(0)
    assert not waiter.done() and not timed.done()
    box.put("a")
    assert await waiter == "a"
    box.put("b")
    assert await timed == "b"
    assert box.delivered == 2


async def test_get_times_out_on_an_empty_box() -> None:
    box: Mailbox[int] = Mailbox()
    with pytest.raises(TimeoutError):
        await box.get(timeout_s=0.01)
    box.put(7)
    assert await box.get(timeout_s=0.01) == 7


def test_capacity_must_be_positive() -> None:
    with pytest.raises(ValueError):
        Mailbox(0)
