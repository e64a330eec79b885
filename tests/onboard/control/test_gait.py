"""Tests of onboard.control.gait (paper eq. 5)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from onboard.control.gait import CreepingGait, GaitParams
from onboard.control.rollguard import RollGuardParams
from onboard.datatypes import ImuSample

DT = 0.02


def _run(gait: CreepingGait, t0: float, t1: float, u: float = 0.0) -> np.ndarray:
    out = []
    for t in np.arange(t0, t1, DT):
        out.append(gait.targets(float(t), u))
    return np.array(out)


def test_full_amplitude_wave_matches_eq5_after_the_ramp() -> None:
    p = GaitParams(ramp_time_s=1.0, max_step_deg=90.0)
    gait = CreepingGait(p)
    gait.targets(0.0, 0.0)
    gait.start(0.0)
    _run(gait, DT, 2.0)
    t = 2.0
    q = gait.targets(t, 0.1)
    a = math.radians(p.amplitude_deg)
    n = np.arange(1, 17)
    expected_pitch = a * np.sin(gait.phase_rad + p.spatial_freq_rad * n)
    np.testing.assert_allclose(q[n % 2 == 1], expected_pitch[n % 2 == 1], atol=1e-12)
    # even joints carry the steering with the body's sign mapping (u > 0 turns left)
    np.testing.assert_allclose(q[n % 2 == 0], -0.1)
    assert gait.phase_rad == pytest.approx((p.temporal_freq_radps * t) % (2 * math.pi))


def test_positive_steering_maps_to_negative_yaw_joints_by_default() -> None:
    gait = CreepingGait(GaitParams(max_step_deg=90.0))
    q = gait.targets(0.0, math.radians(10))
    assert np.all(q[1::2] == pytest.approx(-math.radians(10)))
    gait2 = CreepingGait(GaitParams(max_step_deg=90.0, yaw_joint_sign=1))
    assert np.all(gait2.targets(0.0, 0.2)[1::2] == pytest.approx(0.2))


def test_start_ramps_and_stop_ramps_down_to_zero() -> None:
    p = GaitParams(ramp_time_s=2.0)
    gait = CreepingGait(p)
    assert gait.stopped and not gait.running
    gait.targets(0.0, 0.0)
    gait.start(0.0)
    gait.targets(1.0, 0.0)
    assert gait.amplitude_rad == pytest.approx(math.radians(p.amplitude_deg) / 2)
    gait.targets(3.0, 0.0)
    assert gait.amplitude_rad == pytest.approx(math.radians(p.amplitude_deg))
    gait.stop(3.0)
    assert not gait.running and not gait.stopped
    q = _run(gait, 3.0 + DT, 6.0)
    assert gait.stopped
    np.testing.assert_allclose(q[-1][0::2], 0.0, atol=1e-12)


def test_pause_ramps_down_but_stays_running() -> None:
    gait = CreepingGait(GaitParams(ramp_time_s=0.5))
    gait.start(0.0)
    _run(gait, 0.0, 1.0)
    gait.pause(1.0)
    _run(gait, 1.0, 2.0)
    assert gait.running and gait.paused and gait.amplitude_rad == 0.0
    gait.unpause(2.0)
    _run(gait, 2.0, 3.0)
    assert gait.amplitude_rad > 0.0


def test_temporal_frequency_change_keeps_phase_continuous() -> None:
    p = GaitParams(ramp_time_s=0.0, max_step_deg=90.0)
    gait = CreepingGait(p)
    gait.start(0.0)
    before = _run(gait, 0.0, 1.0)
    phase = gait.phase_rad
    gait.set_params(p.model_copy(update={"temporal_freq_radps": 4.0}), 1.0 - DT)
    after = gait.targets(1.0, 0.0)
    # one tick at the new frequency: the wave moved by w_t * dt, not to a new phase
    assert gait.phase_rad == pytest.approx((phase + 4.0 * DT) % (2 * math.pi))
    assert np.max(np.abs(after - before[-1])) < math.radians(30) * 4.0 * DT * 1.01


def test_speed_scale_slows_the_wave_with_no_jump() -> None:
    p = GaitParams(ramp_time_s=0.0, max_step_deg=90.0)
    gait = CreepingGait(p)
    gait.start(0.0)
    _run(gait, 0.0, 1.0)
    assert gait.speed_scale == 1.0
    phase = gait.phase_rad
    gait.set_speed_scale(0.25, 1.0 - DT)
    gait.targets(1.0, 0.0)
    assert gait.phase_rad == pytest.approx((phase + 0.25 * p.temporal_freq_radps * DT) % math.tau)
    gait.set_speed_scale(0.0, 1.0)
    still = _run(gait, 1.0 + DT, 2.0)
    assert np.ptp(still, axis=0).max() == 0.0  # at scale 0 the wave stands still
    for bad, kept in ((math.nan, 0.0), (2.0, 1.0), (-1.0, 0.0), (math.inf, 0.0)):
        gait.set_speed_scale(bad, 2.0)
        assert gait.speed_scale == kept
    gait.set_speed_scale(0.5, 2.0)
    gait.reset(2.0)
    assert gait.speed_scale == 1.0


def test_reverse_runs_the_wave_head_wards_with_no_jump() -> None:
    p = GaitParams(ramp_time_s=0.0, max_step_deg=90.0)
    gait = CreepingGait(p)
    gait.start(0.0)
    before = _run(gait, 0.0, 1.0)
    assert not gait.reverse
    phase = gait.phase_rad
    gait.set_reverse(True, 1.0 - DT)
    after = gait.targets(1.0, 0.0)
    assert gait.reverse
    # the phase now integrates -w_t dt: theta_n = A sin(-w_t t + w_n n), a head-ward wave
    assert gait.phase_rad == pytest.approx((phase - p.temporal_freq_radps * DT) % (2 * math.pi))
    assert np.max(np.abs(after - before[-1])) < math.radians(30) * 2.0 * DT * 1.01
    _run(gait, 1.0 + DT, 2.0)
    assert gait.phase_rad == pytest.approx((phase - p.temporal_freq_radps * 1.0) % (2 * math.pi))
    gait.reset(2.0)
    assert not gait.reverse


def test_spatial_frequency_and_amplitude_slew() -> None:
    p = GaitParams(ramp_time_s=1.0, spatial_freq_rate_radps=0.1)
    gait = CreepingGait(p)
    gait.start(0.0)
    _run(gait, 0.0, 2.0)
    gait.set_params(p.model_copy(update={"spatial_freq_rad": math.pi / 3}), 2.0)
    q = _run(gait, 2.0, 2.5)
    assert np.max(np.abs(np.diff(q, axis=0))) < math.radians(3.0)


def test_joint_limit_is_respected() -> None:
    p = GaitParams(amplitude_deg=30.0, joint_limit_deg=20.0 + 15.0, max_step_deg=90.0)
    gait = CreepingGait(p)
    q = gait.targets(0.0, 2.0)
    assert np.max(np.abs(q)) <= math.radians(35.0) + 1e-12


def test_invalid_params_are_refused() -> None:
    with pytest.raises(ValueError):
        GaitParams(amplitude_deg=50.0, joint_limit_deg=40.0)
    with pytest.raises(ValueError):
        GaitParams(unknown=1.0)  # type: ignore[call-arg]
    gait = CreepingGait(GaitParams())
    with pytest.raises(ValueError):
        gait.set_params(GaitParams(joint_count=8), 0.0)


def test_bad_time_and_steering_are_safe() -> None:
    gait = CreepingGait(GaitParams(max_step_deg=90.0))
    gait.start(0.0)
    a = gait.targets(1.0, 0.05)
    b = gait.targets(0.5, math.nan)  # time went back, steering not a number
    assert np.all(np.isfinite(b))
    np.testing.assert_allclose(a, b)
    c = gait.targets(math.inf, math.inf)
    assert np.all(np.isfinite(c))


_ops = st.one_of(
    st.tuples(
        st.just("tick"),
        st.floats(-0.1, 0.5),
        st.floats(allow_nan=True, allow_infinity=True, width=32),
    ),
    st.tuples(st.just("start"), st.floats(0.0, 0.1), st.just(0.0)),
    st.tuples(st.just("stop"), st.floats(0.0, 0.1), st.just(0.0)),
    st.tuples(st.just("params"), st.floats(0.0, 0.1), st.floats(0.0, 1.0)),
)


@settings(max_examples=150, deadline=None)
@given(
    ops=st.lists(_ops, min_size=1, max_size=60),
    max_step=st.floats(0.1, 10.0),
)
def test_no_joint_target_ever_jumps_more_than_the_step_limit(
    ops: list[tuple[str, float, float]], max_step: float
) -> None:
    base = GaitParams(max_step_deg=max_step, ramp_time_s=0.0)
    gait = CreepingGait(base)
    limit = math.radians(base.joint_limit_deg)
    step = math.radians(max_step)
    t = 0.0
    prev = gait.last_targets()
    for kind, dt, value in ops:
        t += dt
        if kind == "tick":
            q = gait.targets(t, value)
            assert q.shape == (16,)
            assert np.all(np.isfinite(q))
            assert np.all(np.abs(q - prev) <= step + 1e-12)
            assert np.all(np.abs(q) <= limit + 1e-12)
            prev = q
        elif kind == "start":
            gait.start(t)
        elif kind == "stop":
            gait.stop(t)
        else:
            gait.set_params(
                base.model_copy(
                    update={
                        "amplitude_deg": 60.0 * value,
                        "temporal_freq_radps": 10.0 * value,
                        "spatial_freq_rad": math.pi * (value - 0.5),
                    }
                ),
                t,
            )


def _imu(t: float, roll_deg: float) -> ImuSample:
    return ImuSample(t, math.radians(roll_deg), 0.0, 0.0)


def test_a_large_head_roll_ramps_the_wave_down_and_a_calm_head_resumes_it() -> None:
    p = GaitParams(
        ramp_time_s=2.0,
        roll_guard=RollGuardParams(trip_deg=15.0, release_deg=6.0, hold_s=1.0, ramp_down_s=0.5),
    )
    gait = CreepingGait(p)
    gait.start(0.0)
    for t in np.arange(0.0, 3.0, DT):
        gait.targets(float(t), 0.1, _imu(float(t), 2.0))
    assert gait.amplitude_rad == pytest.approx(math.radians(p.amplitude_deg))
    for t in np.arange(3.0, 3.5 + DT / 2, DT):
        q = gait.targets(float(t), 0.1, _imu(float(t), 18.0))
    assert gait.roll_guard.tripped and gait.amplitude_rad == pytest.approx(0.0, abs=1e-9)
    assert gait.running and not gait.paused  # the mission's state is untouched
    np.testing.assert_allclose(q[1::2], -0.1)  # the yaw joints keep the steering
    for t in np.arange(3.5 + DT, 4.4, DT):
        gait.targets(float(t), 0.1, _imu(float(t), 3.0))
    assert gait.amplitude_rad == 0.0  # still inside the hold time
    for t in np.arange(4.6, 6.0, DT):
        gait.targets(float(t), 0.1, _imu(float(t), 3.0))
    assert not gait.roll_guard.tripped and gait.amplitude_rad > 0.0


def test_without_an_imu_sample_the_guard_keeps_its_state() -> None:
    gait = CreepingGait(GaitParams(ramp_time_s=0.5))
    gait.start(0.0)
    _run(gait, 0.0, 1.0)
    gait.targets(1.0, 0.0, _imu(1.0, 40.0))
    _run(gait, 1.0 + DT, 3.0)  # no samples: stays tripped, no release without evidence
    assert gait.roll_guard.tripped and gait.amplitude_rad == 0.0
    gait.reset(3.0)
    assert not gait.roll_guard.tripped


def _running(t_end: float) -> tuple[CreepingGait, np.ndarray]:
    gait = CreepingGait(GaitParams())
    gait.start(0.0)
    out = np.zeros(GaitParams().joint_count)
    for k in range(int(t_end / 0.02) + 1):
        out = gait.targets(k * 0.02, 0.05)
    return gait, out


def test_a_held_wave_goes_on_from_the_held_posture() -> None:
    """Held for 4 s (an e-stop, a fault), the wave resumes where it stood: the first targets
    after the hold are the held ones and the next differ by one tick's motion, not a jump."""
    gait, held = _running(5.0)
    phase, amplitude = gait.phase_rad, gait.amplitude_rad
    gait.stop(5.0)
    gait.hold(5.0)
    for t in (6.0, 7.5, 8.9):  # stopped and held: the posture stays, no wave runs down
        assert np.allclose(gait.targets(t, 0.05), held, atol=1e-12)
    gait.start(9.0)
    after = gait.targets(9.0, 0.05)
    assert np.allclose(after, held, atol=1e-12)
    assert gait.phase_rad == pytest.approx(phase, abs=1e-12)
    assert gait.amplitude_rad == pytest.approx(amplitude)
    step = np.max(np.abs(gait.targets(9.02, 0.05) - after))
    assert step < math.radians(1.5)  # one tick of the wave, well inside the 3 degree limit


def test_without_the_hold_the_wave_jumps_by_the_time_held() -> None:
    """The peer of the test above: the same 4 s gap with no hold moves the phase by w_t * 4 s
    and the targets change by the whole step limit on the first tick."""
    gait, held = _running(5.0)
    gait.stop(5.0)
    gait.start(9.0)
    after = gait.targets(9.0, 0.05)
    assert np.max(np.abs(after - held)) == pytest.approx(math.radians(3.0))


def test_rebase_keeps_the_wave_and_steps_from_the_measured_angles() -> None:
    gait, held = _running(5.0)
    gait.hold(5.0)
    measured = held + math.radians(1.0)
    gait.rebase(measured)
    first = gait.targets(7.0, 0.05)
    assert np.max(np.abs(first - measured)) <= math.radians(3.0) + 1e-12
    assert np.allclose(first, held, atol=math.radians(1.0) + 1e-12)
    with pytest.raises(ValueError):
        gait.rebase(np.zeros(3))
