"""Benchmark of the simulation: real-time factor of the physics, the devices and a whole mission.

Runs the snake under an open-loop creeping gait (A = 30°, ω_t = 2 rad/s, ω_n = π/4, DESIGN eq. 5)
in a shipped scene and prints, side by side, in the same run:

- the peer: bare ``pybullet.stepSimulation`` on the same world (the engine alone);
- ``SimWorld.step`` (physics plus our per-step bookkeeping: target, velocity, contacts);
- ``SimWorld.step`` plus LiDAR ray casting at 10 Hz x 1600 beams, cast in per-step slices
  (about 67 beams per step, as the device emulator does), with Bullet's ``rayTestBatch`` and
  with the analytic caster (``simbackend.lidarcast``);
- the full rig: ``SimRig`` (world + emulated LiDAR, IMU, FPGA) on a ``SimEventLoop`` with
  host readers as the drivers have them (``bench/sim_devices.py``), with either caster;
- a whole mission (``snake-sim run``: the real service, drivers, uplink client) for
  ``--mission-seconds`` simulated seconds (0 skips it), with the process CPU time beside the
  wall time, since the machine's load moves wall time a lot;
- the cost per ``LidarCaster.cast`` call for 67 and 1600 beams with the analytic caster
  (``simbackend.raycast``) and with Bullet's, beside a bare ``rayTestBatch`` of the same rays.

``--fidelity 50,20`` instead prints, for each solver-iteration count, the body's figures that
the simulation is for (DESIGN §7): creeping speeds, yaw rate per degree of u, head roll in
turns, stabilised head pitch, joint torques (docs/results/2026-12-24-scenes.md).

Usage: ``.venv/bin/python bench/sim.py [--scene open] [--seconds 10] [--mission-seconds 60]``
or ``.venv/bin/python bench/sim.py --fidelity 50,20``.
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

from simbackend.body import JOINT_COUNT, BodyParams, is_yaw_joint  # noqa: E402
from simbackend.lidarcast import CasterName, open_caster  # noqa: E402
from simbackend.scenes import load_scene  # noqa: E402
from simbackend.world import SimWorld  # noqa: E402

LIDAR_RATE_HZ = 10.0
LIDAR_BEAMS = 1600


def _gait(
    t_s: float,
    amplitude_deg: float = 30.0,
    omega_t_radps: float = 2.0,
    omega_n_rad: float = math.pi / 4.0,
    u_deg: float = 0.0,
) -> list[float]:
    """Open-loop creeping gait (DESIGN eq. 5), raw pybullet sign of u; ramped in over 2 s."""
    ramp = min(1.0, t_s / 2.0)
    a, u = math.radians(amplitude_deg), math.radians(u_deg)
    return [
        ramp * u
        if is_yaw_joint(i)
        else ramp * a * math.sin(omega_t_radps * t_s + omega_n_rad * (i + 1))
        for i in range(JOINT_COUNT)
    ]


def _run(
    scene_name: str, seconds: float, mode: str, caster: CasterName = "bullet"
) -> tuple[float, float]:
    """Simulated seconds per wall second and per CPU second for one mode: "engine", "world"
    or "lidar" (with the LiDAR caster named ``caster``)."""
    world = SimWorld(load_scene(scene_name))
    lidar = open_caster(caster, world)
    steps = round(seconds / world.dt_s)
    beams_per_s = LIDAR_RATE_HZ * LIDAR_BEAMS
    angles = np.linspace(0.0, 2.0 * math.pi, LIDAR_BEAMS, endpoint=False)
    try:
        start, cpu0 = time.perf_counter(), time.process_time()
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
                lidar.cast(angles[idx])
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu0
    finally:
        world.close()
    return seconds / wall, seconds / cpu


def _cast_cost_ms(scene_name: str, beams: int, calls: int) -> tuple[float, float, float]:
    """ms per cast for ``LidarCaster.cast`` with the analytic caster, with Bullet's, and for a bare
    ``rayTestBatch`` of the same rays (the best of five blocks of ``calls`` casts each: the
    machine's load only ever adds time)."""
    out: list[float] = []
    for caster in ("analytic", "bullet"):
        world = SimWorld(load_scene(scene_name))
        lidar = open_caster(caster, world)
        try:
            for _ in range(240):
                world.set_joint_targets(_gait(world.time_s))
                world.step()
            angles = np.linspace(0.0, 2.0 * math.pi, beams, endpoint=False)
            best = math.inf
            for _ in range(5):
                start = time.perf_counter()
                for _ in range(calls):
                    lidar.cast(angles)
                best = min(best, (time.perf_counter() - start) / calls * 1e3)
            out.append(best)
            if caster == "bullet":
                origin, rot = world.lidar_pose()
                local = np.stack([np.cos(angles), np.sin(angles), np.zeros_like(angles)], axis=1)
                froms = [origin.tolist()] * beams
                tos = (origin + 25.0 * local @ rot.T).tolist()
                best = math.inf
                for _ in range(5):
                    start = time.perf_counter()
                    for _ in range(calls):
                        pb.rayTestBatch(
                            froms,
                            tos,
                            numThreads=1,
                            collisionFilterMask=-5,
                            physicsClientId=world.client_id,
                        )
                    best = min(best, (time.perf_counter() - start) / calls * 1e3)
                out.append(best)
        finally:
            world.close()
    return out[0], out[1], out[2]


def _rig(scene_name: str, seconds: float, caster: CasterName) -> tuple[float, float]:
    """Simulated seconds per wall second and per CPU second of the full rig with host readers
    (sim_devices), with the LiDAR caster named ``caster``."""
    spec = importlib.util.spec_from_file_location("sim_devices", _HERE / "sim_devices.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    factor, counts = module._rig(scene_name, seconds, caster)
    return float(factor), seconds / (counts["cpu_us"] * 1e-6)


def _fidelity_run(
    iterations: int, seconds: float, *, stab_hz: float | None = None, **gait: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Open loop on a flat wall-less floor: samples (t, x, y, yaw, roll, pitch) every 0.1 s and
    |joint torques| of every step. With ``stab_hz`` the neck is driven at that rate with
    q1 + head pitch (DESIGN §7, perfect IMU)."""
    scene = load_scene("open")
    flat = scene.model_copy(
        update={
            "arena": scene.arena.model_copy(update={"size_m": (20.0, 20.0), "walls": False}),
            "start": scene.start.model_copy(update={"x": 10.0, "y": 10.0, "yaw_deg": 0.0}),
            "obstacles": [],
            "goals": [scene.goals[0].model_copy(update={"x": 11.0, "y": 10.0})],
            "body": BodyParams(solver_iterations=iterations),
        }
    )
    world = SimWorld(flat)
    steps = round(seconds / world.dt_s)
    every = None if stab_hz is None else max(1, round(1.0 / (stab_hz * world.dt_s)))
    samples: list[tuple[float, ...]] = []
    torques: list[np.ndarray] = []
    neck: float | None = None
    try:
        for k in range(steps):
            targets = _gait(world.time_s, **gait)
            if every is not None and k % every == 0:
                neck = float(world.joint_angles()[0] + world.head_state().rpy_rad[1])
            if neck is not None:
                targets[0] = neck
            world.set_joint_targets(targets)
            world.step()
            if k % 24 == 0:
                hs = world.head_state()
                samples.append((world.time_s, *hs.position_m[:2], *hs.rpy_rad[[2, 0, 1]]))
            torques.append(np.abs(world.joint_torques()))
    finally:
        world.close()
    arr = np.array(samples)
    arr[:, 3] = np.unwrap(arr[:, 3])
    return arr, np.array(torques), arr[:, 0] >= 5.0


def _fidelity(iterations: int) -> list[str]:
    """The DESIGN §7 figures of the body at ``iterations`` solver iterations."""
    out = [f"solver_iterations {iterations}:"]
    speeds = []
    for a, wt, wn in (
        (20.0, 2.0, math.pi / 4),
        (20.0, 4.0, math.pi / 4),
        (30.0, 2.0, math.pi / 4),
        (30.0, 4.0, math.pi / 4),
        (45.0, 2.0, math.pi / 4),
        (45.0, 4.0, math.pi / 4),
        (30.0, 2.0, math.pi / 3),
    ):
        s, torques, late = _fidelity_run(
            iterations, 20.0, amplitude_deg=a, omega_t_radps=wt, omega_n_rad=wn
        )
        i = int(np.argmax(late))
        speed = math.hypot(*(s[-1, 1:3] - s[i, 1:3])) / (s[-1, 0] - s[i, 0])
        speeds.append(f"A={a:g}° ω_t={wt:g} ω_n={wn:.2f} {speed * 1e3:.1f}")
        if (a, wt, wn) == (30.0, 2.0, math.pi / 4):
            after = torques[480:]
            tq = f"  joint torque p95 {np.percentile(after, 95):.2f} N·m, peak {after.max():.2f}"
    out.append("  creeping speed, mm/s: " + "; ".join(speeds))
    out.append(tq)
    for u in (10.0, -10.0, 20.0):
        s, _, late = _fidelity_run(iterations, 25.0, u_deg=u)
        i = int(np.argmax(late))
        rate = math.degrees(s[-1, 3] - s[i, 3]) / (s[-1, 0] - s[i, 0])
        out.append(f"  yaw rate u={u:+g}°: {rate:+.3f} °/s, {abs(rate / u):.4f} °/s per ° of u")
    for wn, u in (
        (math.pi / 4, 20.0),
        (math.pi / 4, -20.0),
        (math.pi / 3, 20.0),
        (math.pi / 6, 20.0),
    ):
        s, _, _ = _fidelity_run(iterations, 15.0, omega_n_rad=wn, u_deg=u)
        roll = np.degrees(np.abs(s[s[:, 0] > 1.0, 4]).max())
        turn = math.degrees(s[-1, 3] - s[10, 3])
        out.append(f"  ω_n={wn:.2f} u={u:+g}°: max |head roll| {roll:.1f}°, turned {turn:+.1f}°")
    for hz in (240.0, 50.0):
        s, _, _ = _fidelity_run(iterations, 15.0, stab_hz=hz)
        p = np.degrees(np.abs(s[s[:, 0] > 2.5, 5]))
        out.append(f"  head pitch, neck stabilised at {hz:g} Hz: p95 {np.percentile(p, 95):.2f}°")
    return out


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
    parser.add_argument(
        "--fidelity", default="", help="solver-iteration counts to compare, e.g. 50,20"
    )
    args = parser.parse_args()
    if args.fidelity:
        for iterations in (int(v) for v in args.fidelity.split(",")):
            print("\n".join(_fidelity(iterations)), flush=True)
        return
    engine = _run(args.scene, args.seconds, "engine")
    world = _run(args.scene, args.seconds, "world")
    lidar_bullet = _run(args.scene, args.seconds, "lidar", "bullet")
    lidar = _run(args.scene, args.seconds, "lidar", "analytic")
    rig_bullet = _rig(args.scene, args.seconds, "bullet")
    rig = _rig(args.scene, args.seconds, "analytic")
    print(f"scene {args.scene!r}, {args.seconds:g} simulated s per mode, creeping gait A=30°")
    print("real-time factor, simulated s per wall s (per CPU s of this process):")
    rows = (
        ("bare pybullet engine (peer)", engine),
        ("SimWorld.step", world),
        (f"SimWorld.step + LiDAR 10 Hz x {LIDAR_BEAMS} beams, Bullet's caster", lidar_bullet),
        ("  the same with the analytic caster (the default)", lidar),
        ("SimRig + devices + host readers on SimEventLoop, Bullet's caster", rig_bullet),
        ("  the same with the analytic caster (the default)", rig),
    )
    for label, (wall_x, cpu_x) in rows:
        print(f"  {label:66s} {wall_x:6.1f}x ({cpu_x:5.1f}x)")
    if args.mission_seconds > 0:
        rep = _mission(args.scene, args.mission_seconds)
        sim_s, wall_s, cpu_s = rep["sim_time_s"], rep["wall_s"], rep["cpu_s"]
        print(
            f"  whole mission (service, drivers, uplink), {sim_s:g} simulated s: "
            f"{sim_s / wall_s:6.1f}x wall, {sim_s / cpu_s:6.1f}x per CPU second "
            f"({wall_s:.1f} s wall, {cpu_s:.1f} s CPU)"
        )
    print("ray casting, ms per call (LidarCaster.cast, each caster, beside a bare rayTestBatch):")
    for beams, calls in ((67, 200), (LIDAR_BEAMS, 20)):
        ours, bullet, bare = _cast_cost_ms(args.scene, beams, calls)
        print(
            f"  {beams:5d} beams   analytic {ours:6.3f} ms   bullet {bullet:6.3f} ms   "
            f"rayTestBatch {bare:6.3f} ms"
        )


if __name__ == "__main__":
    main()
