"""Benchmark of the simulation: real-time factor of the physics, the devices and a whole mission.

Runs the snake under an open-loop creeping gait (A = 30°, ω_t = 2 rad/s, ω_n = π/4, DESIGN eq. 5)
in a shipped scene and prints, side by side, in the same run:

- the peer: bare ``pybullet.stepSimulation`` on the same world (the engine alone);
- ``SimWorld.step`` (physics plus our per-step bookkeeping: target, velocity, contacts);
- ``SimWorld.step`` plus LiDAR ray casting at 10 Hz x 1600 beams, cast in per-step slices
  (about 67 beams per step, as the device emulator does);
- the full rig: ``SimRig`` (world + emulated LiDAR, IMU, FPGA) on a ``SimEventLoop`` with
  host readers as the drivers have them (``bench/sim_devices.py``);
- a whole mission (``snake-sim run``: the real service, drivers, uplink client) for
  ``--mission-seconds`` simulated seconds (0 skips it), with the process CPU time beside the
  wall time, since the machine's load moves wall time a lot;
- the cost per ``cast_lidar`` call for 67 and 1600 beams beside a bare ``rayTestBatch``.

Usage: ``.venv/bin/python bench/sim.py [--scene open] [--seconds 10] [--mission-seconds 60]``.
Absolute figures drift on shared machines; compare the columns of one run.
"""

from __future__ import annotations

import argparse
import importlib.util
import math
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

# Run as a script, this file's folder comes first on sys.path and bench/protocol.py would
# shadow the ``protocol`` package; drop that entry before importing it.
_HERE = Path(__file__).resolve().parent
sys.path[:] = [p for p in sys.path if Path(p or ".").resolve() != _HERE]

from simbackend.body import JOINT_COUNT, is_yaw_joint  # noqa: E402
from simbackend.scenes import load_scene  # noqa: E402
from simbackend.world import SimWorld  # noqa: E402

LIDAR_RATE_HZ = 10.0
LIDAR_BEAMS = 1600


def _gait(t_s: float) -> list[float]:
    ramp = min(1.0, t_s / 2.0)
    a = math.radians(30.0)
    return [
        0.0 if is_yaw_joint(i) else ramp * a * math.sin(2.0 * t_s + math.pi / 4.0 * (i + 1))
        for i in range(JOINT_COUNT)
    ]


def _run(scene_name: str, seconds: float, mode: str) -> float:
    """Simulated seconds per wall second for one mode: "engine", "world" or "lidar"."""
    world = SimWorld(load_scene(scene_name))
    steps = round(seconds / world.dt_s)
    beams_per_s = LIDAR_RATE_HZ * LIDAR_BEAMS
    angles = np.linspace(0.0, 2.0 * math.pi, LIDAR_BEAMS, endpoint=False)
    try:
        start = time.perf_counter()
        for k in range(steps):
            world.set_joint_targets(_gait(k * world.dt_s))
            if mode == "engine":
                pb.stepSimulation(physicsClientId=world.client_id)
                continue
            world.step()
            if mode == "lidar":
                lo = math.floor(k * beams_per_s * world.dt_s)
                hi = math.floor((k + 1) * beams_per_s * world.dt_s)
                idx = np.arange(lo, hi) % LIDAR_BEAMS
                world.cast_lidar(angles[idx])
        wall = time.perf_counter() - start
    finally:
        world.close()
    return seconds / wall


def _cast_cost_ms(scene_name: str, beams: int, calls: int) -> tuple[float, float]:
    """Mean ms per cast for ``cast_lidar`` and for a bare ``rayTestBatch`` of the same rays."""
    world = SimWorld(load_scene(scene_name))
    try:
        for _ in range(240):
            world.set_joint_targets(_gait(world.time_s))
            world.step()
        angles = np.linspace(0.0, 2.0 * math.pi, beams, endpoint=False)
        start = time.perf_counter()
        for _ in range(calls):
            world.cast_lidar(angles)
        ours = (time.perf_counter() - start) / calls * 1e3
        origin, rot = world.lidar_pose()
        local = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
        froms = [origin.tolist()] * beams
        tos = (origin + 25.0 * local @ rot.T).tolist()
        start = time.perf_counter()
        for _ in range(calls):
            pb.rayTestBatch(
                froms, tos, numThreads=1, collisionFilterMask=-5, physicsClientId=world.client_id
            )
        bare = (time.perf_counter() - start) / calls * 1e3
    finally:
        world.close()
    return ours, bare


def _rig(scene_name: str, seconds: float) -> float:
    """Simulated seconds per wall second of the full rig with host readers (sim_devices)."""
    spec = importlib.util.spec_from_file_location("sim_devices", _HERE / "sim_devices.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    factor, _ = module._rig(scene_name, seconds)
    return float(factor)


def _cpu_s() -> float:
    usage = resource.getrusage(resource.RUSAGE_SELF)
    return usage.ru_utime + usage.ru_stime


def _mission(scene_name: str, seconds: float) -> dict[str, Any]:
    """A whole mission for ``seconds`` simulated s: its report plus the wall and CPU time of
    the whole run (set-up included; CPU time of every thread of this process)."""
    from simbackend.mission import MissionOptions, run_mission

    wall0, cpu0 = time.perf_counter(), _cpu_s()
    result = run_mission(load_scene(scene_name), MissionOptions(seed=1, time_limit_s=seconds))
    return {**result.report, "wall_s": time.perf_counter() - wall0, "cpu_s": _cpu_s() - cpu0}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="open")
    parser.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per mode")
    parser.add_argument(
        "--mission-seconds", type=float, default=60.0, help="simulated s of a mission (0: none)"
    )
    args = parser.parse_args()
    engine = _run(args.scene, args.seconds, "engine")
    world = _run(args.scene, args.seconds, "world")
    lidar = _run(args.scene, args.seconds, "lidar")
    rig = _rig(args.scene, args.seconds)
    print(f"scene {args.scene!r}, {args.seconds:g} simulated s per mode, creeping gait A=30°")
    print("real-time factor (simulated s per wall s):")
    print(f"  bare pybullet engine (peer)     {engine:6.1f}x")
    print(f"  SimWorld.step                   {world:6.1f}x")
    print(f"  SimWorld.step + LiDAR 10 Hz x {LIDAR_BEAMS} beams in per-step slices {lidar:6.1f}x")
    print(f"  SimRig + devices + host readers on SimEventLoop {rig:6.1f}x")
    if args.mission_seconds > 0:
        rep = _mission(args.scene, args.mission_seconds)
        sim_s, wall_s, cpu_s = rep["sim_time_s"], rep["wall_s"], rep["cpu_s"]
        print(
            f"  whole mission (service, drivers, uplink), {sim_s:g} simulated s: "
            f"{sim_s / wall_s:6.1f}x wall, {sim_s / cpu_s:6.1f}x per CPU second "
            f"({wall_s:.1f} s wall, {cpu_s:.1f} s CPU)"
        )
    print("ray casting, ms per call (ours beside a bare rayTestBatch):")
    for beams, calls in ((67, 400), (LIDAR_BEAMS, 40)):
        ours, bare = _cast_cost_ms(args.scene, beams, calls)
        print(f"  {beams:5d} beams   cast_lidar {ours:6.3f} ms   rayTestBatch {bare:6.3f} ms")


if __name__ == "__main__":
    main()
