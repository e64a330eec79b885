"""The SLAM's IMU track: trapezoidal gyro yaw over a sliding history, restarted after a gap,
read back by interpolation; checked against a plain list computation over long runs (the
history array wraps and grows)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from onboard.datatypes import ImuSample
from onboard.slam.imu import ImuTrack


def _sample(t: float, roll: float, pitch: float, r: float) -> ImuSample:
    return ImuSample(stamp_s=t, roll_rad=roll, pitch_rad=pitch, yaw_rad=0.0, rate_radps=(0, 0, r))


@pytest.mark.parametrize("history_s", [0.5, 30.0])
def test_track_matches_a_plain_computation_of_the_history(history_s: float) -> None:
    rng = np.random.default_rng(4)
    track = ImuTrack(history_s=history_s, max_gap_s=0.05)
    ref_t: list[float] = []
    ref_yaw: list[float] = []
    ref_roll: list[float] = []
    ref_pitch: list[float] = []
    yaw, last_rate = 0.0, 0.0
    t = 0.0
    for k in range(9000):
        t += 0.005 if k != 4000 else 0.2  # one gap: the track restarts there
        roll, pitch = rng.normal(scale=0.02, size=2)
        r = float(rng.normal(scale=0.3))
        assert track.add(_sample(t, float(roll), float(pitch), r))
        rate = r * math.cos(roll) / math.cos(pitch)
        if k == 4000:
            ref_t.clear(), ref_yaw.clear(), ref_roll.clear(), ref_pitch.clear()
        elif ref_t:
            yaw += 0.5 * (rate + last_rate) * (t - ref_t[-1])
        last_rate = rate
        ref_t.append(t), ref_yaw.append(yaw), ref_roll.append(roll), ref_pitch.append(pitch)
        while ref_t[0] < t - history_s:
            del ref_t[0], ref_yaw[0], ref_roll[0], ref_pitch[0]
        if k % 997 == 0 or k == 4000:
            assert len(track) == len(ref_t)
            t0 = max(ref_t[0], t - 0.1)
            want = float(np.interp(t, ref_t, ref_yaw) - np.interp(t0, ref_t, ref_yaw))
            assert track.yaw_change(t0, t) == want
            times = np.linspace(t0, t, 7)
            offsets = track.yaw_offsets(times, t)
            assert offsets is not None
            np.testing.assert_array_equal(
                offsets, np.interp(times, ref_t, ref_yaw) - np.interp(t, ref_t, ref_yaw)
            )
            attitude = track.attitude_at(times)
            assert attitude is not None
            np.testing.assert_array_equal(attitude[0], np.interp(times, ref_t, ref_roll))
            np.testing.assert_array_equal(attitude[1], np.interp(times, ref_t, ref_pitch))
            tilt = np.maximum(np.abs(ref_roll), np.abs(ref_pitch))
            inside = np.asarray(ref_t) >= t0
            assert track.max_tilt(t0, t) == float(tilt[inside].max())
    assert track.yaw_change(t - history_s - 1.0, t) is None  # older than the history


def test_out_of_order_and_malformed_samples_are_ignored() -> None:
    track = ImuTrack(history_s=1.0, max_gap_s=0.05)
    assert track.max_tilt(0.0, 1.0) is None and not track.covers(0.0, 0.0)
    assert track.add(_sample(1.0, 0.0, 0.0, 0.1))
    assert not track.add(_sample(1.0, 0.0, 0.0, 0.1))
    assert not track.add(_sample(0.9, 0.0, 0.0, 0.1))
    assert not track.add(_sample(1.1, math.nan, 0.0, 0.1))
    assert not track.add(_sample(1.1, 0.0, math.pi / 2, 0.1))
    assert len(track) == 1 and track.covers(1.0, 1.02) and not track.covers(1.0, 1.2)
