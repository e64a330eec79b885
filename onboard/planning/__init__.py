"""onboard.planning: lattice / RRT routes on the SLAM map, smoothed to a curve the snake can follow
(or, where no smoothing fits, a curvature search builds the curve: ``hybrid``).

``Planner(params).plan(view, start, goal)`` answers a ``PlanResult`` (a ``Path`` or a typed
failure); ``Planner.check_path`` says when the remaining path needs a replan;
``plan_on_grid`` is the bare route search on a caller's boolean grid (benchmarks).
See docs/planning.md.
"""

from onboard.planning.grid import plan_on_grid
from onboard.planning.params import PlannerParams
from onboard.planning.planner import Planner
from onboard.planning.result import PlanResult, PlanStats, PlanStatus, ReplanReason

__all__ = [
    "PlanResult",
    "PlanStats",
    "PlanStatus",
    "Planner",
    "PlannerParams",
    "ReplanReason",
    "plan_on_grid",
]
