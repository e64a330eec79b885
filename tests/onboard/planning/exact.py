"""An independent collision test for the planning tests (not the planner's own traversal).

Geometry by the separating-axis theorem: a segment meets the open interior of an axis-aligned
square unless the segment's bounding box misses the square (the two box axes) or all four
corners lie on one side of the segment's line (the normal axis). Every blocked cell in the
segment's bounding box is tested at once with numpy. ``tol`` shrinks the squares, so touching
a cell's edge or corner is not a collision here (the planner is stricter: it refuses touching).
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def segment_hits(
    blocked: npt.NDArray[np.bool_],
    p: tuple[float, float],
    q: tuple[float, float],
    tol: float = 1e-7,
) -> bool:
    """Whether segment p-q (cell units) enters a blocked cell's interior or leaves the grid."""
    h, w = blocked.shape
    (x0, y0), (x1, y1) = p, q
    if min(x0, x1) < 0.0 or min(y0, y1) < 0.0 or max(x0, x1) > w or max(y0, y1) > h:
        return True
    ix0, ix1 = int(np.floor(min(x0, x1))), int(np.floor(max(x0, x1)))
    iy0, iy1 = int(np.floor(min(y0, y1))), int(np.floor(max(y0, y1)))
    ix1, iy1 = min(ix1, w - 1), min(iy1, h - 1)
    sub = blocked[iy0 : iy1 + 1, ix0 : ix1 + 1]
    ys, xs = np.nonzero(sub)
    if xs.size == 0:
        return False
    lx, ly = xs + ix0 + tol, ys + iy0 + tol
    hx, hy = lx + 1.0 - 2 * tol, ly + 1.0 - 2 * tol
    box = (max(x0, x1) > lx) & (min(x0, x1) < hx) & (max(y0, y1) > ly) & (min(y0, y1) < hy)
    nx, ny = -(y1 - y0), x1 - x0
    c = nx * x0 + ny * y0
    corners = np.stack([nx * cx + ny * cy - c for cx in (lx, hx) for cy in (ly, hy)])
    straddle = ~(np.all(corners > 0.0, axis=0) | np.all(corners < 0.0, axis=0))
    return bool(np.any(box & straddle))


def polyline_hits(blocked: npt.NDArray[np.bool_], pts: list[tuple[float, float]]) -> bool:
    return any(segment_hits(blocked, pts[i], pts[i + 1]) for i in range(len(pts) - 1))
