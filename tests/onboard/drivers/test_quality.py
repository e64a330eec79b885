"""The data-quality monitors (onboard/drivers/quality.py): pure, time passed in."""

from __future__ import annotations

from onboard.drivers.quality import Corruption, DetectionParams, ScanQuality

P = DetectionParams(lidar_min_returns=50, lidar_blind_s=1.0, lidar_mismatch_s=2.0)


def test_a_lidar_with_too_few_returns_for_long_enough_is_blind_then_clears() -> None:
    q = ScanQuality(P)
    assert not q.blind(100.0)  # no scan yet: the staleness rule's business
    for k in range(10):
        q.observe(0.1 * k, 800, True)
    for k in range(10, 30):  # an open hall from 1.0 s on
        q.observe(0.1 * k, 12, False)
        assert q.blind(0.1 * k) == (0.1 * k - 0.9 > 1.0 + 1e-9)
    assert q.blind(2.9) and not q.mismatched(2.9)  # blind, not also mismatched
    q.observe(3.0, 800, True)
    assert not q.blind(3.0)


def test_scans_that_no_longer_match_fault_after_the_configured_time() -> None:
    q = ScanQuality(P)
    q.observe(0.0, 800, True)
    for k in range(1, 30):
        q.observe(0.1 * k, 800, False)
    assert not q.mismatched(1.9)
    assert q.mismatched(2.1)
    q.observe(3.0, 800, True)
    assert not q.mismatched(3.0)


def test_corruption_share_over_the_window_degrades_then_faults() -> None:
    c = Corruption("lidar", DetectionParams(corruption_window_s=1.0))
    nodes = bad = 0
    for k in range(20):  # clean: 1600 nodes a tick
        nodes += 1600
        c.observe(0.1 * k, {"nodes": nodes, "bad_nodes": bad, "dropped_bytes": 0})
    assert c.share == 0.0 and not c.degraded
    for k in range(20, 40):  # a fifth of the nodes bad
        nodes += 1280
        bad += 320
        c.observe(0.1 * k, {"nodes": nodes, "bad_nodes": bad, "dropped_bytes": 0})
    assert c.faulted and c.degraded
    assert abs(c.share - 0.2) < 1e-9
    # a new driver session restarts its counters: no negative share, a fresh window
    c.observe(4.0, {"nodes": 100, "bad_nodes": 0, "dropped_bytes": 0})
    assert c.share == 0.0


def test_the_fpga_tolerates_a_few_lost_exchanges() -> None:
    c = Corruption("fpga", DetectionParams())
    c.observe(0.0, {"exchanges": 0, "crc_errors": 0, "lost_frames": 0})
    c.observe(1.0, {"exchanges": 43, "crc_errors": 7, "lost_frames": 0})
    assert c.degraded and not c.faulted
    c.observe(2.0, {"exchanges": 50, "crc_errors": 50, "lost_frames": 0})
    assert c.faulted
