"""The service's safety rules (onboard/service.py's docstring) against the emulated devices.

Each test runs the real service on the simulated-time loop (tests/onboard/test_service_harness),
injects one fault through the rig (``rig.faults.lidar/imu/fpga``, the battery model, SIGTERM,
a silent operator) while the robot tracks its goal, and asserts what the robot did: its mode,
the fault it reported, the events, and the emulated FPGA's joint setpoints and e-stop state.
"""

from __future__ import annotations

import asyncio
import math
import os
import signal
from pathlib import Path

import numpy as np
import pytest

from hostlink.client import CommandError
from onboard.drivers import DeviceState
from onboard.mapstore import load_map
from onboard.navigator import Fault, Mode
from protocol import fpga as proto
from protocol.uplink import EventKind
from simbackend.devices.fpga import FpgaEmuParams
from simbackend.rig import SimRig
from tests.onboard.test_service_harness import (
    PHYSICS_DT_S,
    Harness,
    Sample,
    max_setpoint_step_rad,
    run_service,
)

# The gait limits every target step to 3 degrees per control tick (GaitParams.max_step_deg);
# the FPGA interpolates it over the tick, so one physics step moves a setpoint far less.
MAX_STEP_RAD = math.radians(3.0)


def _frozen(samples: list[Sample], first_joint: int = 0) -> float:
    """The largest movement of any FPGA setpoint over ``samples`` (rad), from joint
    ``first_joint + 1`` on (1: leave out the neck, which keeps levelling the head)."""
    stacked = np.stack([s.setpoints_rad[first_joint:] for s in samples])
    return float(np.ptp(stacked, axis=0).max())


def _travelled_m(samples: list[Sample]) -> float:
    xy = np.array([s.head_xy for s in samples])
    return float(np.hypot(*(xy[-1] - xy[0])))


def _fault_names(h: Harness) -> list[str]:
    return [e.message for e in h.events_of(EventKind.FAULT_RAISED)]


async def _tracking(h: Harness, for_s: float = 1.5) -> float:
    """Start the goal and track it ``for_s`` and past the start-up grace (faults are judged)."""
    await h.until(lambda: h.service.view is not None, 5.0, "a first map")
    await h.start_goal()
    await asyncio.sleep(for_s)
    grace_s = h.service.config.service.startup_grace_s
    await asyncio.sleep(max(0.0, grace_s + 0.5 - h.now()))
    return h.now()


def test_lidar_stall_faults_holds_the_posture_and_resumes(tmp_path: Path) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        t["stall"] = await _tracking(h)
        h.rig.faults.lidar.stall()
        t["fault"] = await h.until_mode(Mode.FAULT, 2.0)
        await asyncio.sleep(1.5)
        t["unstall"] = h.now()
        h.rig.faults.lidar.resume()
        t["clear"] = await h.until(lambda: not h.service.navigator.faults, 6.0, "fault clears")
        with pytest.raises(CommandError):
            await h.client.set_goal(3.0, 1.5)  # no goals in FAULT: the operator resumes first
        await h.client.resume()
        t["tracking"] = await h.until_mode(Mode.TRACKING, 5.0)
        await asyncio.sleep(1.5)
        t["end"] = h.now()

    h = run_service(tmp_path, scenario)
    stale_s = h.service.config.service.lidar_stale_s
    assert t["fault"] - t["stall"] <= stale_s + 0.15
    assert "fault raised: lidar_stale" in _fault_names(h)
    assert "fault cleared: lidar_stale" in [e.message for e in h.events_of(EventKind.FAULT_CLEARED)]
    # blind: the joints held still from the fault until the operator resumed
    held = h.samples_between(t["fault"] + 0.05, t["unstall"])
    assert h.modes_between(t["fault"] + 0.05, t["clear"]) == {Mode.FAULT}
    assert _frozen(held) < 1e-9
    # then it tracked the goal again, with a fresh plan, without a jump
    assert h.events_of(EventKind.PATH_PLANNED)[-1] is not h.events_of(EventKind.PATH_PLANNED)[0]
    moving = h.samples_between(t["tracking"], t["end"])
    assert _frozen(moving) > math.radians(10.0)
    assert max_setpoint_step_rad(h.samples) < MAX_STEP_RAD
    assert h.service.lidar.health().restarts >= 1


def test_imu_garbage_faults_and_never_reaches_the_joints(tmp_path: Path) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        t["garbage"] = await _tracking(h)
        h.rig.faults.imu.corrupt_bytes(probability=1.0)
        t["fault"] = await h.until_mode(Mode.FAULT, 1.0)
        await asyncio.sleep(1.0)
        h.rig.faults.imu.clear()
        t["clean"] = h.now()
        await h.until(lambda: not h.service.navigator.faults, 5.0, "fault clears")
        await h.client.resume()
        t["tracking"] = await h.until_mode(Mode.TRACKING, 5.0)
        await asyncio.sleep(1.0)

    h = run_service(tmp_path, scenario)
    assert t["fault"] - t["garbage"] <= h.service.config.service.imu_stale_s + 0.15
    assert "fault raised: imu_stale" in _fault_names(h)
    counters = h.service.imu.health().counters
    assert counters["bad_checksums"] + counters["dropped_bytes"] > 100
    # garbage never became a joint target: finite, within the gait's limit, no jump
    setpoints = np.stack([s.setpoints_rad for s in h.samples])
    assert np.all(np.isfinite(setpoints))
    assert np.abs(setpoints).max() <= math.radians(80.0)
    assert _frozen(h.samples_between(t["fault"] + 0.05, t["clean"])) < 1e-9
    assert max_setpoint_step_rad(h.samples) < MAX_STEP_RAD


def test_fpga_unplug_and_replug_mid_run_without_a_joint_jump(tmp_path: Path) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        t["unplug"] = await _tracking(h)
        h.rig.faults.fpga.unplug()
        t["fault"] = await h.until_mode(Mode.FAULT, 1.0)
        await asyncio.sleep(1.0)
        h.rig.faults.fpga.replug()
        t["replug"] = h.now()
        t["back"] = await h.until(
            lambda: h.service.fpga.health().state is DeviceState.RUNNING, 5.0, "FPGA reconnects"
        )
        await h.until(lambda: not h.service.navigator.faults, 2.0, "fault clears")
        await asyncio.sleep(1.0)
        t["resume"] = h.now()
        await h.client.resume()
        t["tracking"] = await h.until_mode(Mode.TRACKING, 5.0)
        await asyncio.sleep(1.5)

    h = run_service(tmp_path, scenario)
    assert "fault raised: fpga_link" in _fault_names(h)
    assert h.service.fpga.health().restarts >= 1
    # while unplugged the FPGA's own watchdog stopped the joints
    assert h.samples_between(t["unplug"] + 0.3, t["replug"])[0].fpga_holding
    # after the reconnect the joints stay where they stood: no jump, held until resume
    at_reconnect = h.samples_between(t["replug"], t["back"])[-1].measured_rad
    after = h.samples_between(t["back"], t["resume"])
    worst = max(float(np.abs(s.setpoints_rad - at_reconnect).max()) for s in after)
    assert worst < math.radians(1.0), f"a joint moved {math.degrees(worst):.2f} deg"
    assert max_setpoint_step_rad(h.samples_between(t["back"], t["tracking"] + 1.5)) < MAX_STEP_RAD
    assert _frozen(h.samples_between(t["tracking"] + 0.5, t["tracking"] + 1.5)) > math.radians(5)


def test_corrupted_usb_frames_are_counted_and_the_robot_keeps_going(tmp_path: Path) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        t["corrupt"] = await _tracking(h)
        h.rig.faults.fpga.corrupt_bytes(probability=0.003)
        await asyncio.sleep(3.0)
        h.rig.faults.fpga.clear()
        t["clean"] = h.now()
        await asyncio.sleep(0.5)

    h = run_service(tmp_path, scenario)
    counters = h.service.fpga.health().counters
    assert counters["crc_errors"] + counters["dropped_bytes"] > 0
    assert h.rig.faults.fpga.corrupted_bytes > 0
    assert h.modes_between(t["corrupt"], t["clean"] + 0.5) == {Mode.TRACKING}
    assert not _fault_names(h)
    assert max_setpoint_step_rad(h.samples) < MAX_STEP_RAD
    assert _travelled_m(h.samples_between(t["corrupt"], t["clean"])) > 0.04


def test_estop_reaches_the_fpga_within_one_control_tick(tmp_path: Path) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        await _tracking(h, 2.5)
        await h.client.estop()
        t["ack"] = h.now()
        await asyncio.sleep(1.5)
        with pytest.raises(CommandError):
            await h.client.set_goal(3.0, 1.5)
        t["release"] = h.now()
        await h.client.release_estop()
        await asyncio.sleep(2.0)

    h = run_service(tmp_path, scenario)
    period = 1.0 / h.service.config.service.control_rate_hz
    commanded = h.events_of(EventKind.ESTOP)[0].stamp_s
    first = next(s for s in h.samples if s.fpga_estop)
    assert first.t_s - commanded <= period + PHYSICS_DT_S
    assert all(not s.fpga_estop for s in h.samples if s.t_s < commanded)
    # the posture froze on the FPGA and the robot stopped where it was
    stopped = h.samples_between(first.t_s, t["release"])
    assert _frozen(stopped) < 1e-9
    assert _travelled_m(stopped) < 0.01
    assert h.modes_between(first.t_s + period, t["release"]) == {Mode.ESTOP}
    # released: the e-stop is cleared on the FPGA and the robot stays stopped (invariant 2):
    # the joints settle into the resting posture (a few cm of the head) and no wave runs
    after = h.samples_between(t["release"] + 0.2, t["release"] + 2.0)
    assert not after[-1].fpga_estop
    assert h.modes_between(t["release"] + 0.2, t["release"] + 2.0) == {Mode.STOPPED}
    assert _travelled_m(after) < 0.04
    assert _frozen(h.samples_between(t["release"] + 1.2, t["release"] + 2.0), 1) < 1e-6
    assert max_setpoint_step_rad(h.samples) < MAX_STEP_RAD


def test_low_battery_warns_then_cuts_off(tmp_path: Path) -> None:
    # a nearly flat, small pack: about 8 s of creeping from 7.3 V down to the 6.6 V cut-off
    pack = FpgaEmuParams(battery_capacity_ah=0.05, battery_initial_soc=0.07)
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        await _tracking(h, 0.5)
        t["warn"] = await h.until(
            lambda: bool(h.events_of(EventKind.INFO) + _battery_events(h)), 15.0, "battery warning"
        )
        t["cutoff"] = await h.until_mode(Mode.FAULT, 15.0)
        await asyncio.sleep(1.5)
        with pytest.raises(CommandError):
            await h.client.resume()  # the fault is still there
        t["end"] = h.now()

    h = run_service(tmp_path, scenario, fpga=pack)
    cfg = h.service.config.service
    warning = _battery_events(h)
    assert len(warning) == 1, "one warning, not one per supervisor tick"
    assert "battery at" in warning[0].message
    assert Mode.TRACKING in h.modes_between(t["warn"], t["warn"] + 0.2), "a warning only reports"
    assert "fault raised: battery_cutoff" in _fault_names(h)
    reading = h.service.fpga.latest
    assert reading is not None and reading.battery_v < cfg.battery_cutoff_v + 0.1
    assert h.rig.fpga.latched_faults & proto.FaultFlags.UNDERVOLTAGE
    assert h.service.navigator.faults & Fault.BATTERY_CUTOFF
    held = h.samples_between(t["cutoff"] + 0.05, t["end"])
    assert h.modes_between(t["cutoff"] + 0.05, t["end"]) == {Mode.FAULT}
    assert _frozen(held) < 1e-9


def _battery_events(h: Harness) -> list[object]:
    return [e for _, e in h.events if e.message.startswith("battery at")]


def test_sigterm_mid_run_saves_an_intact_map_and_stops(tmp_path: Path) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        h.service.install_signals()
        await _tracking(h, 2.0)
        t["term"] = h.now()
        os.kill(os.getpid(), signal.SIGTERM)
        await h.until(lambda: h.service.map_saved_to is not None, 3.0, "map saved")
        await h.until(lambda: bool(h.notified("STOPPING=1")), 1.0, "STOPPING=1")
        await asyncio.sleep(1.0)

    h = run_service(tmp_path, scenario)
    saved = h.service.map_saved_to
    assert saved is not None and saved.exists()
    assert saved.parent == h.service.config.service.state_directory / "maps"
    assert sorted(p.suffix for p in saved.parent.iterdir()) == [".pgm", ".yaml"], "no temp files"
    view = load_map(saved)
    assert view.resolution_m == pytest.approx(h.service.config.slam.map_resolution_m)
    assert np.count_nonzero(view.cells == 100) > 50
    assert np.count_nonzero(view.cells == 0) > 500
    assert h.service.navigator.mode is Mode.STOPPED
    # the joints are held where they stood once the service is gone
    last = h.samples_between(t["term"] + 0.5, math.inf)
    assert _frozen(last) < 1e-9
    assert last[-1].fpga_holding


def test_operator_link_loss_stops_the_robot(tmp_path: Path) -> None:
    t: dict[str, float] = {}
    timeout_s = 2.0

    async def scenario(h: Harness) -> None:
        await h.until(lambda: h.service.view is not None, 5.0, "a first map")
        t["goal"] = h.now()
        await h.start_goal()  # the operator's last word; it never pings (heartbeat off)
        t["stopped"] = await h.until_mode(Mode.STOPPED, timeout_s + 2.0)
        await asyncio.sleep(3.0)
        t["end"] = h.now()

    h = run_service(
        tmp_path,
        scenario,
        heartbeat_s=None,
        overrides={"service.link_loss_timeout_s": timeout_s},
    )
    assert timeout_s <= t["stopped"] - t["goal"] <= timeout_s + 0.3
    assert h.events_of(EventKind.LINK_LOST)
    assert "operator link lost" in h.events_of(EventKind.STOPPED)[0].message
    # the gait ramps down (ramp_time_s) and the robot then stays where it is
    ramp = h.service.config.gait.ramp_time_s
    assert _travelled_m(h.samples_between(t["stopped"] + ramp + 0.2, t["end"])) < 0.005


def test_a_device_missing_at_start_never_crashes_the_service(tmp_path: Path) -> None:
    t: dict[str, float] = {}

    async def scenario(h: Harness) -> None:
        ready = await h.until(lambda: bool(h.notified("READY=1")), 5.0, "READY=1")
        t["ready"] = ready
        await h.until_mode(Mode.FAULT, 5.0)
        with pytest.raises(CommandError):
            await h.client.set_goal(3.2, 1.5)
        await asyncio.sleep(2.0)
        h.rig.faults.lidar.replug()
        await h.until(lambda: not h.service.navigator.faults, 10.0, "the LiDAR comes back")
        await h.client.resume()
        await h.start_goal()
        await asyncio.sleep(1.0)

    def unplug_lidar(rig: SimRig) -> None:
        rig.faults.lidar.unplug()

    h = run_service(tmp_path, scenario, before_start=unplug_lidar)
    ready = h.notified("READY=1")
    assert len(ready) == 1
    assert "lidar unplugged" in ready[0][1]
    # systemd's status line follows the device once it is back
    assert any("STATUS=lidar running" in d for t_s, d in h.notifications if t_s > t["ready"])
    assert "fault raised: lidar_stale" in _fault_names(h)
    assert h.service.navigator.mode is Mode.STOPPED  # after the shutdown
    assert Mode.TRACKING in {s.mode for s in h.samples}
