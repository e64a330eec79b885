"""The planner the navigator calls: costmap, route search, smoothing, path checks.

Pure and synchronous; run it in a worker (DESIGN §4: CPU time there costs no simulated time).
``plan`` tries clearance tiers: first the route is asked to keep ``smoothing_margin_m`` of
extra clearance (room for the arcs), then half of it, then none; each route's curve is tried
first with every arc keeping ``turn_swing_m`` more room on its outer side (where the body runs
in a turn), then without it. Last, where a squeeze leaves no room for any arc, the curve of
the taut route may use half of ``margin_m`` (the body half-width is never given up). The
first tier whose route smooths into a collision-free curve that leaves along the robot's
heading wins; if its arcs keep no outer room, a curvature search (hybrid A*, ``hybrid``)
that builds a curve of lines and arcs from the robot's pose itself, every arc keeping the
room, may replace it (a turn round another way, not much longer). Where no tier's curve
leaves along the heading, the search runs with the room, then without it (a U-turn whose
taut route leaves no room for arcs between its corners); where it finds none either (facing
a wall too close for any arc), the first curve found is returned, leaving along its first edge
(``stats.heading_aligned`` is then False: the robot cannot turn on the spot, so it swings wide
of that edge). ``stats.clearance_margin_m`` says
which tier (negative: margin given up) and ``stats.turn_swing_m`` whether the arcs kept their
outer room.
The result is fixed by the seed and the iteration budget; ``time_budget_s`` (measured with
``time.perf_counter``) only cuts a search short as a safety net, and then ``stats.timed_out``
says so.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Iterable, Sequence
from enum import Enum

import numpy as np

from onboard.datatypes import OccupancyView, Path, Pose2D
from onboard.planning.collision import GridChecker
from onboard.planning.costmap import (
    Carve,
    Costmap,
    Window,
    cell_changes,
    covers,
    known_box,
    known_box_after,
    union,
    window_for,
)
from onboard.planning.hybrid import curvature_search, heuristic_field
from onboard.planning.params import PlannerParams
from onboard.planning.result import PlanResult, PlanStats, PlanStatus, ReplanReason
from onboard.planning.route import RouteOutcome, find_route
from onboard.planning.simplify import polyline_length
from onboard.planning.smoothing import Behind, Curve, outer_room_lost, smooth

# Step of the curvature search (m): under a tenth of a turn at the floor radius, a few cells.
_SEARCH_STEP_M = 0.15
# How much longer (x the tiers' curve, plus metres) a curve of the search that keeps the
# arcs' outer room may be and still win over a tiers' curve that keeps none.
_DETOUR_FACTOR = 1.5
_DETOUR_M = 1.0


@dataclasses.dataclass(frozen=True, slots=True)
class _Tier:
    """One row of the cascade (``Planner._tier_table``): the route class, the key that seeds
    its searches, the route's extra clearance (m), the curve's (m; negative: that much of
    ``margin_m`` given up) and the arcs' outer room (m)."""

    algorithm: str
    rng_key: tuple[int, ...]
    route_margin_m: float
    curve_margin_m: float
    swing_m: float

    @property
    def clearance_margin_m(self) -> float:
        """What ``PlanStats.clearance_margin_m`` reports for this tier."""
        return self.route_margin_m if self.curve_margin_m >= 0.0 else self.curve_margin_m


class _Rejection(Enum):
    """Why a tier gives no candidate."""

    NO_ROUTE = "no route at the tier's clearance"
    CANNOT_SMOOTH = "a corner of the route fits no arc"
    NO_ROOMY_LEAD_IN = "no lead-in along the heading keeps the arcs' outer room"


@dataclasses.dataclass(frozen=True, slots=True)
class _Candidate:
    """A tier's curve (cells) and the corners it was smoothed from; ``aligned``: it leaves
    along the robot's heading (or the heading does not matter)."""

    curve: Curve
    corners: Sequence[tuple[float, float]]
    margin_m: float
    swing_m: float
    aligned: bool


@dataclasses.dataclass(slots=True)
class _Spent:
    """What one ``plan`` call has spent so far: since ``t0`` (``time.perf_counter``), search
    iterations, tree nodes, attempts (tiers and searches tried), whether a budget ran out."""

    t0: float
    iterations: int = 0
    nodes: int = 0
    attempts: int = 0
    timed_out: bool = False

    def failure(self, status: PlanStatus, message: str) -> PlanResult:
        """A failed answer with what was spent."""
        stats = PlanStats(
            planning_time_s=time.perf_counter() - self.t0,
            iterations=self.iterations,
            tree_nodes=self.nodes,
            attempts=self.attempts,
            timed_out=self.timed_out,
        )
        return PlanResult(status, None, stats, message)

    def restamped(self, result: PlanResult) -> PlanResult:
        """An earlier answer with the time, attempts and iterations spent until now."""
        stats = dataclasses.replace(
            result.stats,
            planning_time_s=time.perf_counter() - self.t0,
            attempts=self.attempts,
            iterations=self.iterations,
        )
        return dataclasses.replace(result, stats=stats)


@dataclasses.dataclass(frozen=True, slots=True)
class _Task:
    """One checked planning problem: the costmap, its base checker (inflation and the start
    and goal carves), the start pose and goal (world, m) and their cells."""

    cm: Costmap
    base: GridChecker
    start: Pose2D
    goal: tuple[float, float]
    s_cell: tuple[float, float]
    g_cell: tuple[float, float]
    seed: int
    deadline: float  # time.perf_counter() value

    @property
    def start_xy(self) -> tuple[float, float]:
        return (self.start.x_m, self.start.y_m)


class Planner:
    """Plans on occupancy views; keeps the costmap of the last view it saw.

    The cache is one tuple swapped in a single assignment, so the service may call
    ``check_path`` (map worker) and ``plan`` (planning worker) from two threads.
    """

    def __init__(self, params: PlannerParams) -> None:
        self.params = params
        self._cache: tuple[OccupancyView, Window | None, Costmap] | None = None
        # The last path check (map worker): path, costmap, first index, first blocked index.
        self._checked: tuple[Path, Costmap, int, int | None] | None = None
        self.checked_segments = 0
        """Segments the last :meth:`first_blocked` tested (the rest kept their verdict)."""

    def costmap(self, view: OccupancyView, points_m: Sequence[tuple[float, float]] = ()) -> Costmap:
        """The costmap of ``view`` whose window holds ``points_m`` (world, m).

        Reused while the view object and its version stay the same and its window covers the
        points; otherwise rebuilt (on the same view, over the union of the old and new window).
        A later version of the map whose window is the last costmap's gets that costmap
        carried over the cells that changed (:meth:`Costmap.updated`; the same result).
        """
        cache = self._cache
        same = cache is not None and cache[0] is view and cache[2].view.version == view.version
        pad = self.params.window_pad_m
        h, w = view.shape
        changes = None if same or cache is None else cell_changes(cache[0], view)
        known: Window | None = None
        need: Window = (0, h, 0, w)
        if pad is not None:
            if cache is None:
                known = known_box(view)
            else:
                known = cache[1] if same else known_box_after(cache[1], changes, view)
            need = window_for(view, known, points_m, pad)
        if same and cache is not None:
            if covers(cache[2].window, need):
                return cache[2]
            need = union(need, cache[2].window)
        cm = None if changes is None or cache is None else cache[2].updated(view, need, changes)
        if cm is None:
            cm = Costmap(view, unknown_is_free=self.params.unknown_is_free, window=need)
        self._cache = (view, known, cm)
        return cm

    # ------------------------------------------------------------------ plan
    def plan(
        self,
        view: OccupancyView,
        start: Pose2D,
        goal: tuple[float, float],
        *,
        seed: int | None = None,
    ) -> PlanResult:
        """A path from ``start`` (world frame, m, rad) to ``goal`` (world, m), or why not."""
        spent = _Spent(time.perf_counter())
        task = self._task(view, start, goal, self.params.seed if seed is None else seed, spent)
        if isinstance(task, PlanResult):
            return task
        return self._cascade(task, spent)

    def _task(
        self,
        view: OccupancyView,
        start: Pose2D,
        goal: tuple[float, float],
        seed: int,
        spent: _Spent,
    ) -> _Task | PlanResult:
        """The checked problem (costmap, checker, cells), or the failure of its inputs."""
        p = self.params
        gx, gy = float(goal[0]), float(goal[1])
        if not all(math.isfinite(v) for v in (start.x_m, start.y_m, start.yaw_rad, gx, gy)):
            return spent.failure(PlanStatus.INVALID_INPUT, "start and goal must be finite")
        if not view.contains(start.x_m, start.y_m):
            return spent.failure(PlanStatus.START_OUTSIDE_MAP, f"start {_xy(start.x_m, start.y_m)}")
        if not view.contains(gx, gy):
            return spent.failure(
                PlanStatus.GOAL_OUTSIDE_MAP, f"goal {_xy(gx, gy)} is outside the map"
            )
        cm = self.costmap(view, [(start.x_m, start.y_m), (gx, gy)])
        if cm.clearance_at(start.x_m, start.y_m) < p.body_half_width_m:
            return spent.failure(
                PlanStatus.START_IN_OBSTACLE,
                f"start {_xy(start.x_m, start.y_m)} is within {p.body_half_width_m} m of an "
                "obstacle",
            )
        if cm.clearance_at(gx, gy) < p.goal_clearance_m:
            return spent.failure(
                PlanStatus.GOAL_IN_OBSTACLE,
                f"goal {_xy(gx, gy)} is within {p.goal_clearance_m} m of an obstacle",
            )
        base = cm.checker(p.inflation_m, self._carves(cm, (start.x_m, start.y_m), (gx, gy), 0.0))
        return _Task(
            cm=cm,
            base=base,
            start=start,
            goal=(gx, gy),
            s_cell=cm.to_cell(start.x_m, start.y_m),
            g_cell=cm.to_cell(gx, gy),
            seed=seed,
            deadline=spent.t0 + p.time_budget_s,
        )

    def _cascade(self, task: _Task, spent: _Spent) -> PlanResult:
        """The tiers of :meth:`_tier_table` in order, each tried by :meth:`_try_tier`; the
        policy of the module docstring decides which candidate is the answer."""
        p = self.params
        routes: dict[tuple[str, float], RouteOutcome] = {}
        routed = False  # some tier found a route (whether or not it smoothed)
        unaligned: PlanResult | None = None  # the first curve that leaves off the heading
        for tier in self._tier_table():
            spent.attempts += 1
            if tier.algorithm != p.algorithm and not routed:
                break  # the lattice's last tier ran RRT-Connect already and found nothing
            outcome = self._try_tier(task, tier, routes, spent)
            routed = routed or outcome is not _Rejection.NO_ROUTE
            if isinstance(outcome, _Rejection):
                continue
            if not outcome.aligned:
                # The robot cannot turn on the spot to the curve's first edge (it would swing
                # wide of it by up to a turning diameter): a later tier, with less clearance
                # or another route, may leave along the heading. The first such curve is kept
                # in case none does.
                if unaligned is None:
                    unaligned = self._success(task, outcome, spent)
                continue
            result = self._success(task, outcome, spent)
            if tier.swing_m > 0.0 or p.turn_swing_m <= 0.0 or not self._searching:
                return result
            return self._roomier(task, result, spent)
        if routed and self._searching:
            swings = [p.turn_swing_m, 0.0] if p.turn_swing_m > 0.0 else [0.0]
            found = self._searched(task, swings, spent)
            if found is not None:
                return found
        if unaligned is not None:
            return spent.restamped(unaligned)
        return self._no_path(task, routed, spent)

    @property
    def _searching(self) -> bool:
        """Whether the curvature search may run (it needs the heading lead-in)."""
        return self.params.heading_lead_in and self.params.curvature_search_expansions > 0

    def _try_tier(
        self,
        task: _Task,
        tier: _Tier,
        routes: dict[tuple[str, float], RouteOutcome],
        spent: _Spent,
    ) -> _Candidate | _Rejection:
        """One tier: its route (shared by the tiers of one route clearance, kept in
        ``routes``), smoothed on its curve clearance with its arcs' outer room; the curve as a
        candidate, or why the tier gives none."""
        p = self.params
        route = self._tier_route(task, tier, routes, spent)
        if route.points is None:
            if route.timed_out and tier.route_margin_m == 0.0:
                spent.timed_out = True
            return _Rejection.NO_ROUTE
        res = task.cm.resolution_m
        smooth_chk = task.base
        if tier.curve_margin_m < 0.0:
            carves = self._carves(task.cm, task.start_xy, task.goal, tier.curve_margin_m)
            smooth_chk = task.cm.checker(p.inflation_m + tier.curve_margin_m, carves)
        curve = smooth(
            smooth_chk,
            route.points,
            task.start.yaw_rad if p.heading_lead_in else None,
            radius=p.min_turning_radius_m / res,
            floor=p.min_turning_radius_floor_m / res,
            spacing=p.curve_spacing_m / res,
            swing=tier.swing_m / res,
            behind=self._behind(task, tier.curve_margin_m),
        )
        if curve is None:
            return _Rejection.CANNOT_SMOOTH
        if tier.swing_m > 0.0 and p.heading_lead_in and not curve.heading_aligned:
            # no lead-in keeps the arcs' outer room; the next tier, the same route without
            # it, may have one (the robot cannot turn on the spot to a first edge)
            return _Rejection.NO_ROOMY_LEAD_IN
        corners = route.points
        tight = curve.lead_in_radius < p.min_turning_radius_m / res - 1e-9
        if p.heading_lead_in and (tight or not curve.heading_aligned):
            alt = self._straight_first(task, smooth_chk, tier, curve)
            if alt is not None:
                curve, corners = alt
        aligned = curve.heading_aligned or not p.heading_lead_in
        return _Candidate(curve, corners, tier.clearance_margin_m, tier.swing_m, aligned)

    def _tier_route(
        self,
        task: _Task,
        tier: _Tier,
        routes: dict[tuple[str, float], RouteOutcome],
        spent: _Spent,
    ) -> RouteOutcome:
        """The tier's route: from ``routes`` when an earlier tier searched it, else searched
        (and its iterations and nodes counted)."""
        route = routes.get((tier.algorithm, tier.route_margin_m))
        if route is None:
            route = self._route(
                task.cm,
                task.base,
                task.s_cell,
                task.g_cell,
                task.start_xy,
                task.goal,
                tier.route_margin_m,
                np.random.default_rng([task.seed, *tier.rng_key]),
                task.deadline,
                tier.algorithm,
            )
            routes[(tier.algorithm, tier.route_margin_m)] = route
            spent.iterations += route.iterations
            spent.nodes += route.nodes
        return route

    def _success(self, task: _Task, cand: _Candidate, spent: _Spent) -> PlanResult:
        """The candidate's curve (cells) as the answer, with what was spent so far."""
        p = self.params
        cm, curve = task.cm, cand.curve
        res = cm.resolution_m
        to_w = np.array([cm.origin_x_m, cm.origin_y_m])
        path = Path(
            waypoints=np.asarray(curve.corners) * res + to_w,
            curve=np.asarray(curve.points) * res + to_w,
            curvature_per_m=np.asarray(curve.curvature) / res,
        )
        lost = math.inf
        if cand.swing_m < p.turn_swing_m:
            lost = outer_room_lost(
                task.base,
                curve.points,
                curve.curvature,
                p.turn_swing_m / res,
                self._behind(task, 0.0),
            )
        stats = PlanStats(
            planning_time_s=time.perf_counter() - spent.t0,
            iterations=spent.iterations,
            tree_nodes=spent.nodes,
            attempts=spent.attempts,
            timed_out=spent.timed_out,
            clearance_margin_m=cand.margin_m,
            turn_swing_m=cand.swing_m,
            outer_room_lost_m=lost * res,
            min_radius_m=curve.min_radius * res,
            heading_aligned=curve.heading_aligned,
            lead_in_radius_m=curve.lead_in_radius * res,
            route_length_m=polyline_length(list(cand.corners)) * res,
        )
        return PlanResult(PlanStatus.OK, path, stats)

    def _roomier(self, task: _Task, result: PlanResult, spent: _Spent) -> PlanResult:
        """No tier's curve keeps the arcs' outer room, where the body runs in a turn: the
        curvature search's curve that does, going round another way, if not much longer
        than ``result``; else ``result`` with what the search spent."""
        assert result.path is not None
        roomy = self._searched(task, [self.params.turn_swing_m], spent)
        if roomy is not None and roomy.path is not None:
            limit = _DETOUR_FACTOR * result.path.length_m() + _DETOUR_M
            if roomy.path.length_m() <= limit:
                return roomy
        return spent.restamped(result)

    def _searched(self, task: _Task, swings: list[float], spent: _Spent) -> PlanResult | None:
        """The curvature search's curve, keeping the first of ``swings`` (m of the arcs' outer
        room) with which it finds one, as the answer; None if none."""
        for swing in swings:
            found, expansions = self._curvature_search(task, swing)
            spent.iterations += expansions
            spent.attempts += 1
            if found is not None:
                return self._success(task, _Candidate(found, found.points, 0.0, swing, True), spent)
        return None

    def _no_path(self, task: _Task, routed: bool, spent: _Spent) -> PlanResult:
        """The failure when no tier and no search gave a curve."""
        p = self.params
        if routed:
            return spent.failure(
                PlanStatus.CANNOT_SMOOTH,
                "every route has a corner with no collision-free arc of radius "
                f">= {p.min_turning_radius_floor_m} m",
            )
        why = (
            f"time budget {p.time_budget_s} s ran out"
            if spent.timed_out
            else (f"none within {p.max_iterations} iterations")
        )
        return spent.failure(PlanStatus.NO_ROUTE, f"no route to {_xy(*task.goal)}: {why}")

    # ----------------------------------------------------------- path checks
    def check_path(
        self,
        view: OccupancyView,
        path: Path,
        robot_xy: tuple[float, float],
        progress_index: int,
        *,
        goal: tuple[float, float] | None = None,
    ) -> ReplanReason | None:
        """Whether the remaining path (curve samples from ``progress_index`` on) needs a replan.

        BLOCKED when a segment of it now touches a blocked cell (same inflation and start
        carve as ``plan``) or leaves the map, DEVIATED when ``robot_xy`` (world, m) is farther
        than ``replan_deviation_m`` from it, NEW_GOAL when ``goal`` is given and the path does
        not end there; else None. :meth:`check_path_at` also says where it is blocked.
        """
        return self.check_path_at(view, path, robot_xy, progress_index, goal=goal)[0]

    def check_path_at(
        self,
        view: OccupancyView,
        path: Path,
        robot_xy: tuple[float, float],
        progress_index: int,
        *,
        goal: tuple[float, float] | None = None,
    ) -> tuple[ReplanReason | None, int | None]:
        """:meth:`check_path`'s verdict, with BLOCKED the :meth:`first_blocked` index too
        (else None): one pass over the remaining path for both."""
        p = self.params
        curve = path.curve
        i0: int = min(max(0, int(progress_index)), int(curve.shape[0]) - 1)
        blocked = self.first_blocked(view, path, i0)
        if blocked is not None:
            return ReplanReason.BLOCKED, blocked
        if _distance_to_polyline(curve[i0:], robot_xy) > p.replan_deviation_m:
            return ReplanReason.DEVIATED, None
        if goal is not None and math.dist(goal, path.goal) > p.new_goal_tolerance_m:
            return ReplanReason.NEW_GOAL, None
        return None, None

    def first_blocked(self, view: OccupancyView, path: Path, progress_index: int) -> int | None:
        """The index into ``path.curve`` where the first blocked segment from
        ``progress_index`` on starts (the checks of :meth:`check_path`), None if none is.

        On a later map version of the path last checked (the costmap carried from that check's,
        progress not gone back) only the segments within the inflation of a cell whose obstacle
        status changed are tested again; the others keep their verdict (``checked_segments``
        counts the tested ones)."""
        p = self.params
        curve = path.curve
        i0: int = min(max(0, int(progress_index)), int(curve.shape[0]) - 1)
        rest = curve[i0:]
        lo, hi = np.min(rest, axis=0), np.max(rest, axis=0)
        cm = self.costmap(view, [(float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1]))])
        start = (float(curve[0, 0]), float(curve[0, 1]))
        chk = cm.checker(p.inflation_m, [self._carve(cm, start, 0.0, p.body_half_width_m)])
        cells = (curve - np.array([cm.origin_x_m, cm.origin_y_m])) / cm.resolution_m
        self.checked_segments = 0
        if curve.shape[0] - i0 == 1:
            self.checked_segments = 1
            blocked = None if chk.point_free(*map(float, cells[i0])) else i0
        else:
            blocked = self._first_blocked_since(cm, chk, path, cells, i0)
        self._checked = (path, cm, i0, blocked)
        return blocked

    def _first_blocked_since(
        self, cm: Costmap, chk: GridChecker, path: Path, cells: np.ndarray, i0: int
    ) -> int | None:
        """:meth:`first_blocked` from ``i0`` on (two samples or more left), testing again only
        what may have changed since the last check of ``path``."""
        n = int(cells.shape[0]) - 1  # segments
        last = self._checked
        edits = None
        if last is not None and last[0] is path and last[2] <= i0:
            edits = cm.edits_since(last[1])
        if edits is None or (last is not None and last[3] is not None and last[3] < i0):
            return self._scan(chk, cells, range(i0, n))
        assert last is not None
        was = last[3]
        end = n if was is None else was
        a, b = cells[:-1], cells[1:]
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        near = np.zeros(n, dtype=bool)
        # Blocked (and carved) cells changed only within the inflation of an edited cell; a
        # segment's verdict depends on nothing but the blocked cells it touches. Edits are
        # gathered per block of 16 cells, each block's box grown by the inflation.
        grow = math.ceil(self.params.inflation_m / cm.resolution_m) + 2
        for by, bx in np.unique(edits // 16, axis=0).tolist():
            y0, y1 = by * 16 - grow, by * 16 + 16 + grow
            x0, x1 = bx * 16 - grow, bx * 16 + 16 + grow
            # A segment touches a cell only within its bounding box (one cell of slack).
            inside = (hi[:, 0] >= x0 - 1) & (lo[:, 0] <= x1 + 1)
            inside &= (hi[:, 1] >= y0 - 1) & (lo[:, 1] <= y1 + 1)
            near |= inside
        again = [k for k in np.flatnonzero(near).tolist() if i0 <= k < end]
        hit = self._scan(chk, cells, again)
        if hit is not None:
            return hit
        if was is None:
            return None
        if not near[was] or self._scan(chk, cells, [was]) is not None:
            return was
        return self._scan(chk, cells, range(was + 1, n))

    def _scan(self, chk: GridChecker, cells: np.ndarray, indices: Iterable[int]) -> int | None:
        """The first of the segments ``indices`` (in order) that touches a blocked cell."""
        for k in indices:
            self.checked_segments += 1
            a, b = cells[k], cells[k + 1]
            if not chk.segment_free(float(a[0]), float(a[1]), float(b[0]), float(b[1])):
                return k
        return None

    # --------------------------------------------------------------- helpers
    def _tier_table(self) -> list[_Tier]:
        """The tiers in the order they are tried: each clearance tier (the route's extra
        clearance ``smoothing_margin_m``, half of it, none) with the arcs' outer room, then
        without it; then the squeeze tier (the curve gives up half of ``margin_m``). With the
        lattice, the same tiers again on RRT-Connect's routes: where no lattice route smooths
        (a gap too narrow for any arc), another route class may take arcs. The clearance tier's
        number seeds its searches, the same with or without the room."""
        p = self.params
        m, w = p.smoothing_margin_m, p.turn_swing_m
        clearances = [(m, 0.0), (m / 2.0, 0.0), (0.0, 0.0)] if m > 0.0 else [(0.0, 0.0)]
        rows: list[tuple[int, float, float, float]] = []
        for k, (route_m, curve_m) in enumerate(clearances):
            rows += [(k, route_m, curve_m, w)] + ([(k, route_m, curve_m, 0.0)] if w > 0.0 else [])
        if p.margin_m > 0.0:
            rows.append((len(clearances), 0.0, -p.margin_m / 2.0, 0.0))
        searches = [p.algorithm] + (["rrt_connect"] if p.algorithm == "lattice" else [])
        return [
            _Tier(a, (k,) if a == p.algorithm else (k, 1), route_m, curve_m, swing_m)
            for a in searches
            for k, route_m, curve_m, swing_m in rows
        ]

    def _route(
        self,
        cm: Costmap,
        base: GridChecker,
        s_cell: tuple[float, float],
        g_cell: tuple[float, float],
        start: tuple[float, float],
        goal: tuple[float, float],
        margin: float,
        rng: np.random.Generator,
        deadline: float,
        algorithm: str | None = None,
    ) -> RouteOutcome:
        p = self.params
        algorithm = p.algorithm if algorithm is None else algorithm
        chk, budget = base, p.max_iterations
        if margin != 0.0:
            # The margin tiers are a nicety: a quarter of the budgets each.
            budget = max(1, p.max_iterations // 4)
            deadline = min(deadline, time.perf_counter() + p.time_budget_s / 4.0)
            chk = cm.checker(p.inflation_m + margin, self._carves(cm, start, goal, margin))
        lattice = None
        if algorithm == "lattice":
            lattice = cm.lattice(p.inflation_m + margin, p.lattice_cell_m)
        return find_route(
            chk,
            s_cell,
            g_cell,
            algorithm=algorithm,
            lattice=lattice,
            step_cells=p.step_m / cm.resolution_m,
            max_iterations=budget,
            goal_bias=p.goal_bias,
            random_shortcuts_n=p.random_shortcuts,
            pull_passes=p.pull_passes,
            rng=rng,
            deadline=deadline,
            # A margin tier is a nicety: where the lattice misses its (narrowed) passages, the
            # next tier's lattice may not, and RRT-Connect only runs on the last.
            fallback=margin == 0.0,
        )

    def _straight_first(
        self, task: _Task, smooth_chk: GridChecker, tier: _Tier, curve: Curve
    ) -> tuple[Curve, list[tuple[float, float]]] | None:
        """A route that first runs straight along the heading, when its curve turns wider.

        The lead-in of ``curve`` had to be tighter than the configured radius, or none fitted
        (the curve leaves along its first edge, which the robot cannot turn to on the spot):
        the route's first corners leave no room for a wide arc. Running straight one or two
        radii first (where free) and routing on from there gives the first turn room for a
        corner arc of that radius; the result is taken when it leaves along the heading where
        ``curve`` does not, or when its tightest arc is wider than ``curve``'s, and in both
        cases when it is at most a half circle (pi R) longer.
        """
        p = self.params
        res = task.cm.resolution_m
        s_cell = task.s_cell
        radius = p.min_turning_radius_m / res
        length = polyline_length(curve.points)
        c, s = math.cos(task.start.yaw_rad), math.sin(task.start.yaw_rad)
        for d in (radius, 2.0 * radius):
            ahead = (s_cell[0] + d * c, s_cell[1] + d * s)
            if not smooth_chk.segment_free(*s_cell, *ahead):
                break
            route = self._route(
                task.cm,
                task.base,
                ahead,
                task.g_cell,
                task.start_xy,
                task.goal,
                tier.route_margin_m,
                np.random.default_rng([task.seed, tier.rng_key[0], round(d)]),
                min(task.deadline, time.perf_counter() + p.time_budget_s / 4.0),
            )
            if route.points is None:
                continue
            corners = [s_cell, *route.points]
            alt = smooth(
                smooth_chk,
                corners,
                task.start.yaw_rad,
                radius=radius,
                floor=p.min_turning_radius_floor_m / res,
                spacing=p.curve_spacing_m / res,
                swing=tier.swing_m / res,
                behind=self._behind(task, tier.curve_margin_m),
            )
            if alt is None or polyline_length(alt.points) > length + math.pi * radius:
                continue
            aligns = alt.heading_aligned and not curve.heading_aligned
            if aligns or alt.min_radius > curve.min_radius * (1.0 + 1e-6):
                return alt, corners
        return None

    def _curvature_search(self, task: _Task, swing_m: float = 0.0) -> tuple[Curve | None, int]:
        """The hybrid A* curve (``hybrid.curvature_search``) on the base clearance, led by the
        lattice's distances to the goal (None when it finds none), and its expansions; with
        ``swing_m`` > 0 its arcs keep that much outer room. Once the curve has left the carve
        round the start, it keeps the full clearance (a curve that loops back past the start
        gets no carve there)."""
        p = self.params
        cm = task.cm
        res = cm.resolution_m
        lattice = cm.lattice(p.inflation_m, p.lattice_cell_m)
        coarse = lattice.distances_from(task.base, task.g_cell)
        if coarse is None:
            return None, 0
        field = heuristic_field(coarse, lattice.factor, cm.height, cm.width)
        floor = p.min_turning_radius_floor_m / res
        radii = tuple(sorted({floor, max(floor, 2.0 * floor), p.min_turning_radius_m / res}))
        start_carve = self._carves(cm, task.start_xy, task.goal, 0.0)[0]
        return curvature_search(
            task.base,
            task.s_cell,
            task.start.yaw_rad,
            task.g_cell,
            field,
            radii=radii,
            step=max(1.0, _SEARCH_STEP_M / res),
            spacing=p.curve_spacing_m / res,
            bin_cells=float(lattice.factor),
            max_expansions=p.curvature_search_expansions,
            deadline=time.perf_counter() + p.time_budget_s,
            swing=swing_m / res,
            behind=self._behind(task, 0.0),
            away=(self._strict(task, 0.0), start_carve.radius_m / res),
        )

    def _strict(self, task: _Task, curve_margin_m: float) -> GridChecker:
        """The checker of the curve's clearance with the carve round the goal only: where the
        body lies beside the start, or a curve comes back past it, the start's carve (which
        lets a plan leave from beside an obstacle) does not hold."""
        inflation = self.params.inflation_m + min(0.0, curve_margin_m)
        goal_carve = self._carves(task.cm, task.start_xy, task.goal, curve_margin_m)[1]
        return task.cm.checker(inflation, [goal_carve])

    def _behind(self, task: _Task, curve_margin_m: float) -> Behind | None:
        """The stretch before each arc that keeps its outer room too (``turn_swing_behind_m``),
        checked on ``_strict``; None when no stretch is asked."""
        p = self.params
        if p.turn_swing_behind_m <= 0.0:
            return None
        length = p.turn_swing_behind_m / task.cm.resolution_m
        return Behind(length, self._strict(task, curve_margin_m))

    def _carve(
        self, cm: Costmap, xy: tuple[float, float], margin: float, min_clearance_m: float
    ) -> Carve:
        radius = self.params.inflation_m + margin + 2.0 * cm.resolution_m
        return Carve(xy[0], xy[1], radius, min_clearance_m)

    def _carves(
        self, cm: Costmap, start: tuple[float, float], goal: tuple[float, float], margin: float
    ) -> list[Carve]:
        p = self.params
        return [
            self._carve(cm, start, margin, p.body_half_width_m),
            self._carve(cm, goal, margin, p.goal_clearance_m),
        ]


def _distance_to_polyline(pts: np.ndarray, xy: tuple[float, float]) -> float:
    """Distance (m) from a point to a polyline of (N, 2) points."""
    q = np.asarray(xy, dtype=np.float64)
    if pts.shape[0] == 1:
        return float(np.hypot(*(pts[0] - q)))
    a, b = pts[:-1], pts[1:]
    ab = b - a
    den = np.einsum("ij,ij->i", ab, ab)
    s = np.clip(np.einsum("ij,ij->i", q - a, ab) / np.where(den > 0.0, den, 1.0), 0.0, 1.0)
    nearest = a + ab * s[:, None]
    return float(np.min(np.hypot(*(nearest - q).T)))


def _xy(x: float, y: float) -> str:
    return f"({x:.2f}, {y:.2f})"
