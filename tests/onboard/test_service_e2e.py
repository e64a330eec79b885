"""End to end: the real service with its real drivers against the simulation, commanded by the
real host client over 127.0.0.1: it starts, tells systemd READY, maps, plans and arrives."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from onboard.navigator import Mode
from protocol.uplink import EventKind
from tests.onboard.test_service_harness import GOAL_XY, Harness, run_service


def test_service_starts_reports_ready_plans_and_arrives(tmp_path: Path) -> None:
    result: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        ready_t = await h.until(lambda: bool(h.notified("READY=1")), 5.0, "READY=1")
        result["ready"] = ready_t
        await h.until(lambda: h.service.view is not None, 5.0, "a first map")
        result["tracking"] = await h.start_goal()
        result["arrived"] = await h.until_mode(Mode.ARRIVED, 60.0)

    h = run_service(tmp_path, scenario)
    svc = h.service

    # READY once, after the uplink was bound and the devices were up, saying how they are
    ready = h.notified("READY=1")
    assert len(ready) == 1
    status = next(line for line in ready[0][1].split("\n") if line.startswith("STATUS="))
    assert "lidar running" in status and "imu running" in status and "fpga running" in status
    assert h.notified("STOPPING=1"), "STOPPING=1 on shutdown"
    assert h.notifications[-1][1].startswith("STOPPING=1")

    # it mapped: the walls around the start are in the map
    assert svc.slam_updates > 50
    assert svc.plans_done >= 1 and list(svc.planning_times_s)[-1] > 0.0
    assert len(svc.planning_times_s) == svc.plans_done  # the record is bounded, not short
    view = svc.view
    assert view is not None
    assert np.count_nonzero(view.cells == 100) > 50

    # it planned once and arrived within the goal tolerance (ground truth)
    kinds = h.kinds()
    for kind in ("goal_accepted", "path_planned", "goal_reached"):
        assert kind in kinds, kinds
    assert "fault_raised" not in kinds and "planning_failed" not in kinds
    x, y = h.samples_between(result["arrived"], result["arrived"] + 0.01)[0].head_xy
    tolerance = svc.config.navigator.mission.goal_tolerance_m
    assert math.hypot(x - GOAL_XY[0], y - GOAL_XY[1]) < tolerance + 0.05
    assert h.contacts == 0

    # it moved only while tracking, and the joints never jumped
    before = h.samples_between(0.0, result["tracking"] - 0.05)
    assert all(s.mode is not Mode.TRACKING for s in before)
    moving = h.samples_between(result["tracking"], result["arrived"])
    spread = np.ptp(np.stack([s.setpoints_rad for s in moving]), axis=0)
    assert spread[0::2].max() > math.radians(20.0), "the pitch wave ran"
    step = np.abs(np.diff(np.stack([s.setpoints_rad for s in h.samples]), axis=0)).max()
    assert step < math.radians(3.5)

    # the event stream carries the same story in order
    order = [e.kind for _, e in h.events if e.kind is not EventKind.MODE_CHANGED]
    assert order.index(EventKind.GOAL_ACCEPTED) < order.index(EventKind.PATH_PLANNED)
    assert order.index(EventKind.PATH_PLANNED) < order.index(EventKind.GOAL_REACHED)
