"""Path simplification in cell units: shortcutting, then string pulling toward the taut path.

The RRT's polyline is first cut down greedily (from each kept vertex, the farthest vertex still
in sight), then by random shortcuts between points on its segments (Geraerts & Overmars, "Creating
high-quality paths for motion planning", IJRR 2007; OMPL's ``PathSimplifier::shortcutPath``),
then pulled taut: every corner slides toward the chord of its neighbours as far as both edges
stay free (bisection), corners are cut where the cut is free, and vertices that their
neighbours see past are dropped. All checks are the exact traversal of ``GridChecker``, so the
result stays collision-free at every stage; each stage only shortens the path.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from onboard.planning.collision import GridChecker

Point = tuple[float, float]

_BISECTIONS = 10


def polyline_length(pts: list[Point]) -> float:
    return sum(math.dist(pts[i], pts[i + 1]) for i in range(len(pts) - 1))


def _free(checker: GridChecker, a: Point, b: Point) -> bool:
    return checker.segment_free(a[0], a[1], b[0], b[1])


def greedy_shortcut(checker: GridChecker, pts: list[Point], gallop: bool = False) -> list[Point]:
    """From each kept vertex jump to the farthest later vertex in sight (tried goal-first).

    ``gallop``: the next vertex is found by doubling the jump while the vertex is in sight,
    then bisecting between the last one seen and the first one not (O(log n) checks per kept
    vertex instead of O(n); for long polylines of short edges such as a lattice path). Which
    vertices are in sight need not be contiguous, so this may keep a vertex the linear scan
    would skip; either way every kept edge is free.
    """
    if len(pts) <= 2:
        return list(pts)
    out = [pts[0]]
    i, n = 0, len(pts)
    while i < n - 1:
        if _free(checker, pts[i], pts[n - 1]):
            j = n - 1
        elif gallop:
            lo, step = i + 1, 1  # lo: the farthest vertex known to be in sight
            while lo + step < n - 1 and _free(checker, pts[i], pts[lo + step]):
                lo += step
                step *= 2
            hi = min(lo + step, n - 1)  # not in sight (or the goal, which is not)
            while hi - lo > 1:
                mid = (lo + hi) // 2
                if _free(checker, pts[i], pts[mid]):
                    lo = mid
                else:
                    hi = mid
            j = lo
        else:
            j = i + 1
            while j + 1 < n - 1 and _free(checker, pts[i], pts[j + 1]):
                j += 1
        out.append(pts[j])
        i = j
    return out


def random_shortcuts(
    checker: GridChecker, pts: list[Point], attempts: int, rng: np.random.Generator
) -> list[Point]:
    """Join two random points on different segments when the straight line between is free."""
    pts = list(pts)
    for _ in range(attempts):
        n = len(pts)
        if n < 3:
            break
        i, j = sorted(int(k) for k in rng.choice(n - 1, size=2, replace=False))
        if j - i < 1:
            continue
        si, sj = float(rng.random()), float(rng.random())
        a = _lerp(pts[i], pts[i + 1], si)
        b = _lerp(pts[j], pts[j + 1], sj)
        if _free(checker, a, b):
            new = [*pts[: i + 1], a, b, *pts[j + 1 :]]
            if polyline_length(new) < polyline_length(pts) - 1e-9:
                pts = _dedupe(new)
    return pts


def pull_taut(
    checker: GridChecker, pts: list[Point], passes: int, bisections: int = _BISECTIONS
) -> list[Point]:
    """String pulling: drop, slide and cut corners until nothing shortens (or ``passes`` ran).

    Slides and cuts are found by ``bisections`` halvings (to 2**-bisections of their reach).
    """
    pts = list(pts)
    for _ in range(passes):
        before = polyline_length(pts)
        pts = _drop_visible(checker, pts)
        pts = _slide_corners(checker, pts, bisections)
        pts = _cut_corners(checker, pts, bisections)
        pts = _drop_visible(checker, pts)
        if polyline_length(pts) > before - 1e-3:
            break
    return pts


def _drop_visible(checker: GridChecker, pts: list[Point]) -> list[Point]:
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        if not _free(checker, out[-1], pts[i + 1]):
            out.append(pts[i])
    out.append(pts[-1])
    return out


def _slide_corners(checker: GridChecker, pts: list[Point], bisections: int) -> list[Point]:
    """Move each corner toward the nearest point of its neighbours' chord, as far as free."""
    pts = list(pts)
    for i in range(1, len(pts) - 1):
        a, v, b = pts[i - 1], pts[i], pts[i + 1]
        m = _closest_on_segment(a, b, v)

        def ok(s: float, a: Point = a, v: Point = v, b: Point = b, m: Point = m) -> bool:
            p = _lerp(v, m, s)
            return _free(checker, a, p) and _free(checker, p, b)

        s = _bisect(ok, bisections)
        if s > 0.0:
            pts[i] = _lerp(v, m, s)
    return pts


def _cut_corners(checker: GridChecker, pts: list[Point], bisections: int) -> list[Point]:
    """Replace corner v by two points on its edges, as far from v as the cut stays free."""
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        a, v, b = out[-1], pts[i], pts[i + 1]

        def ok(s: float, a: Point = a, v: Point = v, b: Point = b) -> bool:
            return _free(checker, _lerp(v, a, s * 0.5), _lerp(v, b, s * 0.5))

        s = _bisect(ok, bisections)
        if s > 0.0:
            out.extend([_lerp(v, a, s * 0.5), _lerp(v, b, s * 0.5)])
        else:
            out.append(v)
    out.append(pts[-1])
    return _dedupe(out)


def _bisect(ok: Callable[[float], bool], bisections: int) -> float:
    """Largest s in [0, 1] with ok(s) (ok(0) assumed true), to 2**-bisections."""
    if ok(1.0):
        return 1.0
    lo, hi = 0.0, 1.0
    for _ in range(bisections):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


def _lerp(a: Point, b: Point, s: float) -> Point:
    return a[0] + (b[0] - a[0]) * s, a[1] + (b[1] - a[1]) * s


def _closest_on_segment(a: Point, b: Point, p: Point) -> Point:
    dx, dy = b[0] - a[0], b[1] - a[1]
    d2 = dx * dx + dy * dy
    if d2 == 0.0:
        return a
    s = min(1.0, max(0.0, ((p[0] - a[0]) * dx + (p[1] - a[1]) * dy) / d2))
    return a[0] + dx * s, a[1] + dy * s


def _dedupe(pts: list[Point]) -> list[Point]:
    out = [pts[0]]
    for p in pts[1:]:
        if math.dist(p, out[-1]) > 1e-9:
            out.append(p)
    if len(out) == 1:
        out.append(pts[-1])
    return out
