"""``snake-sim run --record FILE.mcap``: the service's flight recording plus the ground truth.

The service records as on the robot (:mod:`onboard.recorder`), into one file; beside it the
simulation writes ``/truth/pose`` (the LiDAR's true pose, foxglove.PoseInFrame in ``map``, at
the recorder's pose rate) and ``/truth/target`` (the moving target's true centre, when the
scene has one), so Foxglove plots the SLAM's error against them. In simulated time the writer
thread may fall behind the loop, so the queue is unbounded in practice (nothing is dropped)
and fsync is off (a simulation has no power cut to survive).
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

from protocol import foxglove as fg

if TYPE_CHECKING:
    from onboard.service import OnboardService
    from simbackend.world import SimWorld

RECORDING_QUEUE = 1_000_000


def record_overrides(path: Path | None) -> dict[str, Any]:
    """The recorder's configuration for a simulated run: one file, or none at all (a run
    without ``--record`` keeps nothing, so it writes nothing)."""
    if path is None:
        return {"recorder.enabled": False}
    return {
        "recorder.enabled": True,
        "recorder.file": str(path),
        "recorder.queue_messages": RECORDING_QUEUE,
        "recorder.fsync": False,
    }


def _truth_pose(v: tuple[float, float, float, float]) -> dict[str, Any]:
    return fg.pose_in_frame(*v)


async def record_truth(service: OnboardService, world: SimWorld) -> None:
    """Offer the ground truth to the service's recorder at its pose rate until cancelled
    (half a period after the rate's slots: never at the instant of a control tick)."""
    holder = service.recorder
    if holder is None:
        return
    rec = holder.recorder
    period = 1.0 / service.config.recorder.pose_rate_hz
    loop = asyncio.get_running_loop()
    t0 = loop.time() + 0.5 * period
    k = 0
    while True:
        await asyncio.sleep(max(0.0, t0 + k * period - loop.time()))
        k += 1
        t = loop.time()
        truth = world.head_pose_2d()
        rec.offer("/truth/pose", t, _truth_pose, (t, truth.x_m, truth.y_m, truth.yaw_rad))
        target = world.target_position()
        if target is not None and all(math.isfinite(c) for c in target):
            rec.offer("/truth/target", t, _truth_pose, (t, target[0], target[1], 0.0))
