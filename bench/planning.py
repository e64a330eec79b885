"""Planner benchmark: our lattice search and RRT-Connect / RRT beside OMPL's RRTConnect / RRT.

Three 400 x 400 maps at 0.05 m (20 m x 20 m), already inflated: random boxes, a maze with a
few loops, rooms with doors. The same start/goal pairs go to every planner. For each we print
the success rate, the median and p90 planning time (solve plus simplification, wall clock) and
the median ratio of path length to the optimal any-angle length. The optimal reference is a
visibility graph over the convex corners of the blocked cells, computed here with its own
segment test (a segment is valid when its open part meets no blocked cell's interior), which
also checks every returned path.

OMPL gets the same grid: state validity = the cell lookup, motion validity = the same exact
grid traversal our planner uses (so both pay the same per-check cost; the difference is the
algorithm and the simplifier); it runs with its defaults (range = 0.2 x extent) and
``simplifySolution()``.

"ours lattice" is ``plan_on_grid`` (the lattice route, RRT-Connect where it has none), warm:
its per-grid checker and lattice are reused across queries; "cold" empties that cache before
each query. "ours RRT-Connect" / "ours RRT" are the tree searches with the same shortening.

Second part (``--headings``): ``Planner.plan`` on the same maps and queries with a random start
heading each, and the radii of the lead-in arcs (see ``heading_bench``).

Third part, what the robot feels: ``Planner.plan`` (costmap, tiers, route, smoothing) on
SLAM-like views of the simulation scenes: a 1024 x 1024 view at 0.05 m (the size of the default
SLAM map), unknown except what 720 LiDAR beams from the start pose see of the scene (free up to
the first hit, occupied there). A fresh planner per call (cold costmap cache, as after a map
update), seeds 0..N-1, once with the costmap window (default) and once on the whole view
(``window_pad_m=None``, the first-round behaviour); OMPL RRTConnect + ``simplifySolution`` on
the planner's own inflated window grid is the peer (no costmap, no smoothing in its figure).

Fourth part, building-scale grids (``--big boxes,rooms``): 2000 x 2000 cells at 0.05 m (100 m),
where the node cap makes the lattice's coarse cells 1.6 m wide: 140 boxes of 1.5-8 m, or 5 x 5
rooms of 20 m with doors of 0.7-1.2 m and boxes in them. ``plan_on_grid`` (the refined lattice)
beside the coarse lattice alone (the cap's factor without refined levels, 19 cells: the lattice
before the refinement) and the optimal length on the same grid (``Reference`` with tangent
edges only: a shortest path bends round a convex corner on a line that touches the corner's
cell only there, so the other edges can be left out), warm; the build times (checker and
lattice) and the graphs' node counts are printed after each map's rows.

    .venv/bin/python -m bench.planning [--queries 60] [--seed 1] [--no-ompl] [--maps boxes,maze]
        [--headings boxes,maze,rooms] [--scenes open,cluttered,rooms,corridor] [--plans 10]
        [--big boxes,rooms] [--big-queries 30]
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import time
from collections.abc import Callable

import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView, Pose2D
from onboard.planning import Planner as OnboardPlanner
from onboard.planning import PlannerParams, PlanResult, plan_on_grid
from onboard.planning import grid as grid_module
from onboard.planning.collision import GridChecker
from onboard.planning.lattice import Lattice, lattice_factor
from onboard.planning.route import find_route
from simbackend.scenes import BoxObstacle, Scene, load_scene

N = 400
RES = 0.05
Grid = npt.NDArray[np.bool_]
Point = tuple[float, float]


# ----------------------------------------------------------------------------- maps
def _rect(g: Grid, x0_m: float, y0_m: float, x1_m: float, y1_m: float) -> None:
    a, b = max(0, round(x0_m / RES)), min(N, round(x1_m / RES))
    c, d = max(0, round(y0_m / RES)), min(N, round(y1_m / RES))
    g[c:d, a:b] = True


def boxes_map(rng: np.random.Generator) -> Grid:
    g = np.zeros((N, N), dtype=bool)
    for _ in range(45):
        w, h = rng.uniform(0.6, 3.0, 2)
        x, y = rng.uniform(0.0, 20.0 - w), rng.uniform(0.0, 20.0 - h)
        _rect(g, x, y, x + w, y + h)
    return g


def maze_map(rng: np.random.Generator) -> Grid:
    """An 8 x 8 maze of 2.5 m cells, walls 0.5 m thick (inflated), ~10 extra openings."""
    n, cell, wall = 8, 2.5, 0.5
    g = np.zeros((N, N), dtype=bool)
    right = np.ones((n, n), dtype=bool)  # wall east of cell (i, j)
    up = np.ones((n, n), dtype=bool)  # wall north of cell (i, j)
    seen = np.zeros((n, n), dtype=bool)
    stack = [(0, 0)]
    seen[0, 0] = True
    while stack:
        i, j = stack[-1]
        nbrs = [
            (i + di, j + dj)
            for di, dj in ((1, 0), (-1, 0), (0, 1), (0, -1))
            if 0 <= i + di < n and 0 <= j + dj < n and not seen[i + di, j + dj]
        ]
        if not nbrs:
            stack.pop()
            continue
        a, b = nbrs[int(rng.integers(len(nbrs)))]
        if a != i:
            right[min(i, a), j] = False
        else:
            up[i, min(j, b)] = False
        seen[a, b] = True
        stack.append((a, b))
    for _ in range(10):
        i, j = rng.integers(0, n - 1, 2)
        if rng.random() < 0.5:
            right[i, j] = False
        else:
            up[i, j] = False
    for i in range(n):
        for j in range(n):
            x, y = i * cell, j * cell
            if right[i, j] and i < n - 1:
                _rect(
                    g, x + cell - wall / 2, y - wall / 2, x + cell + wall / 2, y + cell + wall / 2
                )
            if up[i, j] and j < n - 1:
                _rect(
                    g, x - wall / 2, y + cell - wall / 2, x + cell + wall / 2, y + cell + wall / 2
                )
    return g


def rooms_map(rng: np.random.Generator) -> Grid:
    """4 x 4 rooms of 5 m, walls 0.5 m thick, doors 0.6 m wide (inflated) at random places."""
    n, room, wall, door = 4, 5.0, 0.5, 0.6
    g = np.zeros((N, N), dtype=bool)
    for k in range(1, n):
        c = k * room
        _rect(g, c - wall / 2, 0.0, c + wall / 2, 20.0)
        _rect(g, 0.0, c - wall / 2, 20.0, c + wall / 2)
    for k in range(1, n):
        c = k * room
        for r in range(n):
            for vertical in (True, False):
                if rng.random() < 0.2:
                    continue  # some walls have no door
                s = r * room + rng.uniform(wall / 2 + 0.3, room - wall / 2 - door - 0.3)
                if vertical:
                    g[
                        round(s / RES) : round((s + door) / RES),
                        round((c - wall / 2) / RES) : round((c + wall / 2) / RES),
                    ] = False
                else:
                    g[
                        round((c - wall / 2) / RES) : round((c + wall / 2) / RES),
                        round(s / RES) : round((s + door) / RES),
                    ] = False
    return g


# ------------------------------------------------------------ independent reference
def visible(g: Grid, p: Point, q: Point) -> bool:
    """True when the open segment p-q (cell units) meets no blocked cell's interior."""
    h, w = g.shape
    (x0, y0), (x1, y1) = p, q
    dx, dy = x1 - x0, y1 - y0
    ts = [np.array([0.0, 1.0])]
    if dx != 0.0:
        lo, hi = sorted((x0, x1))
        ks = np.arange(math.ceil(lo), math.floor(hi) + 1)
        ts.append((ks - x0) / dx)
    if dy != 0.0:
        lo, hi = sorted((y0, y1))
        ks = np.arange(math.ceil(lo), math.floor(hi) + 1)
        ts.append((ks - y0) / dy)
    t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
    mid = 0.5 * (t[:-1] + t[1:])
    mid = mid[np.diff(t) > 1e-12]
    if mid.size == 0:
        return True
    mx, my = x0 + dx * mid, y0 + dy * mid

    def blocked_at(cx: npt.NDArray[np.int64], cy: npt.NDArray[np.int64]) -> npt.NDArray[np.bool_]:
        inside = (cx >= 0) & (cx < w) & (cy >= 0) & (cy < h)
        out = ~inside
        out[inside] = g[cy[inside], cx[inside]]
        return out

    cx, cy = np.floor(mx).astype(np.int64), np.floor(my).astype(np.int64)
    on_x = (dx == 0.0) and float(x0).is_integer()
    on_y = (dy == 0.0) and float(y0).is_integer()
    if on_x:  # along a vertical grid line: blocked only where both sides are
        return not bool(np.any(blocked_at(cx - 1, cy) & blocked_at(cx, cy)))
    if on_y:
        return not bool(np.any(blocked_at(cx, cy - 1) & blocked_at(cx, cy)))
    return not bool(np.any(blocked_at(cx, cy)))


def path_valid(g: Grid, pts_m: list[Point]) -> bool:
    c = [(x / RES, y / RES) for x, y in pts_m]
    return all(visible(g, c[i], c[i + 1]) for i in range(len(c) - 1))


class Reference:
    """Shortest any-angle paths by a visibility graph over the blocked cells' convex corners."""

    def __init__(self, g: Grid, tangent_only: bool = False) -> None:
        self.g = g
        h, w = g.shape
        pad = np.ones((h + 2, w + 2), dtype=bool)
        pad[1:-1, 1:-1] = g
        # vertex (i, j) touches cells [j-1..j] x [i-1..i] -> pad indices [j..j+1] x [i..i+1]
        count = (
            pad[:-1, :-1].astype(int) + pad[:-1, 1:] + pad[1:, :-1] + pad[1:, 1:]
        )  # shape (N+1, N+1), indexed [vy, vx]
        vy, vx = np.nonzero(count == 1)
        self.verts = [(float(x), float(y)) for x, y in zip(vx, vy, strict=True)]
        n = len(self.verts)
        # the diagonal direction from each corner into its one blocked cell
        qx = np.where(pad[vy, vx] | pad[vy + 1, vx], -1, 1)
        qy = np.where(pad[vy, vx] | pad[vy, vx + 1], -1, 1)
        rows, cols, vals = [], [], []
        for i in range(n):
            js = np.arange(i + 1, n)
            if tangent_only:
                # A shortest path bends round a corner on a line that touches the corner's
                # cell only there: neither way along the edge may point into the cell.
                dx, dy = vx[js] - vx[i], vy[js] - vy[i]
                at_i = dx * qx[i] * dy * qy[i] <= 0
                at_j = dx * qx[js] * dy * qy[js] <= 0
                js = js[at_i & at_j]
            for j in js:
                if visible(g, self.verts[i], self.verts[j]):
                    d = math.dist(self.verts[i], self.verts[j])
                    rows += [i, j]
                    cols += [j, i]
                    vals += [d, d]
        self._edges = (rows, cols, vals)

    def length_m(self, s: Point, t: Point) -> float:
        """Optimal length (m) between two world points; inf when they are not connected."""
        a, b = (s[0] / RES, s[1] / RES), (t[0] / RES, t[1] / RES)
        if visible(self.g, a, b):
            return math.dist(a, b) * RES
        n = len(self.verts)
        rows, cols, vals = (list(x) for x in self._edges)
        for k, p in ((n, a), (n + 1, b)):
            for i, v in enumerate(self.verts):
                if visible(self.g, p, v):
                    d = math.dist(p, v)
                    rows += [k, i]
                    cols += [i, k]
                    vals += [d, d]
        m = csr_matrix((vals, (rows, cols)), shape=(n + 2, n + 2))
        dist = dijkstra(m, directed=False, indices=n)
        return float(dist[n + 1]) * RES


Query = tuple[Point, Point, float]


def queries(
    g: Grid, ref: Reference, count: int, rng: np.random.Generator
) -> list[tuple[Point, Point, float]]:
    """Start/goal pairs at free cell centres, at least 5 m apart, connected; with optimal length."""
    free = np.argwhere(~g)
    out: list[Query] = []
    while len(out) < count:
        (sy, sx), (gy, gx) = free[rng.integers(len(free), size=2)]
        s = ((sx + 0.5) * RES, (sy + 0.5) * RES)
        t = ((gx + 0.5) * RES, (gy + 0.5) * RES)
        if math.dist(s, t) < 5.0:
            continue
        opt = ref.length_m(s, t)
        if math.isfinite(opt):
            out.append((s, t, opt))
    return out


# ----------------------------------------------------------------------------- planners
Planner = Callable[[Grid, Point, Point, int], list[Point] | None]


def ours_lattice(g: Grid, s: Point, t: Point, seed: int) -> list[Point] | None:
    return plan_on_grid(g, RES, s, t, time_budget_s=1.0, seed=seed)


def ours_lattice_cold(g: Grid, s: Point, t: Point, seed: int) -> list[Point] | None:
    """``plan_on_grid`` with its per-grid cache emptied first (checker and lattice rebuilt)."""
    grid_module._cache.clear()
    return plan_on_grid(g, RES, s, t, time_budget_s=1.0, seed=seed)


def ours_tree(algorithm: str) -> Planner:
    """The paper's RRT or RRT-Connect with our shortening, as ``plan_on_grid`` was before the
    lattice (checker built per call)."""

    def run(g: Grid, s: Point, t: Point, seed: int) -> list[Point] | None:
        checker = GridChecker(g)
        out = find_route(
            checker,
            (s[0] / RES, s[1] / RES),
            (t[0] / RES, t[1] / RES),
            algorithm=algorithm,
            step_cells=3.0 / RES,
            max_iterations=50000,
            goal_bias=0.05,
            random_shortcuts_n=40,
            pull_passes=6,
            rng=np.random.default_rng(seed),
            deadline=time.perf_counter() + 1.0,
        )
        return None if out.points is None else [(u * RES, v * RES) for u, v in out.points]

    return run


def ompl_planner(name: str) -> Planner | None:
    try:
        from ompl import base as ob
        from ompl import geometric as og
    except ImportError as e:  # pragma: no cover - depends on the environment
        print(f"OMPL unavailable ({e}); printing our figures only", file=sys.stderr)
        return None

    def run(g: Grid, s: Point, t: Point, seed: int) -> list[Point] | None:
        checker = GridChecker(g)
        space = ob.RealVectorStateSpace(2)
        bounds = ob.RealVectorBounds(2)
        bounds.setLow(0.0)
        bounds.setHigh(0, g.shape[1] * RES - 1e-9)
        bounds.setHigh(1, g.shape[0] * RES - 1e-9)
        space.setBounds(bounds)
        ss = og.SimpleSetup(space)
        si = ss.getSpaceInformation()
        ss.setStateValidityChecker(lambda st: checker.point_free(st[0] / RES, st[1] / RES))

        class ExactMotion(ob.MotionValidator):  # type: ignore[misc]
            def checkMotion(self, a: object, b: object) -> bool:
                return checker.segment_free(a[0] / RES, a[1] / RES, b[0] / RES, b[1] / RES)  # type: ignore[index]

        si.setMotionValidator(ExactMotion(si))
        st, gl = space.allocState(), space.allocState()
        st[0], st[1], gl[0], gl[1] = s[0], s[1], t[0], t[1]
        ss.setStartAndGoalStates(st, gl)
        ss.setPlanner(og.RRTConnect(si) if name == "RRTConnect" else og.RRT(si))
        ss.solve(1.0)
        if not ss.haveExactSolutionPath():
            return None
        ss.simplifySolution()
        p = ss.getSolutionPath()
        return [(p.getState(i)[0], p.getState(i)[1]) for i in range(p.getStateCount())]

    return run


def _length(pts: list[Point]) -> float:
    return sum(math.dist(pts[i], pts[i + 1]) for i in range(len(pts) - 1))


# -------------------------------------------------------------------- SLAM-like views
SLAM_CELLS = 1024


def scene_truth(scene: Scene, ox: float, oy: float) -> Grid:
    """The scene's walls and obstacles on the SLAM-sized grid whose corner is (ox, oy)."""
    ys, xs = np.mgrid[0:SLAM_CELLS, 0:SLAM_CELLS]
    cx, cy = ox + (xs + 0.5) * RES, oy + (ys + 0.5) * RES
    occ = np.zeros((SLAM_CELLS, SLAM_CELLS), dtype=bool)
    a = scene.arena
    (sx, sy), t = a.size_m, a.wall_thickness_m
    if a.walls:
        outer = (cx > -t) & (cx < sx + t) & (cy > -t) & (cy < sy + t)
        occ |= outer & ~((cx > 0.0) & (cx < sx) & (cy > 0.0) & (cy < sy))
    for ob in scene.obstacles:
        if isinstance(ob, BoxObstacle):
            c, s = math.cos(math.radians(ob.yaw_deg)), math.sin(math.radians(ob.yaw_deg))
            dx, dy = cx - ob.center[0], cy - ob.center[1]
            lx, ly = c * dx + s * dy, -s * dx + c * dy
            occ |= (np.abs(lx) <= ob.size[0] / 2.0) & (np.abs(ly) <= ob.size[1] / 2.0)
        else:
            occ |= np.hypot(cx - ob.center[0], cy - ob.center[1]) <= ob.radius
    return occ


def slam_like_view(scene: Scene, beams: int = 720, range_m: float = 12.0) -> OccupancyView:
    """What one LiDAR scan from the start pose maps of ``scene``; the rest unknown."""
    st = scene.start
    ox, oy = st.x - SLAM_CELLS * RES / 2.0, st.y - SLAM_CELLS * RES / 2.0
    occ = scene_truth(scene, ox, oy)
    cells = np.full((SLAM_CELLS, SLAM_CELLS), CELL_UNKNOWN, dtype=np.int8)
    ang = np.linspace(0.0, 2.0 * math.pi, beams, endpoint=False)
    r = np.arange(0.0, range_m, RES / 2.0)
    px = st.x + np.cos(ang)[:, None] * r[None, :]
    py = st.y + np.sin(ang)[:, None] * r[None, :]
    ix = np.floor((px - ox) / RES).astype(np.int64).clip(0, SLAM_CELLS - 1)
    iy = np.floor((py - oy) / RES).astype(np.int64).clip(0, SLAM_CELLS - 1)
    hit = occ[iy, ix]
    first = np.where(hit.any(axis=1), hit.argmax(axis=1), r.size)
    free = np.arange(r.size)[None, :] < first[:, None]
    cells[iy[free], ix[free]] = CELL_FREE
    rows = np.nonzero(first < r.size)[0]
    cells[iy[rows, first[rows]], ix[rows, first[rows]]] = CELL_OCCUPIED
    return OccupancyView(cells, RES, ox, oy, version=1)


def mission_bench(scenes: list[str], plans: int, ompl: Planner | None) -> None:
    print(
        f"\n{'scene':10} {'goal':12} {'planner':22} {'success':>8} {'med ms':>8} {'p90 ms':>8} "
        f"{'med len m':>9}"
    )
    leads: dict[str, tuple[list[float], list[float]]] = {}
    for name in scenes:
        scene = load_scene(name)
        view = slam_like_view(scene)
        st = scene.start
        start = Pose2D(st.x, st.y, math.radians(st.yaw_deg))
        for goal in scene.goals:
            g = (goal.x, goal.y)
            rows: dict[str, tuple[list[float], list[float]]] = {}
            lead = leads.setdefault(name, ([], []))
            for label, params in (
                ("ours plan (window)", PlannerParams()),
                ("ours plan (whole)", PlannerParams(window_pad_m=None)),
            ):
                times, lengths = [], []
                for seed in range(plans):
                    t0 = time.perf_counter()
                    res = OnboardPlanner(params).plan(view, start, g, seed=seed)
                    times.append(time.perf_counter() - t0)
                    if params.window_pad_m is not None:
                        lead[0].append(lead_in_radius_m(res))
                        lead[1].append(res.stats.min_radius_m if res.ok else math.nan)
                    if res.ok and res.path is not None:
                        lengths.append(res.path.length_m())
                rows[label] = (times, lengths)
            if ompl is not None:
                planner = OnboardPlanner(PlannerParams())
                cm = planner.costmap(view, [(start.x_m, start.y_m), g])
                grid = cm.blocked(planner.params.inflation_m)
                s_m = ((start.x_m - cm.origin_x_m), (start.y_m - cm.origin_y_m))
                g_m = ((g[0] - cm.origin_x_m), (g[1] - cm.origin_y_m))
                times, lengths = [], []
                for seed in range(plans):
                    t0 = time.perf_counter()
                    pts = ompl(grid, s_m, g_m, seed)
                    times.append(time.perf_counter() - t0)
                    if pts is not None:
                        lengths.append(_length(pts))
                rows["OMPL RRTConnect (grid)"] = (times, lengths)
            for label, (times, lengths) in rows.items():
                med_len = statistics.median(lengths) if lengths else math.nan
                print(
                    f"{name:10} {g!s:12} {label:22} {len(lengths) / plans:8.0%} "
                    f"{statistics.median(times) * 1e3:8.1f} "
                    f"{float(np.quantile(times, 0.9)) * 1e3:8.1f} {med_len:9.2f}",
                    flush=True,
                )
    print(RADIUS_HEADER.replace("lead-in arcs", "lead-in arcs, plan (window)"))
    for name, (radii, tightest) in leads.items():
        print(radius_row(name, radii, tightest))


def lead_in_radius_m(res: PlanResult) -> float:
    """The start arc's radius from the curve itself (inf: no arc needed; nan: no path; 0: the
    curve does not leave along the heading, no lead-in fitted)."""
    if res.path is None or res.path.curvature_per_m is None:
        return math.nan
    if not res.stats.heading_aligned:
        return 0.0
    k = float(res.path.curvature_per_m[0])
    return math.inf if k == 0.0 else 1.0 / abs(k)


def radius_row(label: str, radii: list[float], tightest: list[float]) -> str:
    """Lead-in radii (finite = an arc was needed) and each curve's tightest radius."""
    arcs = np.array([r for r in radii if math.isfinite(r) and r > 0.0])
    unaligned = sum(r == 0.0 for r in radii)
    tight = np.array([r for r in tightest if not math.isnan(r)])
    if arcs.size == 0:
        return f"{label:28} no lead-in arcs, {unaligned} unaligned"
    return (
        f"{label:28} {unaligned:9d} {arcs.size:5d} {np.mean(arcs >= 0.999):8.0%} "
        f"{float(np.quantile(arcs, 0.1)):6.2f} {float(np.median(arcs)):6.2f} "
        f"{float(arcs.min()):6.2f} {np.mean(tight >= 0.999):9.0%}"
    )


RADIUS_HEADER = (
    f"{'lead-in arcs':28} {'unaligned':>9} {'arcs':>5} {'>= 1 m':>8} {'p10 m':>6} {'med m':>6} "
    f"{'min m':>6} {'curve >=1m':>9}"
)


def heading_bench(maps: list[str], count: int, seed: int) -> None:
    """``Planner.plan`` on the bench maps with a random start heading per query.

    The maps are already inflated, so the planner adds one cell (body half-width 0.025 m,
    margin 0.025 m; goals refused within 0.05 m). Prints success and time, then how wide the
    start arcs are (the tightest arcs of the missions' curves used to be these).
    """
    params = PlannerParams(body_half_width_m=0.025, margin_m=0.025, goal_clearance_m=0.05)
    print(f"\n{'map':6} {'Planner.plan, heading':22} {'success':>8} {'med ms':>8} {'p90 ms':>8}")
    stats: dict[str, tuple[list[float], list[float]]] = {}
    for mname in maps:
        rng = np.random.default_rng(seed)
        g = MAKERS[mname](rng)
        qs = queries(g, Reference(g), count, rng)
        view = OccupancyView(np.where(g, CELL_OCCUPIED, CELL_FREE).astype(np.int8), RES)
        planner = OnboardPlanner(params)
        times, radii, tightest, ok = [], [], [], 0
        hrng = np.random.default_rng(seed + 1)
        for k, (s, t, _) in enumerate(qs):
            yaw = float(hrng.uniform(-math.pi, math.pi))
            t0 = time.perf_counter()
            res = planner.plan(view, Pose2D(s[0], s[1], yaw), t, seed=k)
            times.append(time.perf_counter() - t0)
            ok += res.ok
            radii.append(lead_in_radius_m(res))
            tightest.append(res.stats.min_radius_m if res.ok else math.nan)
        stats[mname] = (radii, tightest)
        print(
            f"{mname:6} {'':22} {ok / len(qs):8.0%} {statistics.median(times) * 1e3:8.1f} "
            f"{float(np.quantile(times, 0.9)) * 1e3:8.1f}",
            flush=True,
        )
    print(RADIUS_HEADER)
    for mname, (radii, tightest) in stats.items():
        print(radius_row(mname, radii, tightest))


# ------------------------------------------------------------------ building-scale grids
BIG = 2000  # cells a side: 100 m at 0.05 m, where the lattice's node cap makes it coarse


def big_boxes_map(rng: np.random.Generator) -> Grid:
    """100 m square, 140 boxes of 1.5-8 m (inflated): gaps of every width between them."""
    g = np.zeros((BIG, BIG), dtype=bool)
    for _ in range(140):
        w, h = rng.integers(30, 160, 2)
        x, y = rng.integers(0, BIG - w), rng.integers(0, BIG - h)
        g[y : y + h, x : x + w] = True
    return g


def big_rooms_map(rng: np.random.Generator) -> Grid:
    """100 m square of 5 x 5 rooms of 20 m, walls 0.5 m thick, doors 0.7-1.2 m wide (inflated),
    one to three per wall, and a few boxes in every room."""
    g = np.zeros((BIG, BIG), dtype=bool)
    room, wall = 400, 10
    for k in range(1, 5):
        c = k * room
        g[:, c - wall // 2 : c + wall // 2] = True
        g[c - wall // 2 : c + wall // 2, :] = True
    for k in range(1, 5):
        c = k * room
        for r in range(5):
            for vertical in (True, False):
                for _ in range(int(rng.integers(1, 4))):
                    door = int(rng.integers(14, 25))
                    s = r * room + int(rng.integers(wall + 6, room - wall - door - 6))
                    if vertical:
                        g[s : s + door, c - wall // 2 : c + wall // 2] = False
                    else:
                        g[c - wall // 2 : c + wall // 2, s : s + door] = False
    for r in range(5):
        for q in range(5):
            for _ in range(3):
                w, h = rng.integers(20, 80, 2)
                x = q * room + int(rng.integers(wall + 20, room - wall - w - 20))
                y = r * room + int(rng.integers(wall + 20, room - wall - h - 20))
                g[y : y + h, x : x + w] = True
    return g


BIG_MAKERS = {"boxes": big_boxes_map, "rooms": big_rooms_map}


def coarse_lattice(g: Grid, s: Point, t: Point, seed: int) -> list[Point] | None:
    """``plan_on_grid``'s route search on the coarse lattice alone (no refined levels), warm."""
    checker, lattice = _coarse_cache(g)
    out = find_route(
        checker,
        (s[0] / RES, s[1] / RES),
        (t[0] / RES, t[1] / RES),
        algorithm="lattice",
        step_cells=grid_module._STEP_M / RES,
        max_iterations=grid_module._MAX_ITERATIONS,
        goal_bias=0.05,
        random_shortcuts_n=40,
        pull_passes=6,
        extra_fraction=grid_module._EXTRA,
        candidates=grid_module._CANDIDATES,
        rng=np.random.default_rng(seed),
        deadline=time.perf_counter() + 1.0,
        lattice=lattice,
    )
    return None if out.points is None else [(u * RES, v * RES) for u, v in out.points]


_coarse: dict[int, tuple[GridChecker, Lattice]] = {}


def _coarse_cache(g: Grid) -> tuple[GridChecker, Lattice]:
    if id(g) not in _coarse:
        # the node cap's factor as it is without refined levels (not a power of two)
        f0 = lattice_factor(100, 100, RES, grid_module._LATTICE_CELL_M)
        f = max(f0, math.ceil(math.sqrt(g.size / 12_000)))
        _coarse.clear()
        _coarse[id(g)] = (GridChecker(g), Lattice(g, f, finest=f))
    return _coarse[id(g)]


def big_bench(maps: list[str], count: int, seed: int) -> None:
    """Path length on 2000 x 2000 grids: ``plan_on_grid`` (refined lattice) beside the coarse
    lattice alone and the optimal length (the visibility graph's, ``Reference``), warm (the
    checker and lattice of a grid built once, their build time printed apart). The CPU time of
    the process (``time.process_time``) is printed beside the wall time: on a shared machine it
    is what an idle core would take."""
    print(
        f"\n{'2000^2':6} {'planner':18} {'success':>8} {'med ms':>8} {'p90 ms':>8} "
        f"{'med CPU ms':>10} {'med len/opt':>11} {'p95 len/opt':>11} {'max':>6} {'invalid':>7}"
    )
    for mname in maps:
        rng = np.random.default_rng(seed)
        g = BIG_MAKERS[mname](rng)
        t0 = time.perf_counter()
        ref = Reference(g, tangent_only=True)
        ref_s = time.perf_counter() - t0
        qs: list[Query] = []
        free = np.argwhere(~g)
        while len(qs) < count:
            (sy, sx), (gy, gx) = free[rng.integers(len(free), size=2)]
            s, t = ((sx + 0.5) * RES, (sy + 0.5) * RES), ((gx + 0.5) * RES, (gy + 0.5) * RES)
            if math.dist(s, t) >= 30.0 and math.isfinite(opt := ref.length_m(s, t)):
                qs.append((s, t, opt))
        builds = {}
        t0 = time.perf_counter()
        grid_module._cache.clear()
        grid_module._prepared(g, RES)
        builds["ours lattice"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        _coarse.clear()
        _coarse_cache(g)
        builds["coarse lattice"] = time.perf_counter() - t0
        for pname, plan in (("ours lattice", ours_lattice), ("coarse lattice", coarse_lattice)):
            times, cpu, ratios, ok, invalid = [], [], [], 0, 0
            for k, (s, t, opt) in enumerate(qs):
                t0, c0 = time.perf_counter(), time.process_time()
                pts = plan(g, s, t, k)
                times.append(time.perf_counter() - t0)
                cpu.append(time.process_time() - c0)
                if pts is None:
                    continue
                if not path_valid(g, pts):
                    invalid += 1
                    continue
                ok += 1
                ratios.append(_length(pts) / opt)
            q = np.quantile
            print(
                f"{mname:6} {pname:18} {ok / len(qs):8.0%} {statistics.median(times) * 1e3:8.1f} "
                f"{q(times, 0.9) * 1e3:8.1f} {statistics.median(cpu) * 1e3:10.1f} "
                f"{statistics.median(ratios):11.3f} "
                f"{float(q(ratios, 0.95)):11.3f} {max(ratios):6.3f} {invalid:7d}",
                flush=True,
            )
        nodes = _coarse_cache(g)[1].nodes, grid_module._prepared(g, RES)[1].nodes
        print(
            f"{mname:6} graph nodes: coarse {nodes[0]}, refined {nodes[1]}; build (checker "
            f"included): refined {builds['ours lattice'] * 1e3:.0f} ms, coarse "
            f"{builds['coarse lattice'] * 1e3:.0f} ms; reference {ref_s:.1f} s, "
            f"{len(ref.verts)} corners",
            flush=True,
        )


MAKERS = {"boxes": boxes_map, "maze": maze_map, "rooms": rooms_map}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--queries", type=int, default=60)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--maps", default="boxes,maze,rooms")
    ap.add_argument("--no-ompl", action="store_true")
    ap.add_argument("--scenes", default="open,cluttered,rooms,corridor", help="'' to skip")
    ap.add_argument("--plans", type=int, default=10, help="seeds per scene goal")
    ap.add_argument("--headings", default="boxes,maze,rooms", help="'' to skip")
    ap.add_argument("--big", default="boxes,rooms", help="2000 x 2000 maps; '' to skip")
    ap.add_argument("--big-queries", type=int, default=30)
    args = ap.parse_args(argv)
    if not args.no_ompl:
        try:  # OMPL logs every solve at INFO level
            from ompl import util as ou

            ou.setLogLevel(ou.LogLevel.LOG_WARN)
        except Exception as e:  # pragma: no cover
            print(f"OMPL log level not set: {e}", file=sys.stderr)
    planners: dict[str, Planner] = {
        "ours lattice": ours_lattice,
        "ours lattice cold": ours_lattice_cold,
        "ours RRT-Connect": ours_tree("rrt_connect"),
        "ours RRT": ours_tree("rrt"),
    }
    if not args.no_ompl:
        for name in ("RRTConnect", "RRT"):
            p = ompl_planner(name)
            if p is not None:
                planners[f"OMPL {name}"] = p
    print(
        f"{'map':6} {'planner':18} {'success':>8} {'med ms':>8} {'p90 ms':>8} "
        f"{'med len/opt':>11} {'p90 len/opt':>11} {'invalid':>7}"
    )
    for mname in [m for m in args.maps.split(",") if m]:
        rng = np.random.default_rng(args.seed)
        g = MAKERS[mname](rng)
        ref = Reference(g)
        qs = queries(g, ref, args.queries, rng)
        for pname, plan in planners.items():
            times, ratios, ok, invalid = [], [], 0, 0
            for k, (s, t, opt) in enumerate(qs):
                t0 = time.perf_counter()
                pts = plan(g, s, t, k)
                times.append(time.perf_counter() - t0)
                if pts is None:
                    continue
                if (
                    not path_valid(g, pts)
                    or math.dist(pts[0], s) > 1e-6
                    or math.dist(pts[-1], t) > 1e-6
                ):
                    invalid += 1
                    continue
                ok += 1
                ratios.append(_length(pts) / opt)
            q = np.quantile
            med_r = statistics.median(ratios) if ratios else math.nan
            p90_r = float(q(ratios, 0.9)) if ratios else math.nan
            print(
                f"{mname:6} {pname:18} {ok / len(qs):8.0%} {statistics.median(times) * 1e3:8.1f} "
                f"{q(times, 0.9) * 1e3:8.1f} {med_r:11.3f} {p90_r:11.3f} {invalid:7d}",
                flush=True,
            )
    if args.big:
        big_bench([m for m in args.big.split(",") if m], args.big_queries, args.seed)
    if args.headings:
        heading_bench([m for m in args.headings.split(",") if m], args.queries, args.seed)
    if args.scenes:
        mission_bench(args.scenes.split(","), args.plans, planners.get("OMPL RRTConnect"))
    return 0


if __name__ == "__main__":
    sys.exit(main())
