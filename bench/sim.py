"""Benchmark of the simulation world: real-time factor of the physics, with and without LiDAR.

Runs the snake under an open-loop creeping gait (A = 30°, ω_t = 2 rad/s, ω_n = π/4, DESIGN eq. 5)
in a shipped scene and prints, side by side, in the same run:

- the peer: bare ``pybullet.stepSimulation`` on the same world (the engine alone);
- ``SimWorld.step`` (physics plus our per-step bookkeeping: target, velocity, contacts);
- ``SimWorld.step`` plus LiDAR ray casting at 10 Hz x 1600 beams, cast in per-step slices
  (about 67 beams per step, as the device emulator does);
- the cost per ``cast_lidar`` call for 67 and 1600 beams beside a bare ``rayTestBatch``.

Usage: ``.venv/bin/python bench/sim.py [--scene cluttered] [--seconds 20]``.
Absolute figures drift on shared machines; compare the columns of one run.
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np
import pybullet as pb

from simbackend.body import JOINT_COUNT, is_yaw_joint
from simbackend.scenes import load_scene
from simbackend.world import SimWorld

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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="cluttered")
    parser.add_argument("--seconds", type=float, default=20.0, help="simulated seconds per mode")
    args = parser.parse_args()
    engine = _run(args.scene, args.seconds, "engine")
    world = _run(args.scene, args.seconds, "world")
    lidar = _run(args.scene, args.seconds, "lidar")
    print(f"scene {args.scene!r}, {args.seconds:.0f} simulated s per mode, creeping gait A=30°")
    print("real-time factor (simulated s per wall s):")
    print(f"  bare pybullet engine (peer)     {engine:6.1f}x")
    print(f"  SimWorld.step                   {world:6.1f}x")
    print(f"  SimWorld.step + LiDAR 10 Hz x {LIDAR_BEAMS} beams in per-step slices {lidar:6.1f}x")
    print("ray casting, ms per call (ours beside a bare rayTestBatch):")
    for beams, calls in ((67, 400), (LIDAR_BEAMS, 40)):
        ours, bare = _cast_cost_ms(args.scene, beams, calls)
        print(f"  {beams:5d} beams   cast_lidar {ours:6.3f} ms   rayTestBatch {bare:6.3f} ms")


if __name__ == "__main__":
    main()
