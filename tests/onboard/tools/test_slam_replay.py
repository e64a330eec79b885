"""The slam-replay tool on the real logs (a subset of scans, to stay fast)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from onboard.mapstore import load_map
from onboard.tools.slam_replay import main

# ../shared beside the checkout (as CI lays it out).
DATA = Path(__file__).resolve().parents[3].parent / "shared" / "data"
pytestmark = pytest.mark.skipif(not DATA.exists(), reason="shared data folder not present")


@pytest.mark.parametrize(
    ("name", "fmt", "extra"),
    [
        ("mines_exp1.dat", "mines", []),
        ("intel_lab_decimated.clf", "carmen", ["--odometry"]),
    ],
)
def test_replay_writes_map_trajectory_and_plot(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], name: str, fmt: str, extra: list[str]
) -> None:
    args = [str(DATA / name), "--format", fmt, "--max-scans", "250"]
    args += ["--map-out", str(tmp_path / "m.yaml"), "--trajectory-out", str(tmp_path / "t.csv")]
    args += ["--plot", str(tmp_path / "m.png"), *extra]
    assert main(args) == 0
    out = capsys.readouterr().out
    assert "scans processed: 250" in out and "p95" in out and "final pose" in out
    lines = (tmp_path / "t.csv").read_text().splitlines()
    assert lines[0] == "scan_index,x_m,y_m,yaw_rad" and len(lines) == 251
    traj = np.loadtxt(tmp_path / "t.csv", delimiter=",", skiprows=1)
    assert np.all(np.isfinite(traj)) and np.all(np.abs(np.diff(traj[:, 1:3], axis=0)) < 1.0)
    view = load_map(tmp_path / "m.yaml")
    assert view.occupied().sum() > 500
    assert (tmp_path / "m.png").read_bytes()[:4] == b"\x89PNG"
    share = float(out.split("map consistency: ")[1].split("%")[0])
    assert share > 80.0


def test_bad_log_is_a_one_line_error(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    (tmp_path / "bad.log").write_text("nothing useful\n")
    code = main(
        [
            str(tmp_path / "bad.log"),
            "--format",
            "mines",
            "--map-out",
            str(tmp_path / "m.yaml"),
            "--trajectory-out",
            str(tmp_path / "t.csv"),
        ]
    )
    assert code == 1 and "error:" in capsys.readouterr().err
