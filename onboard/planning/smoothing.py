"""Smoothing a corner path into a curve of bounded curvature, in cell units.

The curve is lines and circular arcs (a G1 "fillet" path, as in Dubins's CS / CSC words):

1. Lead-in: where the robot's heading does not point along the first edge, an arc leaves the
   start along the heading and joins the tangent line to a corner of the route (Dubins's CS
   path to a point). The join may skip corners and the arc may turn either way, so a wide
   arc is found where the first corner lies inside every wide turning circle; candidates
   come widest first (``lead_ins``) and the first few are smoothed in full, keeping the curve
   whose tightest arc is widest (a wide lead-in that forces a tight corner right after it
   loses to a slightly tighter lead-in). No lead-in at all (the curve leaves along the first
   edge, ``heading_aligned`` false) only when none of them smooths.
2. Corners: each corner of deflection θ gets an arc of radius R tangent to both edges, whose
   tangent points lie R·tan(θ/2) from the corner. Radii shrink where two tangent lengths do
   not fit on one edge, and again where the arc would touch a blocked cell, down to the floor;
   runs of short same-direction corners are first merged into one (the intersection of the
   outer edges) when that is free.

Every arc is checked chord by chord with the exact grid traversal (chords at the sampling
spacing, so the sampled curve the tracker follows is itself checked). With ``swing`` > 0 the arc
of ``swing`` more radius round the same centre is checked too: in a turn the snake's body runs
outside the head's circle (its mid-section 13-17 cm out, up to 20 cm, at every radius from 0.3
to 1.2 m, measured in pybullet; docs/planning.md), so an arc needs that much more room on its
outer side than the head's path does. The result's curvature is
0 on lines and ±1/R on arcs (positive = turning left), never above 1/floor; ``None`` means a
corner has no collision-free arc of at least the floor radius.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

from onboard.datatypes import wrap_angle
from onboard.planning.collision import GridChecker

Point = tuple[float, float]

_SHRINK = 0.75
_LEAD_INS_PER_RADIUS = 2  # the best joins of each radius are smoothed in full ...
_LEAD_IN_TRIES = 10  # ... up to this many in all (five radii from 1 m to the 0.35 m floor)
_MIN_DEFLECTION_RAD = math.radians(0.5)
_MAX_DEFLECTION_RAD = math.radians(179.0)


def _smaller(r: float, floor: float) -> float:
    """The radius to try after ``r``: ``r`` shrunk by ``_SHRINK``, but never past the floor,
    which is tried itself (1 m, 0.75, 0.56, 0.42, then 0.35, not 0.32); 0 after the floor."""
    return 0.0 if r <= floor else max(r * _SHRINK, floor)


@dataclass(frozen=True, slots=True)
class Arc:
    """Circle centre, radius (cells), start angle and signed sweep (rad, + = counter-clockwise)."""

    cx: float
    cy: float
    radius: float
    a0: float
    sweep: float

    @property
    def length(self) -> float:
        return abs(self.sweep) * self.radius

    def at(self, s: float) -> Point:
        a = self.a0 + math.copysign(s / self.radius, self.sweep)
        return self.cx + self.radius * math.cos(a), self.cy + self.radius * math.sin(a)

    @property
    def curvature(self) -> float:
        return math.copysign(1.0 / self.radius, self.sweep)


@dataclass(frozen=True, slots=True)
class Line:
    a: Point
    b: Point

    @property
    def length(self) -> float:
        return math.dist(self.a, self.b)

    def at(self, s: float) -> Point:
        d = self.length
        f = 0.0 if d == 0.0 else s / d
        return self.a[0] + (self.b[0] - self.a[0]) * f, self.a[1] + (self.b[1] - self.a[1]) * f

    @property
    def curvature(self) -> float:
        return 0.0


Piece = Arc | Line


@dataclass(frozen=True, slots=True)
class Curve:
    """Samples (cells) from start to goal, signed curvature per sample (1/cells), radii used."""

    points: list[Point]
    curvature: list[float]
    corners: list[Point]
    min_radius: float
    heading_aligned: bool
    lead_in_radius: float = math.inf  # the start arc's radius (inf: none needed or none fits)


def _outer(arc: Arc, swing: float) -> Arc:
    """The arc ``swing`` farther from the centre, over the same angles."""
    return Arc(arc.cx, arc.cy, arc.radius + swing, arc.a0, arc.sweep)


def _arc_free(checker: GridChecker, arc: Arc, spacing: float, swing: float) -> bool:
    """Whether the arc, and with ``swing`` > 0 its outer companion, touch no blocked cell."""
    if not _chords_free(checker, arc, spacing):
        return False
    return swing <= 0.0 or _chords_free(checker, _outer(arc, swing), spacing)


def _chords_free(checker: GridChecker, arc: Arc | Line, spacing: float) -> bool:
    """Whether the chords between points ``spacing`` apart (or less) along the piece are free."""
    n = max(2, math.ceil(arc.length / spacing) + 1)
    prev = arc.at(0.0)
    for k in range(1, n):
        p = arc.at(arc.length * k / (n - 1))
        if not checker.segment_free(prev[0], prev[1], p[0], p[1]):
            return False
        prev = p
    return True


def _free_sweep(checker: GridChecker, arc: Arc, spacing: float, swing: float) -> float:
    """How far (|sweep|, rad) the circle of ``arc`` is free from its start, and with
    ``swing`` > 0 its outer companion too."""
    free = _circle_free_sweep(checker, arc, spacing)
    if swing > 0.0 and free > 0.0:
        free = _circle_free_sweep(checker, _outer(arc, swing), spacing, free)
    return free


def _circle_free_sweep(
    checker: GridChecker, arc: Arc, spacing: float, limit: float = 2.0 * math.pi
) -> float:
    """How far (|sweep|, rad, up to ``limit``) the circle of ``arc`` is free from its start.

    Marched chord by chord at ``spacing`` with the exact traversal; where the checker certifies
    a free disc round the current point, the arc inside it is skipped unchecked (an arc of
    length L stays within L of its start, and the disc is convex, so its chords are free too).
    """
    r = arc.radius
    step = spacing / r
    done = 0.0
    prev = arc.at(0.0)
    while done < limit:
        jump = checker.free_radius(prev[0], prev[1]) / r
        nxt = min(limit, done + max(step, jump))
        p = arc.at(nxt * r)
        if jump < step and not checker.segment_free(prev[0], prev[1], p[0], p[1]):
            return done
        done, prev = nxt, p
    return limit


def _start_arc(p0: Point, heading: float, target: Point, r: float, side: float) -> Arc | None:
    """The arc of radius ``r`` leaving ``p0`` along ``heading`` (side +1 left, -1 right) to
    where its tangent line meets ``target``; None when the target lies inside its circle."""
    cx = p0[0] - side * r * math.sin(heading)
    cy = p0[1] + side * r * math.cos(heading)
    d = math.hypot(target[0] - cx, target[1] - cy)
    if d <= r * (1.0 + 1e-9):
        return None
    beta = math.atan2(target[1] - cy, target[0] - cx)
    gamma = math.acos(r / d)
    phi0 = math.atan2(p0[1] - cy, p0[0] - cx)
    phit = beta - side * gamma
    sweep = side * ((side * (phit - phi0)) % (2.0 * math.pi))
    return Arc(cx, cy, r, phi0, sweep)


def lead_ins(
    checker: GridChecker,
    pts: list[Point],
    heading: float,
    *,
    radius: float,
    floor: float,
    spacing: float,
    swing: float = 0.0,
) -> Iterator[tuple[Arc | None, int]]:
    """Start arcs along ``heading`` with the corner index each one's tangent line joins, best
    first; ``(None, 1)`` alone when the heading already points at ``pts[1]``.

    Dubins's CS word to a point, with the point chosen: the arc may join any later corner
    ``pts[j]`` whose straight line from the arc's end is free, skipping the corners before it,
    and may turn either way. Larger radii come first (from ``radius`` down by ``_SHRINK``,
    ``floor`` itself last); at one radius, joins where the next corner's arc of that radius
    fits on the joining line come before cramped ones, then shorter curves (arc, line, rest of
    the route) before longer; the best ``_LEAD_INS_PER_RADIUS`` of each radius are yielded.
    A tight arc to the first corner thus only comes up when no wider one reaches anything or
    the wider ones force tighter corners. Every arc yielded is free by the exact traversal.
    """
    p0 = pts[0]
    alpha = wrap_angle(math.atan2(pts[1][1] - p0[1], pts[1][0] - p0[0]) - heading)
    if abs(alpha) < _MIN_DEFLECTION_RAD:
        yield None, 1
        return
    n = len(pts)
    rest = [0.0] * n  # route length from each corner to the goal
    for j in range(n - 2, -1, -1):
        rest[j] = rest[j + 1] + math.dist(pts[j], pts[j + 1])
    toward = 1.0 if alpha > 0.0 else -1.0
    r = radius
    while r >= floor:
        found: list[tuple[bool, float, int, Arc]] = []
        for side in (toward, -toward):
            free = -1.0  # the circle's free sweep, marched on first use
            for j in range(1, n):
                arc = _start_arc(p0, heading, pts[j], r, side)
                if arc is None:
                    continue
                if free < 0.0:
                    free = _free_sweep(
                        checker, Arc(arc.cx, arc.cy, r, arc.a0, side), spacing, swing
                    )
                if abs(arc.sweep) > free:
                    continue
                end = arc.at(arc.length)
                if not checker.segment_free(end[0], end[1], pts[j][0], pts[j][1]):
                    continue
                line = math.dist(end, pts[j])
                cramped = (
                    j < n - 1
                    and r * math.tan(abs(_deflection(end, pts[j], pts[j + 1])) / 2.0) > line
                )
                found.append((cramped, arc.length + line + rest[j], j, arc))
        found.sort(key=lambda c: c[:3])
        given = 0
        for *_, j, arc in found:
            if given < _LEAD_INS_PER_RADIUS and _arc_free(checker, arc, spacing, swing):
                given += 1
                yield arc, j
        r = _smaller(r, floor)


def _deflection(a: Point, v: Point, b: Point) -> float:
    ux, uy = v[0] - a[0], v[1] - a[1]
    wx, wy = b[0] - v[0], b[1] - v[1]
    return math.atan2(ux * wy - uy * wx, ux * wx + uy * wy)


def _intersect(p: Point, u: Point, q: Point, w: Point) -> Point | None:
    """Intersection of lines p + s·u and q + t·w, or None when parallel."""
    den = u[0] * w[1] - u[1] * w[0]
    if abs(den) < 1e-12:
        return None
    s = ((q[0] - p[0]) * w[1] - (q[1] - p[1]) * w[0]) / den
    return p[0] + s * u[0], p[1] + s * u[1]


def _tidy(checker: GridChecker, pts: list[Point], radius: float) -> list[Point]:
    """Drop nearly straight corners; merge close same-direction corners where free."""
    while len(pts) > 2 and (_drop_straight(checker, pts) or _merge_close(checker, pts, radius)):
        pass
    return pts


def _drop_straight(checker: GridChecker, pts: list[Point]) -> bool:
    """Drop the first nearly straight corner whose neighbours see each other; whether one was."""
    for i in range(1, len(pts) - 1):
        th = _deflection(pts[i - 1], pts[i], pts[i + 1])
        if abs(th) < _MIN_DEFLECTION_RAD and checker.segment_free(*pts[i - 1], *pts[i + 1]):
            del pts[i]
            return True
    return False


def _merge_close(checker: GridChecker, pts: list[Point], radius: float) -> bool:
    """Merge the first two same-direction corners too close for their arcs of ``radius`` into
    the meeting point of their outer edges, where free; whether two were."""
    for i in range(1, len(pts) - 2):
        a, v, w, b = pts[i - 1], pts[i], pts[i + 1], pts[i + 2]
        t1, t2 = _deflection(a, v, w), _deflection(v, w, b)
        need = radius * (math.tan(abs(t1) / 2.0) + math.tan(abs(t2) / 2.0))
        if t1 * t2 <= 0.0 or abs(t1) + abs(t2) >= _MAX_DEFLECTION_RAD:
            continue
        if math.dist(v, w) >= need:
            continue
        x = _intersect(v, (v[0] - a[0], v[1] - a[1]), w, (w[0] - b[0], w[1] - b[1]))
        if x is None:
            continue
        if checker.segment_free(*a, *x) and checker.segment_free(*x, *b):
            pts[i : i + 2] = [x]
            return True
    return False


def _fillets(
    checker: GridChecker,
    pts: list[Point],
    radius: float,
    floor: float,
    spacing: float,
    swing: float,
) -> list[Piece] | None:
    """Arcs at every corner; a corner whose arc collides is pushed outward and all redone.

    A corner whose arc had to shrink below ``radius`` to stay free (a route pulled taut
    against an obstacle) is also pushed outward once, to where the full radius fits; the push
    is kept when no arc of the curve ends up tighter than before.
    """
    best: list[Piece] | None = None
    best_pts = list(pts)
    widened: set[int] = set()

    def keep() -> list[Piece] | None:
        pts[:] = best_pts  # the corners the kept pieces were made from
        return best

    for _ in range(4 * len(pts)):
        shrunk: list[int] = []
        got = _try_fillets(checker, pts, radius, floor, spacing, swing, shrunk)
        if isinstance(got, int):
            if best is not None:
                return keep()  # a widening push left a corner without an arc: undo it
            if not _push_corner(checker, pts, got, radius, floor, spacing, swing):
                return None
            continue
        if got is None or (best is not None and _tightest(got) < _tightest(best)):
            return keep()
        best, best_pts = got, list(pts)
        todo = [i for i in shrunk if i not in widened]
        if not todo:
            return best
        widened.add(todo[0])
        if not _push_corner(checker, pts, todo[0], radius, radius, spacing, swing):
            pts[:] = best_pts
    return keep()


def _tightest(pieces: list[Piece]) -> float:
    return min((p.radius for p in pieces if isinstance(p, Arc)), default=math.inf)


def _try_fillets(
    checker: GridChecker,
    pts: list[Point],
    radius: float,
    floor: float,
    spacing: float,
    swing: float,
    shrunk: list[int] | None = None,
) -> list[Piece] | int | None:
    """The pieces; or the index of a corner with no free arc >= floor; None if hopeless.

    ``shrunk`` collects the corners whose arc shrank to stay clear of blocked cells."""
    n = len(pts)
    th = [0.0] + [_deflection(pts[i - 1], pts[i], pts[i + 1]) for i in range(1, n - 1)] + [0.0]
    if any(abs(t) > _MAX_DEFLECTION_RAD for t in th):
        return None
    r = _fitted_radii(pts, th, radius)
    pieces: list[Piece] = []
    cursor = pts[0]
    for i in range(1, n - 1):
        if th[i] == 0.0:
            continue
        arc = _free_arc(checker, pts, i, th[i], r, floor, spacing, swing, shrunk)
        if arc is None:
            return i
        pieces.append(Line(cursor, arc.at(0.0)))
        pieces.append(arc)
        cursor = arc.at(arc.length)
    pieces.append(Line(cursor, pts[-1]))
    return pieces


def _fitted_radii(pts: list[Point], th: list[float], radius: float) -> list[float]:
    """Per corner, ``radius`` (0 where straight) shrunk until the tangent lengths of every
    two neighbouring arcs fit on the edge between them (8 passes at most)."""
    n = len(pts)
    r = [radius if abs(t) > 0.0 else 0.0 for t in th]
    seg = [math.dist(pts[j], pts[j + 1]) for j in range(n - 1)]

    def tangent(i: int) -> float:
        return r[i] * math.tan(abs(th[i]) / 2.0)

    for _ in range(8):
        ok = True
        for j in range(n - 1):
            need = tangent(j) + tangent(j + 1)
            if need > seg[j] * (1.0 + 1e-12):
                f = seg[j] / need * (1.0 - 1e-9)
                r[j] *= f
                r[j + 1] *= f
                ok = False
        if ok:
            break
    return r


def _free_arc(
    checker: GridChecker,
    pts: list[Point],
    i: int,
    theta: float,
    r: list[float],
    floor: float,
    spacing: float,
    swing: float,
    shrunk: list[int] | None,
) -> Arc | None:
    """The arc at corner ``i`` of radius ``r[i]``, shrunk (``r[i]`` updated, ``i`` noted in
    ``shrunk``) until it and its outer companion are free; None below ``floor``."""
    while r[i] >= floor:
        arc = _corner_arc(pts[i - 1], pts[i], pts[i + 1], theta, r[i])
        if _arc_free(checker, arc, spacing, swing):
            return arc
        r[i] = _smaller(r[i], floor)
        if shrunk is not None and (not shrunk or shrunk[-1] != i):
            shrunk.append(i)
    return None


def _push_corner(
    checker: GridChecker,
    pts: list[Point],
    i: int,
    radius: float,
    floor: float,
    spacing: float,
    swing: float,
) -> bool:
    """Move corner ``i`` outward along its bisector until an arc >= floor fits there.

    A corner pulled taut touches the obstacle it wraps, so no arc fits at it; moved outward by
    R·(sec(θ/2) - 1) plus a little, the arc of radius R passes outside the old corner.
    """
    a, v, b = pts[i - 1], pts[i], pts[i + 1]
    la, lb = math.dist(a, v), math.dist(v, b)
    ux, uy = (v[0] - a[0]) / la, (v[1] - a[1]) / la
    wx, wy = (b[0] - v[0]) / lb, (b[1] - v[1]) / lb
    ox, oy = ux - wx, uy - wy  # away from the inside of the turn
    norm = math.hypot(ox, oy)
    if norm < 1e-9:
        return False
    ox, oy = ox / norm, oy / norm
    theta = _deflection(a, v, b)
    r = radius
    while r >= floor:
        bulge = r * (1.0 / math.cos(abs(theta) / 2.0) - 1.0)
        for extra in (0.05, 0.2, 0.5, 1.5, 3.0):
            e = bulge + extra
            p = (v[0] + ox * e, v[1] + oy * e)
            th2 = _deflection(a, p, b)
            d = r * math.tan(abs(th2) / 2.0)
            if d > 0.5 * min(math.dist(a, p), math.dist(p, b)) or abs(th2) > _MAX_DEFLECTION_RAD:
                continue
            if not (checker.segment_free(*a, *p) and checker.segment_free(*p, *b)):
                continue
            if _arc_free(checker, _corner_arc(a, p, b, th2, r), spacing, swing):
                pts[i] = p
                return True
        r = _smaller(r, floor)
    return False


def _corner_arc(a: Point, v: Point, b: Point, theta: float, r: float) -> Arc:
    d = r * math.tan(abs(theta) / 2.0)
    lin = math.dist(a, v)
    ux, uy = (v[0] - a[0]) / lin, (v[1] - a[1]) / lin
    t1 = (v[0] - ux * d, v[1] - uy * d)
    side = 1.0 if theta > 0.0 else -1.0
    cx, cy = t1[0] - side * r * uy, t1[1] + side * r * ux
    a0 = math.atan2(t1[1] - cy, t1[0] - cx)
    return Arc(cx, cy, r, a0, theta)


def sample(pieces: list[Piece], spacing: float) -> tuple[list[Point], list[float]]:
    """Points every ``spacing`` along the pieces (the last point exactly at the end)."""
    pieces = [p for p in pieces if p.length > 1e-9]
    lengths = [p.length for p in pieces]
    curvatures = [p.curvature for p in pieces]
    total = sum(lengths)
    n = max(2, math.ceil(total / spacing) + 1)
    pts: list[Point] = []
    curv: list[float] = []
    k, acc, last = 0, 0.0, len(pieces) - 1
    for i in range(n):
        s = total * i / (n - 1)
        while k < last and s > acc + lengths[k]:
            acc += lengths[k]
            k += 1
        pts.append(pieces[k].at(min(lengths[k], max(0.0, s - acc))))
        curv.append(curvatures[k])
    return pts, curv


@dataclass(frozen=True, slots=True)
class Behind:
    """The stretch before each arc that keeps the arc's outer room too: the body still lies
    there as the head turns, and swings out as it bends into the turn. ``length`` cells back
    from the arc's start, checked on ``checker``: the obstacles without the carve round the
    start that lets a plan leave from beside one, since the body lies there."""

    length: float
    checker: GridChecker


def _swung_chords(
    points: list[Point],
    curvature: list[float],
    swing: float,
    behind: float,
    *,
    on_arcs: bool = True,
) -> Iterator[tuple[float, Point, Point, bool]]:
    """The chords of the sampled curve that keep ``swing`` of room on a turn's outer side,
    each moved that far out, with how far along the curve it begins (cells) and whether it
    lies on the arc: with ``on_arcs`` every chord on an arc; and with ``behind`` > 0 the
    chords that end within ``behind`` before an arc's start, moved to that arc's outer side,
    unless they lie on an arc turning the same way (whose own companion covers them)."""
    n = len(points)
    s = [0.0] * n
    turn = [0.0] * n  # chord i (points i-1 to i): the sign of the arc it lies on, 0 on a line
    for i in range(1, n):
        s[i] = s[i - 1] + math.dist(points[i - 1], points[i])
        if curvature[i] != 0.0 and curvature[i] * curvature[i - 1] > 0.0:
            turn[i] = math.copysign(1.0, curvature[i])
    for i in range(1, n):
        if on_arcs and turn[i] != 0.0:
            yield s[i - 1], *_moved(points[i - 1], points[i], swing, turn[i]), True
        if behind <= 0.0 or turn[i] == 0.0 or turn[i] == turn[i - 1]:
            continue
        # an arc starts at point i - 1: the stretch behind it, back to ``behind``
        j = i - 1
        while j >= 1 and s[i - 1] - s[j] < behind:
            if turn[j] != turn[i]:
                yield s[j - 1], *_moved(points[j - 1], points[j], swing, turn[i]), False
            j -= 1


def _moved(a: Point, b: Point, swing: float, turn: float) -> tuple[Point, Point]:
    """The chord a-b moved ``swing`` to the outer side of a turn of sign ``turn`` (the outer
    side of a left turn is the right of the direction of travel); as it is if degenerate."""
    seg = math.dist(a, b)
    if seg <= 1e-12:
        return a, b
    side = swing / seg if turn > 0.0 else -swing / seg
    nx, ny = side * (b[1] - a[1]), -side * (b[0] - a[0])
    return (a[0] + nx, a[1] + ny), (b[0] + nx, b[1] + ny)


def outer_room_lost(
    checker: GridChecker,
    points: list[Point],
    curvature: list[float],
    swing: float,
    behind: Behind | None = None,
) -> float:
    """How far along the sampled curve (cells) the first chord begins whose copy moved
    ``swing`` out to a turn's outer side is not free: on the arcs (on ``checker``), and with
    ``behind`` on the stretch before each (``_swung_chords``); ``inf`` if none."""
    lost = math.inf
    length = 0.0 if behind is None else behind.length
    for s, a, b, on_arc in _swung_chords(points, curvature, swing, length):
        chk = checker if on_arc or behind is None else behind.checker
        if s < lost and not chk.segment_free(a[0], a[1], b[0], b[1]):
            lost = s
    return lost


def _room_behind_free(
    points: list[Point], curvature: list[float], swing: float, behind: Behind
) -> bool:
    """Whether the stretches ``behind`` before the arcs keep ``swing`` of outer room (the
    arcs' own companions are checked where the arcs are made)."""
    chk = behind.checker
    for _, a, b, _ in _swung_chords(points, curvature, swing, behind.length, on_arcs=False):
        if not chk.segment_free(a[0], a[1], b[0], b[1]):
            return False
    return True


def smooth(
    checker: GridChecker,
    corners: list[Point],
    heading: float | None,
    *,
    radius: float,
    floor: float,
    spacing: float,
    swing: float = 0.0,
    behind: Behind | None = None,
) -> Curve | None:
    """The curvature-bounded curve through ``corners`` (cells); ``heading`` None: no lead-in;
    ``swing`` (cells) the extra room every arc keeps on its outer side, and with ``behind``
    the stretch before each arc too."""
    behind = behind if swing > 0.0 else None
    pts = [corners[0]]
    for p in corners[1:]:
        if math.dist(p, pts[-1]) > 1e-9:
            pts.append(p)
    if len(pts) < 2:
        return None
    if heading is None:
        return _curve(checker, pts, None, radius, floor, spacing, swing, behind, aligned=True)
    # Lead-ins are compared by the curve's tightest arc (its pieces only); the winner is then
    # sampled and checked chord by chord, the next best taking over if that check fails.
    tried: list[tuple[float, int, Arc | None, tuple[list[Piece], list[Point], float]]] = []
    leads = lead_ins(
        checker, pts, heading, radius=radius, floor=floor, spacing=spacing, swing=swing
    )
    for order, (arc, j) in enumerate(leads):
        body = pts if arc is None else [arc.at(arc.length), *pts[j:]]
        got = _pieces(checker, body, arc, radius, floor, spacing, swing)
        if got is None:
            continue
        tried.append((-got[2], order, arc, got))
        if arc is None or got[2] >= arc.radius * (1.0 - 1e-9):
            break  # the lead-in is the tightest arc: no later join does better
        if order + 1 >= _LEAD_IN_TRIES:
            break
    for *_, arc, got in sorted(tried, key=lambda t: t[:2]):
        curve = _sampled(checker, pts[0], arc, got, spacing, swing, behind, aligned=True)
        if curve is not None:
            return curve
    # No lead-in fits with a curve behind it: leave the start along the first edge.
    return _curve(checker, pts, None, radius, floor, spacing, swing, behind, aligned=False)


def _pieces(
    checker: GridChecker,
    pts: list[Point],
    arc: Arc | None,
    radius: float,
    floor: float,
    spacing: float,
    swing: float,
) -> tuple[list[Piece], list[Point], float] | None:
    """The start arc (if any) and the fillets of the corner path ``pts`` (which starts at the
    arc's end), the corners kept, and the tightest radius; None when a corner takes no arc."""
    pts = _tidy(checker, list(pts), radius)
    body = _fillets(checker, pts, radius, floor, spacing, swing)
    if body is None:
        return None
    pieces: list[Piece] = [] if arc is None else [arc]
    pieces += body
    radii = [p.radius for p in pieces if isinstance(p, Arc) and p.length > 1e-9]
    return pieces, pts, min(radii, default=math.inf)


def _curve(
    checker: GridChecker,
    pts: list[Point],
    arc: Arc | None,
    radius: float,
    floor: float,
    spacing: float,
    swing: float,
    behind: Behind | None,
    *,
    aligned: bool,
) -> Curve | None:
    """``_pieces`` sampled at ``spacing``; None when they fail or a sampled chord collides,
    or a stretch before an arc lacks its outer room (with ``behind``)."""
    got = _pieces(checker, pts, arc, radius, floor, spacing, swing)
    if got is None:
        return None
    start = pts[0] if arc is None else arc.at(0.0)
    return _sampled(checker, start, arc, got, spacing, swing, behind, aligned=aligned)


def _sampled(
    checker: GridChecker,
    start: Point,
    arc: Arc | None,
    got: tuple[list[Piece], list[Point], float],
    spacing: float,
    swing: float,
    behind: Behind | None,
    *,
    aligned: bool,
) -> Curve | None:
    """The pieces sampled at ``spacing``; None when a sampled chord collides, or with
    ``behind`` a stretch before an arc lacks ``swing`` of outer room (the arcs' own outer
    companions were checked where the arcs were made: ``lead_ins`` and ``_try_fillets``)."""
    pieces, kept, tightest = got
    points, curv = sample(pieces, spacing)
    for i in range(len(points) - 1):
        if not checker.segment_free(*points[i], *points[i + 1]):
            return None
    if behind is not None and not _room_behind_free(points, curv, swing, behind):
        return None
    return Curve(
        points,
        curv,
        [start, *kept[1:]],
        tightest,
        aligned,
        math.inf if arc is None else arc.radius,
    )
