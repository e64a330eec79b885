"""Faults a device's liveness does not show: data that arrives but is no use.

A LiDAR that spins in an open hall or behind a dirty window delivers revolutions on time, so
no staleness rule fires, yet its scans hold too few returns to localise on; one whose stream
is corrupted delivers scans that no longer match the map. Either way the SLAM holds a wrong
pose and the robot creeps blind. And the drivers' decoders count corrupted bytes and frames
that nobody reads. The pure monitors here turn these into verdicts, with the time passed in
(seconds on the service's clock):

- :class:`ScanQuality`: ``blind`` when no scan of the last ``lidar_blind_s`` had
  ``lidar_min_returns`` usable returns; ``mismatched`` when no scan of the last
  ``lidar_mismatch_s`` was accepted by the scan matcher (while scans arrive).
- :class:`Corruption`: the share of a device's stream lost to corruption over the last
  ``corruption_window_s``, from its health counters; ``degraded`` above
  ``corruption_degraded_share`` (an event), ``faulted`` above ``corruption_fault_share``
  (``fpga_corruption_fault_share`` for the FPGA's exchanges).

Each verdict clears by itself when the data is good again; the robot stays in FAULT until the
operator resumes (the navigator's rule for every fault).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping

from pydantic import BaseModel, ConfigDict, Field


class DetectionParams(BaseModel):
    """Thresholds of the data-quality faults (``[service.detection]``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    lidar_min_returns: int = Field(
        60, ge=1, description="a scan with fewer usable returns (finite, in range) is blind"
    )
    lidar_blind_s: float = Field(
        1.5, gt=0.0, allow_inf_nan=False, description="blind scans for this long: a fault"
    )
    lidar_mismatch_s: float = Field(
        2.0,
        gt=0.0,
        allow_inf_nan=False,
        description="no scan accepted by the scan matcher for this long: a fault",
    )
    corruption_window_s: float = Field(1.0, gt=0.0, allow_inf_nan=False)
    corruption_degraded_share: float = Field(
        0.005, gt=0.0, lt=1.0, description="share of a stream corrupted: degraded (an event)"
    )
    corruption_fault_share: float = Field(
        0.05, gt=0.0, lt=1.0, description="share of a serial stream corrupted: a fault"
    )
    fpga_corruption_fault_share: float = Field(
        0.5,
        gt=0.0,
        lt=1.0,
        description="share of FPGA exchanges lost or corrupted: a fault (each exchange is "
        "superseded by the next, 20 ms later: a few lost cost nothing)",
    )


class ScanQuality:
    """Blind and mismatched LiDAR verdicts from each scan's returns and match outcome."""

    def __init__(self, params: DetectionParams) -> None:
        self.params = params
        # the last scan with enough returns, the last the matcher accepted; judged from the
        # first scan on (no scan at all is the staleness rule's business)
        self._last_sighted_s = math.inf
        self._last_matched_s = math.inf
        self.usable_returns = 0

    def observe(self, stamp_s: float, usable_returns: int, match_ok: bool) -> None:
        if math.isinf(self._last_sighted_s):
            self._last_sighted_s = self._last_matched_s = stamp_s
        self.usable_returns = usable_returns
        if usable_returns >= self.params.lidar_min_returns:
            self._last_sighted_s = stamp_s
            if match_ok:
                self._last_matched_s = stamp_s

    def blind(self, now_s: float) -> bool:
        return now_s - self._last_sighted_s > self.params.lidar_blind_s

    def mismatched(self, now_s: float) -> bool:
        """No accepted match for ``lidar_mismatch_s`` although the scans had returns enough
        (a blind LiDAR is reported as blind, not as mismatched)."""
        if self.blind(now_s):
            return False
        return now_s - self._last_matched_s > self.params.lidar_mismatch_s


def corruption_counts(device: str, counters: Mapping[str, int]) -> tuple[int, int]:
    """(corrupted, total) units of a device's stream from its health counters: bytes for the
    serial devices (a LiDAR node is 5 bytes, an IMU frame 11), exchanges for the FPGA."""
    c = counters.get
    if device == "lidar":
        bad = c("dropped_bytes", 0) + 5 * (c("bad_nodes", 0) + c("bad_descriptors", 0))
        return bad, bad + 5 * c("nodes", 0)
    if device == "imu":
        bad = c("dropped_bytes", 0) + 11 * c("bad_checksums", 0)
        return bad, bad + 11 * c("frames", 0)
    bad = c("crc_errors", 0) + c("lost_frames", 0)
    return bad, max(bad, c("exchanges", 0) + bad)


class Corruption:
    """A device's corrupted share over a sliding window, from cumulative counters."""

    def __init__(self, device: str, params: DetectionParams) -> None:
        self.device = device
        self.params = params
        self._history: deque[tuple[float, int, int]] = deque()
        self.share = 0.0

    def observe(self, now_s: float, counters: Mapping[str, int]) -> float:
        """Take the counters at ``now_s``; returns the share over the window (0 when the
        stream carried nothing). Counters that went down (a new driver session) restart it."""
        bad, total = corruption_counts(self.device, counters)
        if self._history and (bad < self._history[-1][1] or total < self._history[-1][2]):
            self._history.clear()
        self._history.append((now_s, bad, total))
        horizon = now_s - self.params.corruption_window_s
        while len(self._history) > 2 and self._history[1][0] <= horizon:
            self._history.popleft()
        _, bad0, total0 = self._history[0]
        moved = total - total0
        self.share = (bad - bad0) / moved if moved > 0 else 0.0
        return self.share

    @property
    def degraded(self) -> bool:
        return self.share > self.params.corruption_degraded_share

    @property
    def faulted(self) -> bool:
        p = self.params
        limit = p.fpga_corruption_fault_share if self.device == "fpga" else p.corruption_fault_share
        return self.share > limit
