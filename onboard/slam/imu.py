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

import numpy as np

from onboard.datatypes import FloatArray, ImuSample

_COLUMNS = 5  # time, integrated yaw, tilt, roll, pitch


class ImuTrack:
    """A short history of the integrated gyro yaw and the tilt, times in service-clock seconds.

    The history lives in one float64 array, a row per quantity and a column per sample; the
    live samples are the columns ``[_lo, _hi)``, so a scan reads them as views without copying.
    """

    def __init__(self, history_s: float, max_gap_s: float) -> None:
        self._history_s = history_s
        self._max_gap_s = max_gap_s
        self._buf: FloatArray = np.empty((_COLUMNS, 1024), dtype=np.float64)
        self._lo = 0
        self._hi = 0
        self._yaw_int = 0.0
        self._last_rate = 0.0

    def __len__(self) -> int:
        return self._hi - self._lo

    @property
    def _t(self) -> FloatArray:
        return self._buf[0, self._lo : self._hi]

    def _column(self, row: int) -> FloatArray:
        return self._buf[row, self._lo : self._hi]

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
        buf = self._buf
        if self._hi > self._lo:
            dt = t - float(buf[0, self._hi - 1])
            if dt <= 0.0:
                return False
            if dt > self._max_gap_s:
                # A gap: the yaw track restarts (nothing is known across it).
                self._lo = self._hi = 0
            else:
                # Trapezoidal integration of the yaw rate.
                self._yaw_int += 0.5 * (rate + self._last_rate) * dt
        self._last_rate = rate
        if self._hi == buf.shape[1]:
            buf = self._make_room()
        i = self._hi
        buf[0, i] = t
        buf[1, i] = self._yaw_int
        buf[2, i] = max(abs(roll), abs(pitch))
        buf[3, i] = roll
        buf[4, i] = pitch
        self._hi = i + 1
        oldest = t - self._history_s
        lo = self._lo
        while lo < self._hi and buf[0, lo] < oldest:
            lo += 1
        self._lo = lo
        return True

    def _make_room(self) -> FloatArray:
        """Move the live samples to the front (doubling the array if they fill half of it)."""
        live = self._hi - self._lo
        buf = self._buf
        if 2 * live > buf.shape[1]:
            buf = np.empty((_COLUMNS, 2 * buf.shape[1]), dtype=np.float64)
        buf[:, :live] = self._buf[:, self._lo : self._hi]
        self._buf, self._lo, self._hi = buf, 0, live
        return buf

    def covers(self, t0: float, t1: float) -> bool:
        """True if the track spans [t0, t1] (within the allowed gap at either end)."""
        if self._hi == self._lo:
            return False
        slack = self._max_gap_s
        first, last = float(self._buf[0, self._lo]), float(self._buf[0, self._hi - 1])
        return first - slack <= min(t0, t1) and max(t0, t1) <= last + slack

    def yaw_change(self, t0: float, t1: float) -> float | None:
        """Yaw turned from t0 to t1 (rad, counter-clockwise positive), or None if not covered."""
        if not self.covers(t0, t1):
            return None
        ts, ys = self._t, self._column(1)
        y0, y1 = np.interp([t0, t1], ts, ys)
        return float(y1 - y0)

    def yaw_offsets(self, times_s: FloatArray, reference_s: float) -> FloatArray | None:
        """Yaw at each time minus the yaw at ``reference_s`` (rad), or None if not covered."""
        if times_s.size == 0 or not self.covers(float(times_s.min()), float(times_s.max())):
            return None
        if not self.covers(reference_s, reference_s):
            return None
        ts, ys = self._t, self._column(1)
        ref = float(np.interp(reference_s, ts, ys))
        return np.interp(times_s, ts, ys) - ref

    def attitude_at(self, times_s: FloatArray) -> tuple[FloatArray, FloatArray] | None:
        """(roll, pitch) in rad at each time, interpolated; None if the track does not cover
        the times."""
        if times_s.size == 0 or not self.covers(float(times_s.min()), float(times_s.max())):
            return None
        ts, roll, pitch = self._t, self._column(3), self._column(4)
        return np.interp(times_s, ts, roll), np.interp(times_s, ts, pitch)

    def max_tilt(self, t0: float, t1: float) -> float | None:
        """Largest |roll| or |pitch| (rad) seen in [t0, t1], or the nearest sample's within the
        allowed gap; None if there is no sample near the interval."""
        if self._hi == self._lo:
            return None
        ts, tilt = self._t, self._column(2)
        lo, hi = min(t0, t1), max(t0, t1)
        inside = (ts >= lo) & (ts <= hi)
        if inside.any():
            return float(tilt[inside].max())
        nearest = int(np.argmin(np.minimum(np.abs(ts - lo), np.abs(ts - hi))))
        if min(abs(ts[nearest] - lo), abs(ts[nearest] - hi)) > self._max_gap_s:
            return None
        return float(tilt[nearest])
