"""Benchmark: path tracking in pybullet, the paper's laws beside our default configuration.

Runs simbackend.tracking's closed loop (SimWorld at 240 Hz, control at 50 Hz, ground-truth head
pose for the SLAM, IMU noise 0.1 deg on roll/pitch) on three courses: a straight line started
0.3 m off, a 1.5 m-radius arc and an S-curve. Prints mean / p95 / max cross-track error of the
head (from first coming within 5 cm of the path until arrival), and the head pitch while creeping
straight with and without stabilisation.

    .venv/bin/python bench/tracking.py            # all (about 2 minutes of CPU)
    .venv/bin/python bench/tracking.py --quick    # courses only, no pitch runs
"""

from __future__ import annotations

import argparse
import sys

from onboard.control.head import HeadParams
from onboard.control.los import LosParams
from onboard.control.steering import SteeringParams
from simbackend.tracking import CourseResult, run_course, run_open_loop, standard_courses

# The paper's laws with paper-like defaults (DESIGN §7's naive loop): circle LOS of 1 m,
# incremental PD k_p 0.05, k_d 0.02 s, |u| <= 15 deg, 10 Hz; no extensions.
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


def _row(r: CourseResult) -> str:
    c = r.cross_track
    flag = "" if r.arrived else " (not arrived)"
    if c.n == 0:
        return f"{'never within 5 cm':20s}{flag:15s}"
    return f"{c.mean * 100:6.2f} {c.p95 * 100:6.2f} {c.max * 100:6.2f}{flag:15s}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="skip the head pitch runs")
    args = ap.parse_args(argv)

    print("cross-track error of the head, cm       paper's laws            ours (defaults)")
    print(
        f"{'course':10s} {'':28s}{'mean':>6s} {'p95':>6s} {'max':>6s}{'':15s}"
        f"{'mean':>6s} {'p95':>6s} {'max':>6s}"
    )
    for course in standard_courses():
        paper = run_course(course, los=PAPER_LOS, steering=PAPER_STEERING)
        ours = run_course(course)
        print(f"{course.name:10s} {'':28s}{_row(paper)}{_row(ours)}", flush=True)

    if not args.quick:
        on = run_open_loop(0.0, 40.0)
        off = run_open_loop(0.0, 40.0, head=HeadParams(enabled=False))
        print("\nhead |pitch| creeping straight, deg (after the start-up ramp)")
        for name, r in (("stabilised", on), ("not stabilised", off)):
            p = r.head_pitch_abs_deg
            print(f"  {name:15s} mean {p.mean:5.2f}  p95 {p.p95:5.2f}  max {p.max:5.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
