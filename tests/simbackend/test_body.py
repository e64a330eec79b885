"""The pybullet snake: dimensions, joint signs, creeping speed, turning sign, roll stability."""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import pytest

from simbackend.body import JOINT_COUNT, BodyParams, is_yaw_joint
from simbackend.world import SimWorld
from tests.simbackend.creeping import Trace, flat_scene, run_gait


@pytest.fixture
def world() -> Iterator[SimWorld]:
    w = SimWorld(flat_scene())
    yield w
    w.close()


def _settle(world: SimWorld, targets: list[float], seconds: float) -> None:
    world.set_joint_targets(targets)
    for _ in range(round(seconds / world.dt_s)):
        world.step()


def _heading_change_deg(trace: Trace, from_s: float) -> float:
    yaw = np.unwrap(trace.rpy_rad[:, 2])
    i = int(np.searchsorted(trace.times_s, from_s))
    return math.degrees(float(yaw[-1] - yaw[i]))


def test_default_body_matches_design() -> None:
    p = BodyParams()
    assert p.length_m == pytest.approx(1.68)
    assert p.mass_kg == pytest.approx(6.7)
    assert p.time_step_s == pytest.approx(1.0 / 240.0)
    assert p.max_torque_nm >= 14.0
    assert [is_yaw_joint(i) for i in range(4)] == [False, True, False, True]


def test_body_lies_flat_and_straight_at_rest(world: SimWorld) -> None:
    _settle(world, [0.0] * JOINT_COUNT, 0.5)
    links = world.link_positions()
    assert links.shape == (JOINT_COUNT + 2, 3)
    assert np.allclose(links[:, 2], 0.0325, atol=2e-3)  # resting on the floor
    assert np.allclose(links[:, 1], links[0, 1], atol=1e-3)  # a straight line behind the head
    assert np.all(np.diff(links[:, 0]) < 0.0)
    length = links[0, 0] - links[-1, 0] + (0.12 + 0.12) / 2.0
    assert length == pytest.approx(1.68, abs=0.01)


def test_positive_yaw_angle_swings_the_rear_to_the_right(world: SimWorld) -> None:
    targets = [0.0] * JOINT_COUNT
    targets[1] = math.radians(30.0)  # joint 2, the first yaw joint
    _settle(world, targets, 1.0)
    assert world.joint_angles()[1] == pytest.approx(math.radians(30.0), abs=math.radians(2.0))
    head = world.head_state()
    rot = np.array(world.lidar_pose()[1])
    tail_in_head = rot.T @ (world.link_positions()[-1] - head.position_m)
    assert tail_in_head[1] < -0.3


def test_positive_pitch_angle_lifts_the_module_behind(world: SimWorld) -> None:
    targets = [0.0] * JOINT_COUNT
    targets[14] = math.radians(20.0)  # joint 15, a pitch joint three bodies from the end
    _settle(world, targets, 1.0)
    assert world.link_positions()[-1, 2] > 0.06


def test_joint_targets_are_validated_and_clamped(world: SimWorld) -> None:
    with pytest.raises(ValueError, match="16"):
        world.set_joint_targets([0.0] * 15)
    with pytest.raises(ValueError, match="finite"):
        world.set_joint_targets([math.nan] + [0.0] * 15)
    world.set_joint_targets([0.1] * JOINT_COUNT)
    assert world.joint_targets() == pytest.approx((0.1,) * JOINT_COUNT)
    world.set_joint_targets([10.0] * JOINT_COUNT)
    assert world.joint_targets() == (BodyParams().joint_limit_rad,) * JOINT_COUNT


@pytest.mark.parametrize(
    ("amplitude_deg", "omega_t", "expected_mps"),
    [(30.0, 2.0, 0.029), (30.0, 4.0, 0.059), (20.0, 2.0, 0.018)],
)
def test_creeps_head_first_at_the_design_speed(
    world: SimWorld, amplitude_deg: float, omega_t: float, expected_mps: float
) -> None:
    trace = run_gait(world, 15.0, amplitude_deg=amplitude_deg, omega_t_radps=omega_t)
    i = int(np.searchsorted(trace.times_s, 5.0))
    d = trace.positions_m[-1] - trace.positions_m[i]
    speed = math.hypot(d[0], d[1]) / (trace.times_s[-1] - trace.times_s[i])
    assert speed == pytest.approx(expected_mps, rel=0.3)
    assert d[0] > 0.9 * math.hypot(d[0], d[1])  # forward, along the start heading (+x)
    assert abs(_heading_change_deg(trace, 5.0)) < 3.0  # u = 0 goes straight


def test_the_reversed_wave_creeps_tail_first_as_fast(world: SimWorld) -> None:
    """The navigator's back-up (onboard.control.gait ``set_reverse``): w_t < 0 in eq. 5."""
    trace = run_gait(world, 15.0, omega_t_radps=-2.0)
    i = int(np.searchsorted(trace.times_s, 5.0))
    d = trace.positions_m[-1] - trace.positions_m[i]
    speed = math.hypot(d[0], d[1]) / (trace.times_s[-1] - trace.times_s[i])
    assert speed == pytest.approx(0.029, rel=0.3)
    assert -d[0] > 0.9 * math.hypot(d[0], d[1])  # backwards, along the start heading's -x
    assert abs(_heading_change_deg(trace, 5.0)) < 3.0


def test_positive_yaw_offset_turns_clockwise_and_mirrors() -> None:
    changes = {}
    for u_deg in (10.0, -10.0):
        with SimWorld(flat_scene()) as w:
            changes[u_deg] = _heading_change_deg(run_gait(w, 20.0, yaw_offset_deg=u_deg), 5.0)
    # About -1.6 deg/s at u = +10 deg (DESIGN §7: 0.155 deg/s per degree of u).
    assert changes[10.0] < -15.0
    assert changes[-10.0] > 15.0
    assert changes[10.0] == pytest.approx(-changes[-10.0], rel=0.1)


@pytest.mark.parametrize(
    ("omega_n", "u_deg"), [(math.pi / 4.0, 20.0), (math.pi / 4.0, -20.0), (math.pi / 3.0, 20.0)]
)
def test_does_not_roll_over_in_turns(world: SimWorld, omega_n: float, u_deg: float) -> None:
    trace = run_gait(world, 15.0, omega_n_rad=omega_n, yaw_offset_deg=u_deg)
    after_ramp = trace.times_s > 2.0
    assert np.max(np.abs(trace.rpy_rad[after_ramp, 0])) < math.radians(30.0)
    assert abs(_heading_change_deg(trace, 2.0)) > 10.0  # it did turn
