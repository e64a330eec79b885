"""The IMU's part in the SLAM: gyro yaw between scans and the head's tilt for gating.

The head's yaw rate in the world follows from the body rates (p, q, r) and the ZYX Euler angles
as ψ̇ = (q·sin φ + r·cos φ) / cos θ (φ roll, θ pitch). It is integrated into a yaw track kept for
a few seconds, from which the SLAM reads the yaw change between two scans (to seed the matcher)
and the yaw at every beam time (to undo motion distortion). The LiDAR sees a plane only while
the head's roll and pitch stay within a limit (DESIGN §6: ±1.5°); scans taken beyond it are not
used to update the map.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from onboard.datatypes import FloatArray, ImuSample


class ImuTrack:
    """A short history of the integrated gyro yaw and the tilt, times in service-clock seconds."""

    def __init__(self, history_s: float, max_gap_s: float) -> None:
        self._history_s = history_s
        self._max_gap_s = max_gap_s
        self._t: deque[float] = deque()
        self._yaw: deque[float] = deque()
        self._tilt: deque[float] = deque()
        self._roll: deque[float] = deque()
        self._pitch: deque[float] = deque()
        self._yaw_int = 0.0
        self._last_rate = 0.0

    def __len__(self) -> int:
        return len(self._t)

    def add(self, sample: ImuSample) -> bool:
        """Add one sample; returns False (and ignores it) if it is malformed or out of order."""
        values = (sample.stamp_s, sample.roll_rad, sample.pitch_rad, *sample.rate_radps)
        if not all(math.isfinite(v) for v in values):
            return False
        if abs(sample.roll_rad) > math.pi or abs(sample.pitch_rad) >= math.pi / 2:
            return False
        t = sample.stamp_s
        roll, pitch = sample.roll_rad, sample.pitch_rad
        _, q, r = sample.rate_radps
        rate = (q * math.sin(roll) + r * math.cos(roll)) / math.cos(pitch)
        if self._t:
            dt = t - self._t[-1]
            if dt <= 0.0:
                return False
            if dt > self._max_gap_s:
                # A gap: the yaw track restarts (nothing is known across it).
                self._t.clear()
                self._yaw.clear()
                self._tilt.clear()
                self._roll.clear()
                self._pitch.clear()
            else:
                # Trapezoidal integration of the yaw rate.
                self._yaw_int += 0.5 * (rate + self._last_rate) * dt
        self._last_rate = rate
        self._t.append(t)
        self._yaw.append(self._yaw_int)
        self._tilt.append(max(abs(roll), abs(pitch)))
        self._roll.append(roll)
        self._pitch.append(pitch)
        while self._t and self._t[0] < t - self._history_s:
            self._t.popleft()
            self._yaw.popleft()
            self._tilt.popleft()
            self._roll.popleft()
            self._pitch.popleft()
        return True

    def covers(self, t0: float, t1: float) -> bool:
        """True if the track spans [t0, t1] (within the allowed gap at either end)."""
        if not self._t:
            return False
        slack = self._max_gap_s
        return self._t[0] - slack <= min(t0, t1) and max(t0, t1) <= self._t[-1] + slack

    def yaw_change(self, t0: float, t1: float) -> float | None:
        """Yaw turned from t0 to t1 (rad, counter-clockwise positive), or None if not covered."""
        if not self.covers(t0, t1):
            return None
        ts = np.fromiter(self._t, dtype=np.float64, count=len(self._t))
        ys = np.fromiter(self._yaw, dtype=np.float64, count=len(self._yaw))
        y0, y1 = np.interp([t0, t1], ts, ys)
        return float(y1 - y0)

    def yaw_offsets(self, times_s: FloatArray, reference_s: float) -> FloatArray | None:
        """Yaw at each time minus the yaw at ``reference_s`` (rad), or None if not covered."""
        if times_s.size == 0 or not self.covers(float(times_s.min()), float(times_s.max())):
            return None
        if not self.covers(reference_s, reference_s):
            return None
        ts = np.fromiter(self._t, dtype=np.float64, count=len(self._t))
        ys = np.fromiter(self._yaw, dtype=np.float64, count=len(self._yaw))
        ref = float(np.interp(reference_s, ts, ys))
        return np.interp(times_s, ts, ys) - ref

    def attitude_at(self, times_s: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """(roll, pitch) in rad at each time, interpolated; None if the track does not cover
        the times."""
        if times_s.size == 0 or not self.covers(float(times_s.min()), float(times_s.max())):
            return None
        ts = np.fromiter(self._t, dtype=np.float64, count=len(self._t))
        roll = np.fromiter(self._roll, dtype=np.float64, count=len(self._roll))
        pitch = np.fromiter(self._pitch, dtype=np.float64, count=len(self._pitch))
        return np.interp(times_s, ts, roll), np.interp(times_s, ts, pitch)

    def max_tilt(self, t0: float, t1: float) -> float | None:
        """Largest |roll| or |pitch| (rad) seen in [t0, t1], or the nearest sample's within the
        allowed gap; None if there is no sample near the interval."""
        if not self._t:
            return None
        ts = np.fromiter(self._t, dtype=np.float64, count=len(self._t))
        tilt = np.fromiter(self._tilt, dtype=np.float64, count=len(self._tilt))
        lo, hi = min(t0, t1), max(t0, t1)
        inside = (ts >= lo) & (ts <= hi)
        if inside.any():
            return float(tilt[inside].max())
        nearest = int(np.argmin(np.minimum(np.abs(ts - lo), np.abs(ts - hi))))
        if min(abs(ts[nearest] - lo), abs(ts[nearest] - hi)) > self._max_gap_s:
            return None
        return float(tilt[nearest])
