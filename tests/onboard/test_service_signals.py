"""Signals at the very start of the service: SIGTERM and SIGHUP within its first half second
hold the joints and save the map (install_signals is called before run opens any device)."""

from __future__ import annotations

import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from onboard.mapstore import load_map
from onboard.navigator import Mode
from tests.onboard.test_service_harness import Harness, run_service


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_stop_signal_in_the_first_half_second_holds_and_saves(
    tmp_path: Path, sig: signal.Signals
) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        h.service.install_signals()
        t["signal"] = h.now()
        os.kill(os.getpid(), sig)
        await h.until(lambda: h.service.map_saved_to is not None, 3.0, "map saved")
        await h.until(lambda: bool(h.notified("STOPPING=1")), 1.0, "STOPPING=1")

    # a stale file of an interrupted save: removed at start
    maps = tmp_path / "state" / "maps"
    maps.mkdir(parents=True)
    (maps / ".shutdown.yaml.abc.tmp").write_bytes(b"x" * 4096)
    h = run_service(tmp_path, scenario)
    assert t["signal"] < 0.5
    saved = h.service.map_saved_to
    assert saved is not None
    load_map(saved)
    assert sorted(p.suffix for p in saved.parent.iterdir()) == [".pgm", ".yaml"]
    assert h.service.navigator.mode in (Mode.STOPPED, Mode.IDLE)
    after = h.samples_between(t["signal"], math.inf)
    assert len(after) > 5, "no samples after the stop"
    assert after[-1].fpga_holding
    # the joints are held still to the end
    stacked = np.stack([s.setpoints_rad for s in after[-5:]])
    assert float(np.ptp(stacked, axis=0).max()) < 1e-9
