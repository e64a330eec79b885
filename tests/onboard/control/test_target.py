"""Tests of onboard.control.target (paper eq. 6)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable

import numpy as np
import pytest

from onboard.control.steering import SteeringParams
from onboard.control.target import (
    Speed,
    TargetFollower,
    TargetParams,
    detect_target,
    fit_circle,
    heading_error,
)
from onboard.datatypes import LaserScan

BEAMS = np.linspace(-math.pi, math.pi, 1600, endpoint=False)


def _cast(circles: list[tuple[float, float, float]], walls_x: float | None = None) -> np.ndarray:
    """Exact ranges from the origin to circles (cx, cy, r) and an optional wall x = walls_x."""
    r = np.full(BEAMS.shape, np.inf)
    d = np.column_stack([np.cos(BEAMS), np.sin(BEAMS)])
    for cx, cy, rad in circles:
        b = d @ np.array([cx, cy])
        disc = b**2 - (cx**2 + cy**2 - rad**2)
        hit = (disc >= 0) & (b - np.sqrt(np.maximum(disc, 0)) > 0)
        r = np.where(hit, np.minimum(r, b - np.sqrt(np.maximum(disc, 0))), r)
    if walls_x is not None:
        with np.errstate(divide="ignore"):
            t = walls_x / d[:, 0]
        r = np.where((t > 0) & (t < r), t, r)
    return r


def _scan(t: float, ranges: np.ndarray) -> LaserScan:
    return LaserScan(stamp_s=t, angles_rad=BEAMS.copy(), ranges_m=ranges)


def test_eq6_sign_and_values() -> None:
    assert heading_error(1.0, 0.0, 1.0, 1.0) == pytest.approx(math.pi / 4)
    assert heading_error(1.0, 0.0, 1.0, -1.0) == pytest.approx(-math.pi / 4)
    assert heading_error(0.0, 1.0, 1.0, 0.0) == pytest.approx(-math.pi / 2)


def test_fit_circle_recovers_a_noisy_arc() -> None:
    rng = np.random.default_rng(1)
    th = np.linspace(2.0, 4.0, 40)
    pts = np.column_stack([2.0 + 0.1 * np.cos(th), 0.5 + 0.1 * np.sin(th)])
    fit = fit_circle(pts + rng.normal(0, 0.001, pts.shape))
    assert fit is not None
    cx, cy, r, rms = fit
    assert (cx, cy, r) == pytest.approx((2.0, 0.5, 0.1), abs=0.005)
    assert rms < 0.002
    assert fit_circle(np.zeros((2, 2))) is None
    assert fit_circle(np.column_stack([np.arange(5.0), np.zeros(5)])) is None


def test_fit_circle_is_the_geometric_least_squares_circle() -> None:
    # An independent minimiser of the same cost, sum (|p - c| - r)^2, from the true circle.
    from scipy.optimize import least_squares

    rng = np.random.default_rng(7)
    for _ in range(40):
        r0 = rng.uniform(0.03, 0.3)
        c0 = rng.uniform(-4.0, 4.0, 2)
        th = rng.uniform(0.0, 2 * math.pi) + np.linspace(0.0, rng.uniform(0.6, 3.0), 30)
        pts = c0 + r0 * np.column_stack([np.cos(th), np.sin(th)])
        pts += rng.normal(0.0, 0.002, pts.shape)
        fit = fit_circle(pts)
        assert fit is not None
        ref = least_squares(
            lambda v, p=pts: np.hypot(*(p - v[:2]).T) - v[2],
            [*c0, r0],
            xtol=1e-14,
            ftol=1e-14,
            gtol=1e-14,
        ).x
        assert fit[:3] == pytest.approx(tuple(ref), abs=1e-7)
        rms = math.sqrt(np.mean((np.hypot(*(pts - ref[:2]).T) - ref[2]) ** 2))
        assert fit[3] == pytest.approx(rms, abs=1e-9)


def test_detects_the_round_target_and_rejects_a_wall() -> None:
    params = TargetParams()
    scan = _scan(0.0, _cast([(1.0, 0.3, 0.1)], walls_x=3.0))
    det = detect_target(scan, params)
    assert det is not None
    assert (det.x_m, det.y_m, det.radius_m) == pytest.approx((1.0, 0.3, 0.1), abs=0.01)
    assert det.bearing_rad == pytest.approx(math.atan2(0.3, 1.0), abs=0.01)
    assert detect_target(_scan(0.0, _cast([], walls_x=1.0)), params) is None
    big = _scan(0.0, _cast([(2.0, 0.0, 0.6)]))
    assert detect_target(big, params) is None  # radius out of range


def test_prefers_the_candidate_near_the_previous_detection() -> None:
    params = TargetParams()
    scan = _scan(0.0, _cast([(1.0, 0.0, 0.1), (0.0, 2.0, 0.1)]))
    nearest = detect_target(scan, params)
    assert nearest is not None and nearest.x_m == pytest.approx(1.0, abs=0.01)
    prev = detect_target(_scan(0.0, _cast([(0.1, 2.0, 0.1)])), params)
    tracked = detect_target(scan, params, prev)
    assert tracked is not None and tracked.y_m == pytest.approx(2.0, abs=0.01)


def test_bad_scans_are_safe() -> None:
    params = TargetParams()
    nan = _scan(0.0, np.full(BEAMS.shape, np.nan))
    assert detect_target(nan, params) is None
    tiny = LaserScan(0.0, np.array([0.0, 0.1]), np.array([1.0, 1.0]))
    assert detect_target(tiny, params) is None


def test_follower_creeps_stops_inside_the_standoff_and_reports_loss() -> None:
    params = TargetParams(standoff_m=0.6, standoff_band_m=0.05, lost_timeout_s=1.0, back_away=False)
    follower = TargetFollower(params, SteeringParams())
    far = follower.step(0.0, _scan(0.0, _cast([(1.5, 0.3, 0.1)])))
    assert far.speed is Speed.CREEP and not far.hold and not far.lost
    assert far.speed_scale == 1.0  # far off: the full follow speed
    assert far.phi_rad > 0.0 and far.steering_rad > 0.0  # target left: turn left
    follower.step(0.05, _scan(0.05, _cast([(1.1, 0.15, 0.1)])))  # closing in, within the gate
    follower.step(0.08, _scan(0.08, _cast([(0.75, 0.05, 0.1)])))
    at = follower.step(0.1, _scan(0.1, _cast([(0.58, 0.0, 0.1)])))
    # just inside the stand-off the wave slows to a standstill, the gait is not paused
    assert at.speed is Speed.CREEP and not at.hold and at.speed_scale == 0.0
    near = follower.step(0.12, _scan(0.12, _cast([(0.53, 0.0, 0.1)])))
    assert near.speed is Speed.STOP and near.hold and near.speed_scale == 0.0
    band = follower.step(0.2, _scan(0.2, _cast([(0.63, 0.0, 0.1)])))
    assert band.speed is Speed.STOP  # hysteresis
    again = follower.step(0.25, _scan(0.25, _cast([(0.67, 0.0, 0.1)])))
    assert again.speed is Speed.CREEP and 0.0 < again.speed_scale < 1.0
    gone = follower.step(0.7, _scan(0.7, _cast([])))
    assert not gone.lost  # not yet past the timeout
    lost = follower.step(1.3, None)
    assert lost.lost and lost.speed is Speed.STOP and "lost" in lost.reason


def test_follower_backs_away_from_a_target_that_comes_near() -> None:
    follower = TargetFollower(TargetParams(), SteeringParams())
    t = 0.0
    for d in (0.8, 0.7, 0.62, 0.56, 0.52):  # the target comes at the robot
        out = follower.step(t, _scan(t, _cast([(d, 0.0, 0.1)])))
        t += 0.1
    assert out.speed is Speed.BACK and not out.hold
    assert out.speed_scale == 1.0  # 2 k_p times how far inside, at most the full speed
    u = out.steering_rad
    out = follower.step(t, _scan(t, _cast([(0.57, 0.05, 0.1)])))
    assert out.speed is Speed.BACK and out.steering_rad == u  # u held while backing
    assert out.speed_scale == pytest.approx(2.0 * 9.0 * (0.6 - math.hypot(0.57, 0.05)))
    out = follower.step(t + 0.1, _scan(t + 0.1, _cast([(0.605, 0.0, 0.1)])))
    assert out.speed is Speed.CREEP and out.speed_scale == pytest.approx(9.0 * 0.005, abs=0.002)


def _follow_kinematic(
    params: TargetParams,
    target_speed: Callable[[float], float],
    duration_s: float,
    *,
    v_max_mps: float = 0.05,
    start_m: float = 1.2,
) -> tuple[np.ndarray, np.ndarray, list[Speed]]:
    """A kinematic stand-in of the body on a line: it creeps at ``speed_scale * v_max`` while
    the follower creeps, backs at that speed when it backs away (and stands still when it
    holds), the target ahead moves at
    ``target_speed(t)``; 50 Hz ticks, a scan every fifth. Returns the times, the distances
    and the speed commands."""
    follower = TargetFollower(params, SteeringParams())
    robot, target = 0.0, start_m
    times, dists, speeds = [], [], []
    scale = 0.0
    for k in range(round(duration_s / 0.02)):
        t = k * 0.02
        robot += scale * v_max_mps * 0.02
        target += target_speed(t) * 0.02
        scan = _scan(t, _cast([(target - robot, 0.0, 0.12)])) if k % 5 == 0 else None
        out = follower.step(t, scan)
        scale = -out.speed_scale if out.speed is Speed.BACK else out.speed_scale
        times.append(t)
        dists.append(target - robot)
        speeds.append(out.speed)
    return np.array(times), np.array(dists), speeds


def test_the_follower_matches_a_moving_targets_speed_at_the_standoff() -> None:
    # the robot catches up at full speed, then creeps on at the target's pace: no stop and
    # start (the wave slows instead of pausing) and the distance settles on the stand-off
    params = TargetParams()
    t, d, speeds = _follow_kinematic(params, lambda t: 0.02, 240.0)
    closed = t >= t[np.argmax(d <= params.standoff_m + params.standoff_band_m)]
    assert Speed.STOP not in [s for s, c in zip(speeds, closed, strict=True) if c]
    assert np.max(np.abs(d[t >= 120.0] - params.standoff_m)) < 0.005
    # the proportional law alone trails the target by v_t / (v_max k_p) = 4.4 cm
    p_only = params.model_copy(update={"speed_ki_per_m_s": 0.0})
    t, d, _ = _follow_kinematic(p_only, lambda t: 0.02, 240.0)
    assert np.mean(d[t >= 120.0]) - params.standoff_m == pytest.approx(0.044, abs=0.005)


@pytest.mark.parametrize("speed", [0.01, 0.02, 0.03])
def test_a_target_that_stops_is_overrun_by_little(speed: float) -> None:
    # the integral holds the target's speed and must unwind once it stops: the robot runs
    # on by about 1 cm per 1 cm/s of the target's speed (at 60 % of the robot's own here),
    # slows to a standstill on its wave and stays there
    params = TargetParams()
    t, d, speeds = _follow_kinematic(params, lambda t: speed if t < 150.0 else 0.0, 240.0)
    after = d[t >= 150.0]
    assert np.min(after) > params.standoff_m - 1.1 * speed
    assert np.ptp(after[-500:]) < 1e-6  # at rest for the last 10 s
    assert speeds[-1] is Speed.CREEP  # slowed to a standstill, not paused


def test_the_robot_backs_away_from_a_target_coming_at_it_and_keeps_its_distance() -> None:
    # followed for 100 s, then the target turns back at the robot at 2 cm/s: it backs away
    # tail first and holds the distance v_t / (2 k_p v_max) = 2.2 cm inside the stand-off
    params = TargetParams()
    t, d, speeds = _follow_kinematic(params, lambda t: 0.02 if t < 100.0 else -0.02, 200.0)
    assert Speed.BACK in speeds
    late = t >= 150.0
    assert np.all(np.abs(d[late] - (params.standoff_m - 0.022)) < 0.003)
    assert np.min(d[t >= 100.0]) > params.standoff_m - 0.06
    off = params.model_copy(update={"back_away": False})
    t, d, speeds = _follow_kinematic(off, lambda t: 0.02 if t < 100.0 else -0.02, 200.0)
    assert Speed.BACK not in speeds and np.min(d) < 0.1  # it only waits, and is run into


def test_speed_law_settings_out_of_range_are_refused() -> None:
    for bad in (
        {"speed_kp_per_m": 0.0},
        {"speed_ki_per_m_s": -0.1},
        {"speed_unwind": 0.5},
        {"speed_kp_per_m": float("nan")},
    ):
        with pytest.raises(ValueError):
            TargetParams(**bad)


def test_chasing_a_faster_target_winds_no_speed_up() -> None:
    # the target outruns the robot (0.08 m/s against 0.05) for 20 s and then stops: the robot
    # chases it at full speed with the integral held (anti-windup) and runs on past the
    # stand-off by what the integral gathers as it slows down (1.5 cm here); winding up
    # during the chase, it ran on 5 cm and paused the gait
    params = TargetParams()
    t, d, speeds = _follow_kinematic(params, lambda t: 0.08 if t < 20.0 else 0.0, 160.0)
    assert np.max(d) > 1.5  # it was outrun
    assert np.min(d[t >= 20.0]) > params.standoff_m - 0.025
    assert speeds[-1] is Speed.CREEP


def test_the_unwind_factor_is_what_limits_the_overrun() -> None:
    stops = lambda t: 0.03 if t < 150.0 else 0.0  # noqa: E731
    fast = _follow_kinematic(TargetParams(), stops, 240.0)[1]
    slow = _follow_kinematic(TargetParams(speed_unwind=1.0), stops, 240.0)[1]
    assert np.min(slow) < np.min(fast) - 0.01


def test_follower_never_seeing_a_target_reports_it() -> None:
    follower = TargetFollower(TargetParams(lost_timeout_s=0.5))
    follower.reset(10.0)
    assert not follower.step(10.2).lost
    out = follower.step(10.6)
    assert out.lost and "not seen" in out.reason


def test_the_track_is_not_handed_to_another_round_object() -> None:
    """A pillar in view while the target is hidden for a scan: the follower keeps its target."""
    params = TargetParams(lost_timeout_s=1.0)
    follower = TargetFollower(params, SteeringParams())
    first = follower.step(0.0, _scan(0.0, _cast([(1.2, 0.0, 0.1)])))
    assert first.detection is not None
    pillar_only = follower.step(0.1, _scan(0.1, _cast([(1.5, 1.5, 0.15)])))
    assert pillar_only.detection is not None and pillar_only.detection.x_m == first.detection.x_m
    back = follower.step(0.2, _scan(0.2, _cast([(1.15, 0.02, 0.1), (1.5, 1.5, 0.15)])))
    assert back.detection is not None and abs(back.detection.y_m) < 0.1


@pytest.fixture
def fitted(monkeypatch) -> list[int]:
    """The size of every cluster ``onboard.control.target`` fits a circle to, in order."""
    from onboard.control import target

    sizes: list[int] = []
    real = target.fit_circle

    def counting(points: np.ndarray):
        sizes.append(len(points))
        return real(points)

    monkeypatch.setattr(target, "fit_circle", counting)
    return sizes


def test_clusters_too_wide_for_any_accepted_circle_are_not_fitted(fitted: list[int]) -> None:
    det = detect_target(_scan(0.0, _cast([(1.0, 0.3, 0.1)], walls_x=3.0)), TargetParams())
    assert det is not None and det.radius_m == pytest.approx(0.1, abs=0.01)
    assert len(fitted) == 1  # the target's arc; not the wall's long cluster


def _clusters_one_by_one(
    xy: np.ndarray, ranges: np.ndarray, gap_m: float, step_rad: float
) -> list[np.ndarray]:
    """The reference clustering: split consecutive points where neighbours are farther apart
    than the gap (a beam spacing's worth of margin), then join the last cluster to the first
    (before it) where the scan's wrap-around does not split them."""
    jump = np.hypot(*np.diff(xy, axis=0).T)
    cuts = np.flatnonzero(jump > gap_m + 2.0 * ranges[1:] * step_rad) + 1
    groups = np.split(xy, cuts)
    if len(groups) > 1 and float(np.hypot(*(xy[0] - xy[-1]))) <= gap_m + 2.0 * ranges[0] * step_rad:
        groups[0] = np.vstack([groups[-1], groups[0]])
        groups.pop()
    return groups


def test_the_width_test_drops_no_detection() -> None:
    """Against fitting every cluster (the same acceptance tests), on noisy random scans."""
    from onboard.control import target

    params = TargetParams()
    rng = np.random.default_rng(3)
    # first a target across the scan's wrap-around (its arc is the last and first beams,
    # one cluster), with the wall behind the LiDAR; then random scans
    scenes = [([(1.0, 0.0, 0.1), (-0.5, 1.5, 0.2)], -2.0)]
    for _ in range(40):
        circles = [
            (rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(0.02, 0.6))
            for _ in range(int(rng.integers(1, 5)))
        ]
        scenes.append((circles, float(rng.uniform(1.0, 4.0) * rng.choice([-1.0, 1.0]))))
    for k, (circles, wall) in enumerate(scenes):
        ranges = _cast(circles, walls_x=wall) + rng.normal(0.0, 0.004, BEAMS.shape)
        scan = _scan(0.0, ranges)
        got = [(d.x_m, d.y_m, d.radius_m) for d in target.detect_targets(scan, params)]
        valid = scan.valid_mask() & (np.nan_to_num(ranges, nan=np.inf) <= params.max_range_m)
        ang, rr = BEAMS[valid], ranges[valid]
        order = np.argsort(np.mod(ang, 2.0 * math.pi))
        ang, rr = ang[order], rr[order]
        xy = np.column_stack([rr * np.cos(ang), rr * np.sin(ang)])
        step = float(np.median(np.diff(np.mod(ang, 2.0 * math.pi))))
        want = []
        for group in _clusters_one_by_one(xy, rr, params.cluster_gap_m, step):
            fit = fit_circle(group) if group.shape[0] >= params.min_points else None
            if fit is None:
                continue
            cx, cy, r, rms = fit
            accepted = params.min_radius_m <= r <= params.max_radius_m
            accepted &= rms <= params.max_residual_m
            if accepted and math.hypot(cx, cy) > float(np.hypot(*group.T).mean()):
                want.append((cx, cy, r))
        assert got == want
        if k == 0:  # the wrap-around target, found whole
            assert any(abs(x - 1.0) < 0.02 and abs(y) < 0.02 for x, y, _ in got)


def test_candidates_within_a_gate_are_those_of_the_whole_scan_within_it() -> None:
    """``within`` leaves unfitted only clusters that cannot hold a centre inside the gate:
    on noisy random scans, with gates around true circles, random points and the origin, it
    returns exactly the whole scan's candidates inside the gate."""
    from onboard.control import target

    params = TargetParams()
    rng = np.random.default_rng(11)
    for _ in range(40):
        circles = [
            (rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0), rng.uniform(0.02, 0.35))
            for _ in range(int(rng.integers(1, 6)))
        ]
        ranges = _cast(circles, walls_x=float(rng.uniform(1.0, 4.0) * rng.choice([-1.0, 1.0])))
        scan = _scan(0.0, ranges + rng.normal(0.0, 0.004, BEAMS.shape))
        everything = target.detect_targets(scan, params)
        centres = [(c[0], c[1]) for c in circles] + [tuple(rng.uniform(-3.0, 3.0, 2))]
        for (x, y), gate in itertools.product([*centres, (0.0, 0.0)], (0.05, 0.3, 1.0)):
            want = [d for d in everything if math.hypot(d.x_m - x, d.y_m - y) <= gate]
            assert target.detect_targets(scan, params, (x, y, gate)) == want


def test_a_tracked_target_fits_only_the_clusters_near_it(fitted: list[int]) -> None:
    from onboard.control import target

    params = TargetParams()
    pillars = [(1.0, 0.3, 0.1), (-1.5, 1.0, 0.15), (0.5, -2.0, 0.1)]
    scan = _scan(0.0, _cast(pillars, walls_x=3.0))
    assert len(target.detect_targets(scan, params)) == 3
    assert len(fitted) == 3
    fitted.clear()
    prev = target.TargetDetection(0.0, -1.45, 1.0, 0.15, 0.0, 20)
    det = detect_target(scan, params, prev)
    assert det is not None and (det.x_m, det.y_m) == pytest.approx((-1.5, 1.0), abs=0.01)
    assert len(fitted) == 1  # the tracked pillar's arc alone
