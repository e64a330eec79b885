"""How well each map level constrains the scan matcher's steps, over a whole mission.

Runs a scene (or the fault mission of tests/simbackend/test_fault_missions.py) with the real
service and records every Gauss-Newton linearisation of the scan matcher: its level, the
smallest eigenvalue of H in end points (onboard.slam.matcher: rotation as arc length at the
points' RMS range, times the cell size squared) and the squared residual per point; and, per
scan, how far the prediction and the match were from the true LiDAR position. Prints the
distribution per level, how many linearisations fall below ``min_constraint_points`` (the
directions the matcher does not step along), and the scans of a time window.

    python -m bench.matcher_levels open --seed 1
    python -m bench.matcher_levels faults --window 31.9 34.5

(A diagnostic: it wraps the matcher's module functions, so it runs the SLAM a little slower.)
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from onboard.slam import hector, matcher
from onboard.slam.params import SlamParams
from simbackend import mission
from simbackend.scenes import load_scene

LINS: list[tuple[float, float, float]] = []  # (cell size m, smallest eigenvalue in points, rss/n)
MATCHES: list[tuple[np.ndarray, np.ndarray]] = []  # (start, result) per match_scan
TRUTH: dict[str, np.ndarray] = {}
STAMPS: list[tuple[float, int, bool]] = []  # (scan stamp, index into MATCHES or -1, accepted)


def _recording_linearise(grid: Any, px: Any, py: Any, pose: Any) -> Any:
    out = _linearise(grid, px, py, pose)
    hess, _, resid, _ = out
    arm = math.sqrt(float(px @ px + py @ py) / max(1, px.shape[0])) or 1.0
    scale = np.array([1.0, 1.0, 1.0 / arm])
    lam = float(np.linalg.eigvalsh(hess * np.outer(scale, scale))[0])
    res = grid.resolution_m
    LINS.append((res, lam * res * res, float(resid @ resid) / max(1, px.shape[0])))
    return out


def _recording_match_scan(levels: Any, points: Any, start: Any, **kw: Any) -> Any:
    result = _match_scan(levels, points, start, **kw)
    MATCHES.append((np.array(start), result.pose.copy()))
    return result


def _recording_process(self: Any, scan: Any, motion_prior: Any = None) -> Any:
    n = len(MATCHES)
    update = _process(self, scan, motion_prior)
    STAMPS.append((update.stamp_s, n if len(MATCHES) > n else -1, update.match_ok))
    return update


def _recording_truth(service: Any, rig: Any, rec: Any) -> None:
    gt = rig.ground_truth()
    TRUTH.update(t=gt.time_s, x=gt.x_m, y=gt.y_m)
    _against_truth(service, rig, rec)


_linearise = matcher._linearise
_match_scan = hector.match_scan
_process = hector.HectorSlam.process_scan
_against_truth = mission._slam_against_truth


def _faults_scene() -> Any:
    from tests.simbackend.test_fault_missions import SCENE

    path = Path(tempfile.mkdtemp()) / "faults.toml"
    path.write_text(SCENE, encoding="utf-8")
    return load_scene(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", help="a scene name or file, or 'faults' (the fault mission, seed 2)")
    ap.add_argument("--seed", type=int, default=None)
    ap.add_argument("--window", type=float, nargs=2, default=None, metavar=("T0", "T1"))
    args = ap.parse_args()
    matcher._linearise = _recording_linearise  # type: ignore[assignment]
    hector.match_scan = _recording_match_scan  # type: ignore[assignment]
    hector.HectorSlam.process_scan = _recording_process  # type: ignore[method-assign]
    mission._slam_against_truth = _recording_truth  # type: ignore[assignment]
    if args.scene == "faults":
        scene, seed = _faults_scene(), 2 if args.seed is None else args.seed
    else:
        scene, seed = load_scene(args.scene), 1 if args.seed is None else args.seed
    report = mission.run_mission(scene, mission.MissionOptions(seed=seed)).report
    print(f"{args.scene} seed {seed}: success {report['success']}, SLAM ATE {report['slam_ate_m']}")
    # (a tree before the floor existed: the default it has since)
    floor = getattr(SlamParams(), "min_constraint_points", 0.01)
    arr = np.array(LINS)
    print(f"linearisations: {arr.shape[0]}; smallest eigenvalue of H in end points, per level")
    for res in sorted(set(arr[:, 0]), reverse=True):
        q = arr[arr[:, 0] == res, 1]
        print(
            f"  {res:.3f} m cells: {q.size} lins, min {q.min():.3g}, p0.1 "
            f"{np.percentile(q, 0.1):.3g}, p1 {np.percentile(q, 1):.3g}, median "
            f"{np.median(q):.3g}; below the floor ({floor:g}): {np.count_nonzero(q < floor)}"
        )
    if args.window is None or not TRUTH:
        return
    t0, t1 = args.window
    print("stamp s  accepted  prediction / match off the truth (cm)")
    for stamp, k, ok in STAMPS:
        if not t0 <= stamp <= t1 or k < 0:
            continue
        tx = float(np.interp(stamp, TRUTH["t"], TRUTH["x"]))
        ty = float(np.interp(stamp, TRUTH["t"], TRUTH["y"]))
        start, pose = MATCHES[k]
        pe = 100 * math.hypot(start[0] - tx, start[1] - ty)
        me = 100 * math.hypot(pose[0] - tx, pose[1] - ty)
        print(f"{stamp:7.2f}  {'yes' if ok else 'no ':3}       {pe:5.1f} / {me:5.1f}")


if __name__ == "__main__":
    main()
