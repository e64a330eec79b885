"""A search over curves of bounded curvature (hybrid A*), for where no route smooths.

The planner's other curves come from a corner route made smooth afterwards (``smoothing``):
the route is the shortest one, pulled taut against the inflated obstacles, and its arcs must
fit between its corners. Where a turn needs the route to swing wide first (a U-turn round the
end of a wall in a lane barely two turning radii wide: the taut route hugs the wall's end on
both sides, and no arc of the floor radius fits between its corners) no smoothing of that
route works. This search builds the curve itself, piece by piece: from the robot's pose along
its heading, each step a line or an arc of one of a few radii (never below the floor), so every
curve it finds is drivable as found (Dolgov, Thrun, Montemerlo & Diebel, "Path planning for
autonomous vehicles in unknown semi-structured environments", IJRR 29(5), 2010; here forward
only, since the gait's reverse is not steered).

- States are continuous (x, y, heading); a state is dropped when an earlier one reached the
  same bin (``bin_cells`` square, ``_HEADING_BINS`` headings) at no greater cost.
- The cost is the length, a little more on tighter arcs and where the turn changes side,
  so wide, calm curves win among those that fit. The heuristic is the obstacle-aware distance
  to the goal on the planner's coarse lattice (``Lattice.distances_from``), which leads the
  search round walls instead of into them, weighted a little (``_GREED``) for speed: the
  answer is a good drivable curve, not the shortest one.
- Every few expansions, a Dubins CS word (an arc along the heading, then the tangent line)
  is tried from the state to the goal, on the smoothing's ladder of radii (1 m, 0.75, 0.56,
  0.42, the floor), widest first. The first one free makes a
  curve; the search then goes on for ``_WIDER_TRIES`` expansions more, through states whose
  arcs are all wider than that curve's tightest, for a curve whose tightest arc is wider (as
  the smoothing prefers the widest radius that fits: the gait tracks a wide arc better).
- Collision checks: a step's points, every half cell, each need a certified free disc
  (``GridChecker.free_radius``) at least as wide as their spacing, so the discs cover the
  step, or else a free chord from the point before by the exact traversal (near the inflated
  obstacles, and in the discs carved round start and goal, where no disc is certified); the
  final curve is then sampled and checked chord by chord, like every other curve.

Deterministic: no randomness; ``max_expansions`` bounds the work (``deadline`` is only a
safety net). Cell units throughout, as in ``smoothing``.
"""

from __future__ import annotations

import heapq
import itertools
import math
import time
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy import ndimage

from onboard.planning.collision import GridChecker
from onboard.planning.smoothing import (
    Arc,
    Behind,
    Curve,
    Line,
    Piece,
    _arc_free,
    _room_behind_free,
    _smaller,
    _start_arc,
    sample,
)

Point = tuple[float, float]

_HEADING_BINS = 72  # 5 degrees
_GREED = 1.3  # heuristic weight
_TIGHT_COST = 0.3  # extra cost per unit length on an arc of the floor radius (less on wider)
_SWITCH_COST = 0.5  # extra cost per unit length on a step that turns the other way than before
_SHOT_EVERY = 4  # expansions between tries of the straight-to-goal Dubins word
_SAMPLE = 0.5  # spacing (cells) of the points a step is checked at
_WIDER_TRIES = 300  # expansions spent, after a first curve, looking for one with wider arcs


def heuristic_field(
    distances: npt.NDArray[np.float64], factor: int, height: int, width: int
) -> npt.NDArray[np.float64]:
    """The coarse lattice's distances to the goal (coarse ``[cy, cx]``, fine-cell units)
    spread to fine cells ``[iy, ix]``; coarse cells the lattice has not (blocked there, but
    free at fine resolution beside a wall) take their nearest reached neighbour's distance
    plus the step to it, twice over; what is still unreached stays ``inf``."""
    d = np.asarray(distances, dtype=np.float64).copy()
    for _ in range(2):
        near = ndimage.minimum_filter(d, size=3, mode="constant", cval=math.inf)
        d = np.where(np.isfinite(d), d, near + 1.5 * factor)
    fine = np.repeat(np.repeat(d, factor, axis=0), factor, axis=1)
    return np.ascontiguousarray(fine[:height, :width])


def _step(x: float, y: float, th: float, kappa: float, length: float) -> tuple[float, float, float]:
    """The pose ``length`` along a line (kappa 0) or an arc of curvature ``kappa``."""
    if kappa == 0.0:
        return x + length * math.cos(th), y + length * math.sin(th), th
    th1 = th + kappa * length
    return (
        x + (math.sin(th1) - math.sin(th)) / kappa,
        y - (math.cos(th1) - math.cos(th)) / kappa,
        th1,
    )


def _step_free(
    checker: GridChecker,
    x: float,
    y: float,
    th: float,
    kappa: float,
    length: float,
    swing: float = 0.0,
) -> bool:
    """Whether the step is free: its points, every ``_SAMPLE`` or less, each with a free disc
    at least as wide as their spacing (the discs cover the step between them), or else the
    chord from the point before by the exact traversal (cells with no certified disc: next
    to the inflated obstacles, or carved round the start and goal). With ``swing`` > 0 an
    arc's outer companion (``swing`` farther from its centre, as ``smoothing`` keeps for the
    body's swing in turns) is checked the same way; a line has none."""
    pose = (x, y, th)
    if not _points_free(checker, pose, kappa, length, 0.0):
        return False
    if swing <= 0.0 or kappa == 0.0:
        return True
    # the outer companion: away from the arc's centre (the right of a left turn)
    return _points_free(checker, pose, kappa, length, -math.copysign(swing, kappa))


def _points_free(
    checker: GridChecker, pose: tuple[float, float, float], kappa: float, length: float, left: float
) -> bool:
    """``_step_free`` for the points of the step from ``pose`` moved ``left`` to the left of
    the direction of travel (negative: to the right)."""
    x, y, th = pose
    scale = abs(1.0 - kappa * left)  # the moved arc is this many times as long
    n = max(1, math.ceil(length * scale / _SAMPLE))
    ds = length / n
    gap = ds * scale
    px, py = x - left * math.sin(th), y + left * math.cos(th)
    for k in range(1, n + 1):
        qx, qy, qth = _step(x, y, th, kappa, ds * k)
        if left != 0.0:
            qx, qy = qx - left * math.sin(qth), qy + left * math.cos(qth)
        if checker.free_radius(qx, qy) < gap + 1e-9 and not checker.segment_free(px, py, qx, qy):
            return False
        px, py = qx, qy
    return True


def _arc_of(x: float, y: float, th: float, kappa: float, length: float) -> Arc:
    r = 1.0 / abs(kappa)
    side = 1.0 if kappa > 0.0 else -1.0
    cx, cy = x - side * r * math.sin(th), y + side * r * math.cos(th)
    return Arc(cx, cy, r, math.atan2(y - cy, x - cx), kappa * length)


def _shot(
    checker: GridChecker,
    x: float,
    y: float,
    th: float,
    goal: Point,
    radii: list[float],
    spacing: float,
    swing: float,
) -> list[Piece] | None:
    """A free Dubins CS word from the pose to ``goal`` (an arc along the heading, widest of
    ``radii`` first, then the tangent line; the arc's outer companion ``swing`` farther out
    free too), or None."""
    alpha = math.atan2(goal[1] - y, goal[0] - x) - th
    alpha = (alpha + math.pi) % (2.0 * math.pi) - math.pi
    if abs(alpha) < math.radians(0.5):
        line = Line((x, y), goal)
        return [line] if checker.segment_free(x, y, *goal) else None
    side = 1.0 if alpha > 0.0 else -1.0
    for r in radii:
        arc = _start_arc((x, y), th, goal, r, side)
        if arc is None or abs(arc.sweep) > math.pi:
            continue
        end = arc.at(arc.length)
        if checker.segment_free(end[0], end[1], *goal) and _arc_free(checker, arc, spacing, swing):
            return [arc, Line(end, goal)]
    return None


def _merged(pieces: list[Piece]) -> list[Piece]:
    """Consecutive lines joined, consecutive arcs of one circle joined."""
    out: list[Piece] = []
    for p in pieces:
        last = out[-1] if out else None
        if isinstance(p, Line) and isinstance(last, Line):
            out[-1] = Line(last.a, p.b)
        elif (
            isinstance(p, Arc)
            and isinstance(last, Arc)
            and abs(p.radius - last.radius) < 1e-9
            and (p.sweep > 0.0) == (last.sweep > 0.0)
            and math.hypot(p.cx - last.cx, p.cy - last.cy) < 1e-6
        ):
            out[-1] = Arc(last.cx, last.cy, last.radius, last.a0, last.sweep + p.sweep)
        else:
            out.append(p)
    return out


def curvature_search(
    checker: GridChecker,
    start: Point,
    heading: float,
    goal: Point,
    heuristic: npt.NDArray[np.float64],
    *,
    radii: tuple[float, ...],
    step: float,
    spacing: float,
    bin_cells: float,
    max_expansions: int,
    deadline: float,
    swing: float = 0.0,
    behind: Behind | None = None,
    away: tuple[GridChecker, float] | None = None,
) -> tuple[Curve | None, int]:
    """A curve from ``start`` along ``heading`` to ``goal`` (cells) made of lines and arcs of
    ``radii`` (cells; the smallest is the floor), or None within ``max_expansions``; and the
    expansions spent. With ``swing`` > 0 (cells) every arc keeps that much more room on its
    outer side, as ``smoothing``'s arcs do, and with ``behind`` so does the stretch before
    each arc (a step or a curve without it is passed over and the search goes on). With
    ``away`` (a checker, a radius in cells) the curve's chords beyond the first sample that
    far from the start must be free on that checker too (``checker`` may carve a disc round
    the start to let the curve leave from beside an obstacle; a curve that comes back past
    the start gets no carve there).

    ``heuristic`` is the distance to the goal per fine cell ``[iy, ix]`` (``inf`` where the
    lattice does not reach), ``step`` the length of one step, ``spacing`` the final curve's
    sample spacing (cells).
    """
    room = (swing, behind if swing > 0.0 else None)
    search = _Search(checker, goal, heuristic, radii, step, spacing, bin_cells, room, away)
    search.seed(start, heading)
    found = _Found(stop_at=max_expansions)
    while search.heap and found.expansions < found.stop_at:
        popped = search.pop()
        if popped is None or search.tightest[popped[0]] <= found.radius + 1e-9:
            continue  # a cheaper state of its bin came later, or it cannot make a wider curve
        i, g = popped
        if found.expansions % _SHOT_EVERY == 0 and search.shoot(i, found):
            break  # as wide as any curve gets
        found.expansions += 1
        if found.expansions % 256 == 0 and time.perf_counter() > deadline:
            break
        search.expand(i, g, found.radius)
    if found.end is None:
        return None, found.expansions
    if found.curve is not None:
        return found.curve, found.expansions
    return search.curve(*found.end), found.expansions


@dataclass(slots=True)
class _Found:
    """What the search has found and spent: the expansions so far, the node and Dubins word
    of the widest curve yet (``radius``: its tightest arc, 0 while none; ``curve``: its curve
    where it was built to check the room behind its arcs) and the expansion count it stops at
    (cut to ``_WIDER_TRIES`` more once a first curve is found)."""

    stop_at: int
    expansions: int = 0
    end: tuple[int, list[Piece]] | None = None
    radius: float = 0.0
    curve: Curve | None = None


class _Search:
    """The tree of one ``curvature_search``: its nodes, their bins' best costs and the open
    heap; the step functions ``pop``, ``shoot`` and ``expand`` grow it."""

    def __init__(
        self,
        checker: GridChecker,
        goal: Point,
        heuristic: npt.NDArray[np.float64],
        radii: tuple[float, ...],
        step: float,
        spacing: float,
        bin_cells: float,
        room: tuple[float, Behind | None],
        away: tuple[GridChecker, float] | None = None,
    ) -> None:
        self.checker, self.goal, self.heuristic = checker, goal, heuristic
        self.step, self.spacing, self.bin_cells = step, spacing, bin_cells
        self.swing, self.behind = room
        self.away = away
        self.floor = min(radii)
        self.kappas = [0.0] + [s / r for r in sorted(radii, reverse=True) for s in (1.0, -1.0)]
        # the shots try the smoothing's ladder of radii (widest first, down by 0.75 to the floor)
        self.shot_radii: list[float] = []
        r = max(radii)
        while r > 0.0:
            self.shot_radii.append(r)
            r = _smaller(r, self.floor)
        self.widest = self.shot_radii[0]
        self.bin_th = 2.0 * math.pi / _HEADING_BINS
        # node: (x, y, heading, curvature of the step that reached it, parent index); and the
        # tightest radius on the way to each node
        self.nodes: list[tuple[float, float, float, float, int]] = []
        self.tightest: list[float] = []
        # whether the way to each node has been farther than ``away``'s radius from the start
        # (from there on its steps are checked on ``away``'s checker)
        self.gone: list[bool] = []
        self.best: dict[tuple[int, int, int], float] = {}
        self.heap: list[tuple[float, float, int]] = []

    def h(self, x: float, y: float) -> float:
        """The heuristic at (x, y): the lattice's distance, at least the straight one."""
        ix, iy = math.floor(x), math.floor(y)
        euclid = math.hypot(self.goal[0] - x, self.goal[1] - y)
        rows, cols = self.heuristic.shape
        if 0 <= ix < cols and 0 <= iy < rows:
            v = float(self.heuristic[iy, ix])
            if math.isfinite(v):
                return max(v, euclid)
        return 3.0 * euclid + 10.0 * self.step  # off the lattice's reach: last resort

    def key(self, x: float, y: float, th: float) -> tuple[int, int, int]:
        return (
            math.floor(x / self.bin_cells),
            math.floor(y / self.bin_cells),
            round(th / self.bin_th) % _HEADING_BINS,
        )

    def seed(self, start: Point, heading: float) -> None:
        self.nodes.append((start[0], start[1], heading, 0.0, -1))
        self.tightest.append(math.inf)
        self.gone.append(False)
        self.best[self.key(*start, heading)] = 0.0
        self.heap.append((_GREED * self.h(*start), 0.0, 0))

    def pop(self) -> tuple[int, float] | None:
        """The cheapest open node and its cost, or None when a cheaper state of its bin came
        later."""
        _, g, i = heapq.heappop(self.heap)
        x, y, th, _, _ = self.nodes[i]
        if self.best.get(self.key(x, y, th), math.inf) < g - 1e-9:
            return None
        return i, g

    def shoot(self, i: int, found: _Found) -> bool:
        """Try the Dubins word from node ``i`` to the goal; keep it in ``found`` when its
        curve is wider than the one there. True when no curve can be wider."""
        x, y, th, _, _ = self.nodes[i]
        chk = self.checker_at(i)
        shot = _shot(chk, x, y, th, self.goal, self.shot_radii, self.spacing, self.swing)
        if shot is None:
            return False
        first = shot[0]
        radius = min(self.tightest[i], first.radius if isinstance(first, Arc) else math.inf)
        if radius <= found.radius + 1e-9:
            return False
        if isinstance(first, Arc) and not self.room_behind(i, first.sweep):
            return False
        curve = None
        if self.behind is not None or self.away is not None:
            # built and checked now (the stretches before its arcs need the room too, and the
            # chords away from the start the full clearance), so a curve without it is passed
            # over and the search goes on
            curve = self.curve(i, shot)
            if curve is None:
                return False
            if self.behind is not None and not _room_behind_free(
                curve.points, curve.curvature, self.swing, self.behind
            ):
                return False
        if found.end is None:  # look a little further for a wider one
            found.stop_at = min(found.stop_at, found.expansions + _WIDER_TRIES)
        found.end, found.radius, found.curve = (i, shot), radius, curve
        return radius >= self.widest - 1e-9

    def expand(self, i: int, g: float, end_radius: float) -> None:
        """Open the free steps from node ``i`` (reached at cost ``g``) whose arcs are wider
        than ``end_radius`` and whose bins they reach at a lower cost than before."""
        x, y, th, k_in, _ = self.nodes[i]
        for kappa in self.kappas:
            r_step = math.inf if kappa == 0.0 else 1.0 / abs(kappa)
            if min(self.tightest[i], r_step) <= end_radius + 1e-9:
                continue
            nx, ny, nth = _step(x, y, th, kappa, self.step)
            cost = self.step * (1.0 + _TIGHT_COST * abs(kappa) * self.floor)
            if kappa * k_in < 0.0:
                cost += _SWITCH_COST * self.step
            ng = g + cost
            k = self.key(nx, ny, nth)
            if self.best.get(k, math.inf) <= ng:
                continue  # dominated: no collision check needed
            if not _step_free(self.checker_at(i), x, y, th, kappa, self.step, self.swing):
                continue
            if kappa != 0.0 and not self.room_behind(i, kappa):
                continue
            self.best[k] = ng
            self.nodes.append((nx, ny, nth, kappa, i))
            self.tightest.append(min(self.tightest[i], r_step))
            self.gone.append(self.gone[i] or self.far(nx, ny))
            heapq.heappush(self.heap, (ng + _GREED * self.h(nx, ny), ng, len(self.nodes) - 1))

    def far(self, x: float, y: float) -> bool:
        """Whether (x, y) lies farther than ``away``'s radius from the start (never without
        ``away``)."""
        if self.away is None:
            return False
        start = self.nodes[0]
        return math.hypot(x - start[0], y - start[1]) > self.away[1]

    def checker_at(self, i: int) -> GridChecker:
        """The checker of the steps from node ``i``: ``away``'s once the way there has left
        the start's surroundings, else the search's own."""
        return self.away[0] if self.away is not None and self.gone[i] else self.checker

    def room_behind(self, i: int, turn: float) -> bool:
        """Whether an arc turning the way of ``turn``'s sign may start at node ``i``: the
        steps that end within ``behind`` before it, where the body still lies as the head
        turns, keep ``swing`` of room on its outer side (steps on an arc turning the same way
        are covered by their own companions; a search without ``behind`` checks none)."""
        k_in = self.nodes[i][3]
        if self.behind is None or turn * k_in > 0.0:
            return True  # no room asked, or the arc goes on turning the same way
        left = -math.copysign(self.swing, turn)  # the outer side of a left turn is the right
        chk, length = self.behind.checker, self.behind.length
        back, j = 0.0, i
        while j > 0 and back < length:
            parent = self.nodes[j][4]
            kappa = self.nodes[j][3]
            if kappa * turn <= 0.0 and not _points_free(
                chk, self.nodes[parent][:3], kappa, self.step, left
            ):
                return False
            back += self.step
            j = parent
        return True

    def curve(self, i: int, tail: list[Piece]) -> Curve | None:
        """The curve of the steps from the start to node ``i``, then the Dubins word
        ``tail``, sampled and checked chord by chord; None if a chord is not free."""
        start = self.nodes[0][0], self.nodes[0][1]
        chain: list[int] = []
        while i > 0:
            chain.append(i)
            i = self.nodes[i][4]
        pieces: list[Piece] = []
        for j in reversed(chain):
            px, py, pth, _, _ = self.nodes[self.nodes[j][4]]
            kappa = self.nodes[j][3]
            if kappa == 0.0:
                pieces.append(Line((px, py), (self.nodes[j][0], self.nodes[j][1])))
            else:
                pieces.append(_arc_of(px, py, pth, kappa, self.step))
        pieces = _merged(pieces + tail)
        points, curvature = sample(pieces, self.spacing)
        for a, b in itertools.pairwise(points):
            if not self.checker.segment_free(a[0], a[1], b[0], b[1]):
                return None
        if self.away is not None:
            chk, radius = self.away
            far = [math.dist(p, start) > radius for p in points]
            i0 = far.index(True) if True in far else len(points)
            for a, b in itertools.pairwise(points[max(0, i0 - 1) :]):
                if not chk.segment_free(a[0], a[1], b[0], b[1]):
                    return None
        corners = [start] + [p.at(p.length) for p in pieces]
        arcs = [p.radius for p in pieces if isinstance(p, Arc) and p.length > 1e-9]
        first = pieces[0]
        return Curve(
            points,
            curvature,
            corners,
            min(arcs, default=math.inf),
            True,
            first.radius if isinstance(first, Arc) else math.inf,
        )
