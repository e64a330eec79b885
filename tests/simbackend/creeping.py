"""Test helper: an open-loop creeping gait and a flat test scene (not the production gait).

The gait is the paper's eq. 5: theta_n = A sin(w_t t + w_n n) on the pitch joints (odd n, joint
number n = 1 is the neck) and theta_n = u on the yaw joints (even n), with the raw pybullet sign
of u (+u turns the snake clockwise, see simbackend/body.py). The amplitude and the offset ramp
in linearly over ``ramp_s``: a step start throws the body onto its side.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from simbackend.body import JOINT_COUNT, is_yaw_joint
from simbackend.scenes import Arena, Goal, Scene, StartPose
from simbackend.world import SimWorld

FloatArray = npt.NDArray[np.float64]


def creeping_targets(
    t_s: float,
    *,
    amplitude_rad: float,
    omega_t_radps: float,
    omega_n_rad: float,
    yaw_offset_rad: float,
    ramp_s: float = 2.0,
) -> list[float]:
    """The 16 joint targets (rad) of the open-loop creeping gait at time ``t_s``."""
    ramp = min(1.0, t_s / ramp_s) if ramp_s > 0.0 else 1.0
    return [
        ramp * yaw_offset_rad
        if is_yaw_joint(i)
        else ramp * amplitude_rad * math.sin(omega_t_radps * t_s + omega_n_rad * (i + 1))
        for i in range(JOINT_COUNT)
    ]


def creep_step(
    world: SimWorld,
    *,
    amplitude_deg: float = 30.0,
    omega_t_radps: float = 2.0,
    omega_n_rad: float = math.pi / 4.0,
    yaw_offset_deg: float = 0.0,
) -> None:
    """Set the creeping gait's targets for the world's current time and take one step."""
    world.set_joint_targets(
        creeping_targets(
            world.time_s,
            amplitude_rad=math.radians(amplitude_deg),
            omega_t_radps=omega_t_radps,
            omega_n_rad=omega_n_rad,
            yaw_offset_rad=math.radians(yaw_offset_deg),
        )
    )
    world.step()


def flat_scene(size_m: float = 20.0) -> Scene:
    """A wall-less square floor with the head at its centre, heading +x."""
    c = size_m / 2.0
    return Scene(
        name="flat",
        arena=Arena(size_m=(size_m, size_m), walls=False),
        start=StartPose(x=c, y=c),
        goals=[Goal(x=c + 1.0, y=c)],
    )


@dataclass(frozen=True)
class Trace:
    """Head samples of one run: times (s), positions (N, 3) m, rpy (N, 3) rad, joints (N, 16)."""

    times_s: FloatArray
    positions_m: FloatArray
    rpy_rad: FloatArray
    joints_rad: FloatArray


def run_gait(
    world: SimWorld,
    duration_s: float,
    *,
    amplitude_deg: float = 30.0,
    omega_t_radps: float = 2.0,
    omega_n_rad: float = math.pi / 4.0,
    yaw_offset_deg: float = 0.0,
    sample_every: int = 24,
) -> Trace:
    """Drive ``world`` open loop for ``duration_s`` and sample the head every few steps."""
    times, pos, rpy, joints = [], [], [], []
    steps = round(duration_s / world.dt_s)
    for k in range(steps):
        creep_step(
            world,
            amplitude_deg=amplitude_deg,
            omega_t_radps=omega_t_radps,
            omega_n_rad=omega_n_rad,
            yaw_offset_deg=yaw_offset_deg,
        )
        if k % sample_every == 0 or k == steps - 1:
            hs = world.head_state()
            times.append(world.time_s)
            pos.append(hs.position_m)
            rpy.append(hs.rpy_rad)
            joints.append(world.joint_angles())
    return Trace(np.array(times), np.array(pos), np.array(rpy), np.array(joints))


def small_scene(**kw: object) -> Scene:
    """An 8 m x 6 m walled arena, start (2.5, 3.0), one goal at (6.0, 3.0); ``kw`` replaces
    or adds scene fields."""
    base: dict[str, object] = {
        "name": "test",
        "arena": Arena(size_m=(8.0, 6.0)),
        "start": StartPose(x=2.5, y=3.0),
        "goals": [Goal(x=6.0, y=3.0)],
    }
    base.update(kw)
    return Scene.model_validate(base)


def settle(world: SimWorld, seconds: float = 0.5) -> None:
    """Step the physics for ``seconds`` with the targets as they are."""
    for _ in range(round(seconds / world.dt_s)):
        world.step()
