"""Benchmark: path tracking in pybullet, the paper's laws beside our default configuration.

Runs simbackend.tracking's closed loop (SimWorld at 240 Hz, control at 50 Hz, ground-truth head
pose for the SLAM, IMU noise 0.1 deg on roll/pitch) on five courses: a straight line started
0.3 m off, a 1.5 m-radius arc, an S-curve, and 90-degree left and right turns onto a 1.0 m
radius from a straight (the planner's arcs). Prints mean / p95 / max cross-track error of the
head (from first coming within 5 cm of the path until arrival) and max |head roll| over the
run; then other starts and tight arcs, the same courses steered on a noisy pose held at 10 Hz,
the head roll in constant turns with the DESIGN §7 gait (w_n = pi/4) beside ours, and
the head pitch while creeping straight with and without stabilisation.

It starts with the cost of one LOS step on a 20 m planner-like curve (0.02 m samples), ours
(vectorised searches) beside the same searches as segment-by-segment loops, on the same poses.

    .venv/bin/python -m bench.tracking            # all (about 5 minutes on 2 shared cores)
    .venv/bin/python -m bench.tracking --quick    # LOS cost and courses only
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import numpy as np

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.control.los import _FRESH_TOLERANCE_M, LosGuidance, LosOutput, LosParams, _Polyline
from onboard.control.rollguard import RollGuardParams
from onboard.control.steering import SteeringParams
from onboard.datatypes import FloatArray, Path
from simbackend.tracking import (
    Course,
    CourseResult,
    HarnessParams,
    _arcs,
    arc_course,
    run_course,
    run_open_loop,
    s_curve_course,
    standard_courses,
    straight_course,
    turn_course,
)

# The paper's laws with paper-like defaults (DESIGN §7's naive loop): circle LOS of 1 m,
# incremental PD k_p 0.05, k_d 0.02 s, |u| <= 15 deg, 10 Hz; no extensions; the DESIGN §7
# gait (w_n = pi/4) without the roll guard.
PAPER_LOS = LosParams(guidance="circle", lookahead_m=1.0, acceptance_radius_m=0.2)
PAPER_STEERING = SteeringParams(
    k_p=0.05,
    k_d_s=0.02,
    u_lim_deg=15.0,
    rate_hz=10.0,
    derivative_tau_s=0.0,
    proportional_gain=0.0,
    curvature_ff_m=0.0,
    cross_track_integral_gain=0.0,
)
NOISY = HarnessParams(pose_noise_m=0.01, pose_noise_yaw_deg=0.5, pose_rate_hz=10.0)
PAPER_GAIT = GaitParams(spatial_freq_rad=math.pi / 4, roll_guard=RollGuardParams(enabled=False))


class LoopLos(LosGuidance):
    """The peer: LosGuidance with its two searches as plain Python loops over the segments
    (how they were written before they were vectorised; the same results)."""

    def _project(self, line: _Polyline, p: FloatArray) -> tuple[int, float, FloatArray, float]:
        if self._fresh:
            self._fresh = False
            d_all = np.array(
                [math.dist(p, line.project(j, p)[1]) for j in range(line.segment_count)]
            )
            near = np.flatnonzero(d_all <= float(d_all.min()) + _FRESH_TOLERANCE_M)
            j = int(near[0])
            while j + 1 < line.segment_count and d_all[j + 1] < d_all[j]:
                j += 1
            t, q = line.project(j, p)
            return j, t, q, float(d_all[j])
        start, s_limit = self._j, self._s_m + self.params.search_window_m
        best: tuple[int, float, FloatArray, float] | None = None
        for j in range(start, line.segment_count):
            if j > start and line.s[j] > s_limit:
                break
            t, q = line.project(j, p)
            d = math.dist(p, q)
            if best is None or d < best[3] - 1e-12:
                best = (j, t, q, d)
        assert best is not None
        return best

    def _circle_exit(self, line: _Polyline, p: FloatArray, radius: float) -> FloatArray | None:
        r2 = radius * radius
        s_limit = self._s_m + self.params.search_window_m + 4.0 * radius
        found_inside = False
        for j in range(self._k, line.segment_count):
            if j > self._k and line.s[j] > s_limit:
                return None
            a, b = line.points[j], line.points[j + 1]
            d, f = b - a, a - p
            found_inside = found_inside or float(np.dot(f, f)) <= r2
            if float(np.dot(b - p, b - p)) <= r2:
                found_inside = True
                continue
            aa = float(np.dot(d, d))
            if aa <= 0.0:
                continue
            bb = 2.0 * float(np.dot(f, d))
            disc = bb * bb - 4.0 * aa * (float(np.dot(f, f)) - r2)
            if disc < 0.0:
                continue
            t = (-bb + math.sqrt(disc)) / (2.0 * aa)
            if 0.0 <= t <= 1.0:
                point: FloatArray = a + t * d
                return point
        return line.points[-1].copy() if found_inside else None


def los_cost(steps: int = 2000) -> None:
    """CPU time per LOS step, ours beside the loop peer, and the largest output difference."""
    curve, kap = _arcs([(1.0, 0.0), (4.0, 1.0), (4.0, -1.0 / 0.7), (6.0, 0.0), (5.0, 0.5)])
    path = Path(waypoints=curve[[0, -1]], curve=curve, curvature_per_m=kap)
    normal = np.array([0.3, 1.0])
    poses = []
    for i in np.linspace(0.0, curve.shape[0] - 2.0, steps):
        j, f = int(i), i - int(i)
        p = curve[j] * (1.0 - f) + curve[j + 1] * f + 0.03 * math.sin(i / 7.0) * normal
        poses.append((float(p[0]), float(p[1])))
    print(
        f"LOS step on a {path_length_m(curve):.0f} m curve of {curve.shape[0]} samples, us of CPU"
    )
    print(f"{'guidance':10s}{'ours':>8s}{'loops':>8s}   max |difference|")
    for guidance in ("tangent", "circle"):
        runs: list[tuple[float, list[LosOutput]]] = []
        for cls in (LosGuidance, LoopLos):
            los = cls(LosParams(guidance="circle" if guidance == "circle" else "tangent"))
            los.set_path(path)
            t0 = time.process_time()
            outs = [los.step(p, 0.0) for p in poses]
            runs.append(((time.process_time() - t0) / steps, outs))
        diff = max(
            max(abs(a.cross_track_m - b.cross_track_m), math.dist(a.los_point, b.los_point))
            for a, b in zip(runs[0][1], runs[1][1], strict=True)
        )
        print(f"{guidance:10s}{runs[0][0] * 1e6:8.0f}{runs[1][0] * 1e6:8.0f}   {diff:.1e} m")


def path_length_m(curve: FloatArray) -> float:
    return float(np.sum(np.hypot(*np.diff(curve, axis=0).T)))


def _row(r: CourseResult) -> str:
    c = r.cross_track
    flag = "" if r.arrived else " (not arrived)"
    roll = f"{r.head_roll_abs_deg.max:6.1f}"
    if c.n == 0:
        return f"{'never within 5 cm':27s} {roll}{flag:15s}"
    settled = f"{r.settled_max_m * 100:6.2f}" if math.isfinite(r.settled_max_m) else f"{'-':>6s}"
    cells = f"{c.mean * 100:6.2f} {c.p95 * 100:6.2f} {c.max * 100:6.2f} {settled}"
    return f"{cells} {roll}{flag:15s}"


def other_starts() -> list[tuple[str, Course]]:
    """Starts and radii beside the issue's three courses (a check against tuning to them)."""
    return [
        ("straight 0.5 m off", straight_course(0.5, length_m=2.5, time_s=170.0)),
        ("straight 0.15 m off", straight_course(0.15)),
        ("heading error 30", straight_course(0.0, heading_deg=30.0)),
        ("heading error -30", straight_course(0.0, heading_deg=-30.0)),
        ("heading error 60", straight_course(0.0, heading_deg=60.0, time_s=160.0)),
        ("arc r0.5 90deg", arc_course(0.5, 90.0, time_s=120.0)),
        ("turn-left-r0.5", turn_course(0.5, left=True)),
        ("turn-right-r0.35", turn_course(0.35, left=False)),
    ]


def integral_sweep() -> None:
    """Cross-track error against the integral LOS gain (everything else at the defaults)."""
    courses = [
        ("s-curve", s_curve_course()),
        ("arc r0.5 90deg", arc_course(0.5, 90.0, time_s=120.0)),
        ("turn-right-r0.35", turn_course(0.35, left=False)),
    ]
    runs = (
        ("ground-truth pose", HarnessParams(), (0.6, 1.5, 3.0, 6.0, 16.0)),
        ("SLAM-like pose", NOISY, (0.6, 3.0, 6.0)),
    )
    for name, harness, gains in runs:
        print(f"\nintegral LOS gain sweep, {name}: cross-track mean / max (cm)")
        print(f"{'course':20s}" + "".join(f"{f'k_i {g:g}':>14s}" for g in gains))
        for label, course in courses:
            cells = []
            for g in gains:
                r = run_course(
                    course,
                    steering=SteeringParams(cross_track_integral_gain=g),
                    harness=harness,
                )
                c = r.cross_track
                mark = "" if r.arrived else "*"
                cells.append(f"{c.mean * 100:6.2f} /{c.max * 100:5.2f}{mark}")
            print(f"{label:20s}" + "".join(f"{cell:>14s}" for cell in cells), flush=True)
    print("(* not arrived)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--quick", action="store_true", help="skip the other starts and the open-loop runs"
    )
    ap.add_argument(
        "--integral-sweep",
        action="store_true",
        help="only the integral LOS gain sweep (ground-truth and noisy pose)",
    )
    args = ap.parse_args(argv)
    if args.integral_sweep:
        integral_sweep()
        return 0

    los_cost()
    print()
    print("cross-track error of the head (cm): mean / p95 / max from first within 5 cm to the")
    print("goal (the issue's measure; a start off the path makes its max the 5 cm threshold),")
    print("settled = max after first within 1 cm; max |head roll| (deg)")
    print(f"{'':20s}{'paper laws, w_n = pi/4':42s}{'ours (defaults)'}")
    head = f"{'mean':>6s} {'p95':>6s} {'max':>6s} {'settld':>6s} {'roll':>6s}"
    print(f"{'course':20s}{head}{'':15s}{head}")
    courses = [*standard_courses(), turn_course(1.0, left=True), turn_course(1.0, left=False)]
    for course in courses:
        paper = run_course(course, gait=PAPER_GAIT, los=PAPER_LOS, steering=PAPER_STEERING)
        ours = run_course(course)
        print(f"{course.name:20s}{_row(paper)}{_row(ours)}", flush=True)

    if not args.quick:
        print(
            "\nother starts (offset to the right, heading error to the right) and tight arcs, ours"
        )
        print(f"{'course':20s}{head}")
        for label, course in other_starts():
            print(f"{label:20s}{_row(run_course(course))}", flush=True)

        print(f"\nsteering on a SLAM-like pose ({NOISY.pose_noise_m * 100:g} cm, ", end="")
        print(f"{NOISY.pose_noise_yaw_deg:g} deg white noise, held at {NOISY.pose_rate_hz:g} Hz)")
        print(f"{'':20s}{'integral LOS gain 0.6 (before)':42s}{'ours (defaults)'}")
        print(f"{'course':20s}{head}{'':15s}{head}")
        before = SteeringParams(cross_track_integral_gain=0.6)
        for course in (*standard_courses(), turn_course(0.35, left=False)):
            old = run_course(course, steering=before, harness=NOISY)
            ours = run_course(course, harness=NOISY)
            print(f"{course.name:20s}{_row(old)}{_row(ours)}", flush=True)

        print("\nhead |roll| creeping with constant u (slewed in), 40 s, deg: max / p95")
        print(f"{'u':>6s}   {'w_n = pi/4 (DESIGN §7)':24s}{'ours (defaults)'}")
        for u_deg in (5.0, 10.0, 15.0, -10.0):
            cells = []
            for gait in (PAPER_GAIT, GaitParams()):
                r = run_open_loop(math.radians(u_deg), 40.0, gait=gait, slew_dps=2.0)
                cells.append(f"{r.head_roll_abs_deg.max:6.1f} / {r.head_roll_abs_deg.p95:5.1f}")
            print(f"{u_deg:6.1f}   {cells[0]:24s}{cells[1]}", flush=True)

        on = run_open_loop(0.0, 40.0)
        off = run_open_loop(0.0, 40.0, head=HeadParams(enabled=False))
        print("\nhead |pitch| creeping straight, deg (after the start-up ramp)")
        for name, r in (("stabilised", on), ("not stabilised", off)):
            p = r.head_pitch_abs_deg
            print(f"  {name:15s} mean {p.mean:5.2f}  p95 {p.p95:5.2f}  max {p.max:5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
