"""CARMEN and MINES log readers: geometry, invalid returns, odometry, malformed lines."""

from __future__ import annotations

import io
import math
from pathlib import Path

import numpy as np
import pytest

from onboard.tools.logformats import LogFormatError, LogStats, iter_carmen, iter_mines, read_log

# ../shared beside the checkout (as CI lays it out).
DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"


def test_carmen_flaser_beams_span_180_degrees_and_30_m_is_invalid() -> None:
    ranges = " ".join(["1.5", "30.00", "2.0", "2.5"])
    text = f"# comment\nFLASER 4 {ranges} 1.0 2.0 0.5 1.0 2.0 0.5 12.5 host 12.6\n"
    (rec,) = list(iter_carmen(io.StringIO(text)))
    assert rec.scan.stamp_s == 12.5
    np.testing.assert_allclose(rec.scan.angles_rad[[0, -1]], [-math.pi / 2, math.pi / 2])
    assert math.isnan(rec.scan.ranges_m[1]) and rec.scan.ranges_m[0] == 1.5
    assert rec.odometry is not None and rec.odometry.yaw_rad == 0.5


def test_carmen_robotlaser_and_rawlaser_with_odom() -> None:
    n = 3
    rl = (
        f"ROBOTLASER1 0 -1.0 2.0 1.0 8.0 0.01 0 {n} 1 2 3 0 "
        "1.1 0.0 0.0 1.0 0.0 0.0 0 0 0 0 0 7.0 host 7.1\n"
    )
    raw = "ODOM 3.0 4.0 0.2 0 0 0 8.0 h 8.0\n"
    raw += f"RAWLASER1 0 -1.0 2.0 1.0 8.0 0.01 0 {n} 1 9 3 0 9.0 h 9\n"
    recs = list(iter_carmen(io.StringIO(rl + raw)))
    assert len(recs) == 2
    np.testing.assert_allclose(recs[0].scan.angles_rad, [-1.0, 0.0, 1.0])
    assert recs[0].laser_offset.x_m == pytest.approx(0.1)
    assert math.isnan(recs[1].scan.ranges_m[1])
    assert recs[1].odometry is not None and recs[1].odometry.x_m == 3.0


def test_malformed_lines_are_skipped_and_counted() -> None:
    text = "FLASER 4 1 2\nFLASER x\nFLASER 2 1.0 1.0 0 0 0 0 0 0 3.0 h 3.0\n"
    stats = LogStats()
    recs = list(iter_carmen(io.StringIO(text), stats))
    assert len(recs) == 1 and stats.skipped == 2 and stats.problems


def test_mines_line_geometry_zero_is_no_return_and_odometry_integrates_ticks() -> None:
    n = 682
    head = "1000000 0 {l} {r} " + " ".join(["0"] * 20)
    ranges = ["0"] + ["1000"] * (n - 1)
    lines = [
        head.format(l=0, r=0) + " " + " ".join(ranges) + " 0",
        head.format(l=2000, r=2000) + " " + " ".join(ranges) + " 0",
    ]
    recs = list(iter_mines(io.StringIO("\n".join(lines))))
    assert len(recs) == 2
    scan = recs[0].scan
    assert scan.beam_count == n and math.isnan(scan.ranges_m[0]) and scan.ranges_m[1] == 1.0
    np.testing.assert_allclose(scan.angles_rad[[0, -1]], np.radians([-120.0, 120.0]))
    assert recs[0].laser_offset.x_m == pytest.approx(0.145)
    assert recs[1].odometry is not None
    assert recs[1].odometry.x_m == pytest.approx(2 * math.pi * 0.077)


def test_files_without_scans_raise(tmp_path: Path) -> None:
    (tmp_path / "e.log").write_text("# nothing\n")
    with pytest.raises(LogFormatError):
        read_log(tmp_path / "e.log", "carmen")
    with pytest.raises(LogFormatError):
        read_log(tmp_path / "none.log", "mines")
    with pytest.raises(LogFormatError):
        read_log(tmp_path / "e.log", "rosbag")


@pytest.mark.skipif(not DATA.exists(), reason="shared data folder not present")
def test_the_real_logs_read_completely() -> None:
    assert len(read_log(DATA / "mines_exp1.dat", "mines")) == 756
    assert len(read_log(DATA / "mines_exp2.dat", "mines")) == 641
    stats = LogStats()
    assert len(read_log(DATA / "intel_lab_decimated.clf", "carmen", stats)) == 2726
    assert stats.skipped == 0
