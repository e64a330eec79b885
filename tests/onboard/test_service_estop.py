"""E-stop latency: from the command's arrival at the service to the emulated FPGA's frame.

Simulated time (tests/onboard/test_service_harness): the e-stop command is sent a few
milliseconds after a control tick, in the middle of the period, so a service that waited for
the next tick would take most of a period (20 ms at 50 Hz) to send it.
"""

from __future__ import annotations

import asyncio
import logging
from pathlib import Path
from typing import Any

import pytest

from protocol import fpga as proto
from protocol.uplink import EventKind
from tests.onboard.test_service_harness import Harness, run_service

# the USB exchange and the emulator's answer take no simulated time; the frame goes out in the
# loop iterations after the command's: within a millisecond
LATENCY_GOAL_S = 0.002


def test_estop_reaches_the_fpga_when_the_command_arrives(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    caplog.set_level(logging.INFO, logger="onboard")
    seen: list[float] = []
    ticks: list[float] = []

    async def scenario(h: Harness) -> None:
        fpga = h.rig.fpga
        handle = fpga._handle
        loop = asyncio.get_running_loop()

        def recording(frame: proto.Frame, *rest: Any) -> Any:
            if isinstance(frame, proto.EStop):
                seen.append(loop.time())
            return handle(frame, *rest)

        fpga._handle = recording  # type: ignore[method-assign]
        await h.until(lambda: h.service.view is not None, 5.0, "a first map")
        await h.start_goal()
        await asyncio.sleep(1.0)
        # half a period after a tick: the worst place for a tick-bound e-stop
        period = 1.0 / h.service.config.service.control_rate_hz
        await asyncio.sleep(0.001)
        target = h.service._last_tick_s + 0.5 * period
        while target <= h.now():
            target += period
        await asyncio.sleep(target - h.now())
        ticks.append(h.service._last_tick_s)
        await h.client.estop()
        await asyncio.sleep(0.5)

    h = run_service(tmp_path, scenario)
    arrived = h.events_of(EventKind.ESTOP)[0].stamp_s
    period = 1.0 / h.service.config.service.control_rate_hz
    assert arrived - ticks[0] > 0.3 * period  # the command came between ticks
    assert seen, "no e-stop frame reached the FPGA"
    latency = seen[0] - arrived
    assert 0.0 <= latency <= LATENCY_GOAL_S, f"e-stop took {latency * 1e3:.2f} ms"
    # the journal heard the e-stop and every device coming up, with their fields
    fields = [getattr(r, "fields", {}) for r in caplog.records]
    estops = [r for r, f in zip(caplog.records, fields, strict=True) if f.get("event") == "estop"]
    assert estops and estops[0].levelno == logging.WARNING
    states = {(f["device"], f["state"]) for f in fields if f.get("event") == "device_state"}
    assert {("lidar", "running"), ("imu", "running"), ("fpga", "running")} <= states
