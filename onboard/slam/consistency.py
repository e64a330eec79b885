"""A map consistency figure for logs without ground truth.

Defined as the share of scan end points, placed in the world by the estimated poses, that land on
an occupied cell of the final map (``exact``) or within one cell of one (``near``, 8-neighbourhood).
A map with doubled walls or smeared corridors scores low: the scans taken before and after the
drift cannot all agree with one wall. A figure near 1 means every scan agrees with the map.
"""

from __future__ import annotations

import numpy as np

from onboard.datatypes import FloatArray, OccupancyView


def endpoint_consistency(view: OccupancyView, points_xy_m: FloatArray) -> tuple[float, float]:
    """(exact, near) shares in [0, 1] of world points (n, 2, metres); (nan, nan) if n = 0."""
    pts = np.asarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if pts.shape[0] == 0:
        return float("nan"), float("nan")
    occ = view.occupied()
    rows, cols = occ.shape
    ix = np.floor((pts[:, 0] - view.origin_x_m) / view.resolution_m).astype(np.int64)
    iy = np.floor((pts[:, 1] - view.origin_y_m) / view.resolution_m).astype(np.int64)
    padded = np.zeros((rows + 2, cols + 2), dtype=bool)
    padded[1:-1, 1:-1] = occ
    dilated = np.zeros_like(padded)
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            dilated[1:-1, 1:-1] |= padded[1 + dy : rows + 1 + dy, 1 + dx : cols + 1 + dx]
    inside = (ix >= 0) & (ix < cols) & (iy >= 0) & (iy < rows)
    exact = np.zeros(pts.shape[0], dtype=bool)
    near = np.zeros(pts.shape[0], dtype=bool)
    exact[inside] = occ[iy[inside], ix[inside]]
    near[inside] = dilated[iy[inside] + 1, ix[inside] + 1]
    n = pts.shape[0]
    return float(exact.sum()) / n, float(near.sum()) / n
