"""Benchmark: path tracking in pybullet, the paper's laws beside our default configuration.

Runs simbackend.tracking's closed loop (SimWorld at 240 Hz, control at 50 Hz, ground-truth head
pose for the SLAM, IMU noise 0.1 deg on roll/pitch) on five courses: a straight line started
0.3 m off, a 1.5 m-radius arc, an S-curve, and 90-degree left and right turns onto a 1.0 m
radius from a straight (the planner's arcs). Prints mean / p95 / max cross-track error of the
head (from first coming within 5 cm of the path until arrival) and max |head roll| over the
run; then the head roll in constant turns with the DESIGN §7 gait (w_n = pi/4) beside ours, and
the head pitch while creeping straight with and without stabilisation.

    .venv/bin/python bench/tracking.py            # all (about 4 minutes of CPU)
    .venv/bin/python bench/tracking.py --quick    # courses only
"""

from __future__ import annotations

import argparse
import math
import sys

from onboard.control.gait import GaitParams
from onboard.control.head import HeadParams
from onboard.control.los import LosParams
from onboard.control.rollguard import RollGuardParams
from onboard.control.steering import SteeringParams
from simbackend.tracking import (
    CourseResult,
    run_course,
    run_open_loop,
    standard_courses,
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
PAPER_GAIT = GaitParams(spatial_freq_rad=math.pi / 4, roll_guard=RollGuardParams(enabled=False))


def _row(r: CourseResult) -> str:
    c = r.cross_track
    flag = "" if r.arrived else " (not arrived)"
    roll = f"{r.head_roll_abs_deg.max:6.1f}"
    if c.n == 0:
        return f"{'never within 5 cm':20s} {roll}{flag:15s}"
    return f"{c.mean * 100:6.2f} {c.p95 * 100:6.2f} {c.max * 100:6.2f} {roll}{flag:15s}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the open-loop roll and pitch runs")
    args = ap.parse_args(argv)

    print("cross-track error of the head (cm), max |head roll| (deg)")
    print(f"{'':16s}{'paper laws, w_n = pi/4':35s}{'ours (defaults)'}")
    head = f"{'mean':>6s} {'p95':>6s} {'max':>6s} {'roll':>6s}"
    print(f"{'course':16s}{head}{'':15s}{head}")
    courses = [*standard_courses(), turn_course(1.0, left=True), turn_course(1.0, left=False)]
    for course in courses:
        paper = run_course(course, gait=PAPER_GAIT, los=PAPER_LOS, steering=PAPER_STEERING)
        ours = run_course(course)
        print(f"{course.name:16s}{_row(paper)}{_row(ours)}", flush=True)

    if not args.quick:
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
