"""Gauss-Newton scan matching on the multi-resolution occupancy map (Bao et al. 2024, eq. 1-2).

The pose ξ = (x, y, θ) of the laser in the world minimises Σ_i [1 − M(S_i(ξ))]², where S_i(ξ) is
scan end point i moved into the world by ξ and M the map's occupancy probability, bilinearly
interpolated between cell centres together with its gradient ∇M (Kohlbrecher et al., "A flexible
and scalable SLAM system with full 3D motion estimation", SSRR 2011, eq. 4-13). Linearising
M(S_i(ξ + Δξ)) ≈ M(S_i(ξ)) + ∇M · ∂S_i/∂ξ · Δξ gives the step

    Δξ = H⁻¹ Σ_i [∇M ∂S_i/∂ξ]ᵀ [1 − M(S_i(ξ))],   H = Σ_i [∇M ∂S_i/∂ξ]ᵀ [∇M ∂S_i/∂ξ],

    ∂S_i/∂ξ = [[1, 0, −sin θ·p_x − cos θ·p_y], [0, 1, cos θ·p_x − sin θ·p_y]].

Matching runs coarse to fine, each level starting from the previous level's result; as in
hector_slam one step is taken before the loop, the rotation step is clamped, and there is no
damping. Unlike hector the loop stops early once the step is negligible (it saves time only).

Unlike hector, too, a step is taken only in the directions the scan constrains (solution
remapping: Zhang, Kaess & Singh, "On degeneracy of optimization-based state estimation
problems", ICRA 2016). H's eigenvalues say how strongly each direction is constrained; with the
rotation measured as arc length at the points' RMS range (so all three are metres) and times
the cell size squared, an eigenvalue counts end points: a point on a wall edge, whose occupancy
rises by one across a cell in that direction, adds one. A direction weaker than
``min_constraint_points`` carries no information, only noise, and H⁻¹ divides by that
noise; the step leaves it at the level's estimate. This happens on coarse levels whose walls
are saturated several cells thick: the occupancy is flat there, a scan at the right pose has
almost no gradient, and the plain step can go anywhere (0.37 m from a prediction 1 cm off,
tests/onboard/slam/test_matcher.py), and along a straight corridor. Where every direction is
constrained the step is the plain Gauss-Newton step, to the bit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import numpy as np
import numpy.typing as npt

from onboard.slam.grid import FloatArray, LogOddsGrid

F32Array = npt.NDArray[np.float32]
BoolArray = npt.NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class LevelResult:
    """Gauss-Newton state after the last step on one level."""

    pose: FloatArray
    hessian: FloatArray
    residual_sq_sum: float
    points_inside: int


def _linearise(
    grid: LogOddsGrid, px: FloatArray, py: FloatArray, pose: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray, int]:
    """H (3x3), the gradient-weighted residual sum g (3,), the residuals and the inside count.

    ``px``, ``py`` (n,) the points in the laser frame, metres (contiguous: they are read many
    times); ``pose`` (x_m, y_m, yaw_rad) in the world.
    """
    c, s = math.cos(pose[2]), math.sin(pose[2])
    inv_res = 1.0 / grid.resolution_m
    # The points rotated into the world (kept: the Jacobian's rotation column reuses them),
    # then map coordinates with cell centres at integers.
    rx = c * px - s * py
    ry = s * px + c * py
    u = (rx + (pose[0] - grid.origin_x_m)) * inv_res - 0.5
    v = (ry + (pose[1] - grid.origin_y_m)) * inv_res - 0.5
    w, h = grid.width, grid.height
    u0 = np.floor(u)
    v0 = np.floor(v)
    fu = u - u0
    fv = v - v0
    # u in [0, w - 1) <=> floor(u) in [0, w - 2]; the unsigned view puts negative cells (and
    # nan, which casts to the most negative integer) outside
    iu = u0.astype(np.intp)
    iv = v0.astype(np.intp)
    inside = iu.view(np.uintp) < w - 1
    inside &= iv.view(np.uintp) < h - 1
    m00, m10, m01, m11 = _corners(grid, iu, iv, inside)
    # the cell values are float32: their differences stay float32 as in the plain formulas
    a = m10 - m00
    d = m01 - m00
    ba = m11 - m01
    ba -= a
    val = fu * ba
    val += d
    val *= fv
    val += m00 + fu * a
    keep = inside.astype(np.float64)
    gu = fv * ba
    gu += a
    gu *= keep
    gu *= inv_res
    gv = fu * (m11 - m10 - m01 + m00)
    gv += d
    gv *= keep
    gv *= inv_res
    resid = 1.0 - val
    resid *= keep
    jac = np.empty((px.shape[0], 3), dtype=np.float64)
    jac[:, 0] = gu
    jac[:, 1] = gv
    # ∂S/∂θ = (-ry, rx): gu·(-ry) + gv·rx, the same number to the bit (negation is exact)
    jac[:, 2] = gv * rx - gu * ry
    hess = jac.T @ jac
    grad = jac.T @ resid
    return hess, grad, resid, int(np.count_nonzero(inside))


def _corners(
    grid: LogOddsGrid, iu: npt.NDArray[np.intp], iv: npt.NDArray[np.intp], inside: BoolArray
) -> tuple[F32Array, F32Array, F32Array, F32Array]:
    """Occupancy probabilities of cells (iu, iv), (iu+1, iv), (iu, iv+1), (iu+1, iv+1).

    One tile look-up per point: a tile's slot also holds the first column and row of the tiles
    to its right and above (onboard.slam.grid). Points not ``inside`` read the unknown tile.
    """
    iu *= inside  # outside points read cell 0, then count for nothing
    iv *= inside
    sh, m, stride = grid.tile_shift, grid.tile_cells - 1, grid.stride
    lin = iv >> sh
    lin *= grid.tiles_x
    lin += iu >> sh
    lin = grid.table.take(lin)  # where the tile's slot begins in the pool
    iv &= m
    iv *= stride
    lin += iv
    iu &= m
    lin += iu
    quad = np.add.outer(np.array([0, 1, stride, stride + 1], dtype=np.intp), lin)
    m00, m10, m01, m11 = grid.codes.prob.take(grid.pool.take(quad))
    return m00, m10, m01, m11


def _smallest_eigenvalue_bound(h: list[list[float]], arm_m: float) -> float:
    """A lower bound on the smallest eigenvalue of the symmetric positive semi-definite H
    scaled to ``diag(1, 1, 1/arm_m)·H·diag(1, 1, 1/arm_m)``: det / (sum of the principal 2x2
    minors) = λ1λ2λ3 / (λ1λ2 + λ1λ3 + λ2λ3), which lies between λ1/3 and λ1 (0 if H is
    singular). Nine floats in plain Python: a third of an ``eigvalsh`` call."""
    a, b, e = h[0][0], h[0][1], h[1][1]
    c, f, i = h[0][2] / arm_m, h[1][2] / arm_m, h[2][2] / (arm_m * arm_m)
    m_ab = a * e - b * b
    m_ac = a * i - c * c
    m_bc = e * i - f * f
    det = a * m_bc - b * (b * i - f * c) + c * (b * f - e * c)
    minors = m_ab + m_ac + m_bc
    return det / minors if minors > 0.0 else 0.0


def _constrained_step(hess: FloatArray, grad: FloatArray, arm_m: float, floor: float) -> FloatArray:
    """H⁻¹g in the directions whose eigenvalue (rotation as arc length at ``arm_m``) is at
    least ``floor``; nothing along the others (Zhang et al. 2016's solution remapping).

    With every direction constrained this is ``np.linalg.solve(hess, grad)`` itself, so the
    pose is the same number to the bit as a plain Gauss-Newton step's. Raises LinAlgError as
    ``solve`` does.
    """
    if _smallest_eigenvalue_bound(hess.tolist(), arm_m) >= floor:
        return cast(FloatArray, np.linalg.solve(hess, grad))
    scale = np.array([1.0, 1.0, 1.0 / arm_m])
    lam, vec = np.linalg.eigh(hess * np.outer(scale, scale))
    if lam[0] >= floor:  # the bound is up to 3x low
        return cast(FloatArray, np.linalg.solve(hess, grad))
    strong = vec[:, lam >= floor]
    # the scaled step is V_s Λ_s⁻¹ V_sᵀ (D g); back to radians with D again
    step: FloatArray = scale * (strong @ ((strong.T @ (scale * grad)) / lam[lam >= floor]))
    return step


def match_level(
    grid: LogOddsGrid,
    points: FloatArray,
    start: FloatArray,
    *,
    iterations: int,
    max_rotation_step_rad: float,
    converge_m: float,
    converge_rad: float,
    min_constraint_points: float,
) -> LevelResult:
    """Gauss-Newton on one level: one step, then up to ``iterations`` more, each only in the
    directions constrained by at least ``min_constraint_points`` (module docstring)."""
    pose = np.array(start, dtype=np.float64)
    hess = np.zeros((3, 3))
    rss = 0.0
    inside = 0
    px = np.ascontiguousarray(points[:, 0])
    py = np.ascontiguousarray(points[:, 1])
    arm_m = math.sqrt(float(px @ px + py @ py) / max(1, px.shape[0])) or 1.0
    # an eigenvalue below this (H with the rotation in metres of arc) is a degenerate direction
    floor = min_constraint_points / (grid.resolution_m * grid.resolution_m)
    for _ in range(iterations + 1):
        hess, grad, resid, inside = _linearise(grid, px, py, pose)
        rss = float(resid @ resid)
        if inside < 3:
            break
        try:
            step = _constrained_step(hess, grad, arm_m, floor)
        except np.linalg.LinAlgError:
            break
        if not (math.isfinite(step[0]) and math.isfinite(step[1]) and math.isfinite(step[2])):
            break  # (np.all(np.isfinite(step)) costs ten times as much on 3 numbers)
        step[2] = min(max(step[2], -max_rotation_step_rad), max_rotation_step_rad)
        pose += step
        if math.hypot(step[0], step[1]) < converge_m and abs(step[2]) < converge_rad:
            break
    pose[2] = math.remainder(pose[2], 2.0 * math.pi)
    return LevelResult(pose=pose, hessian=hess, residual_sq_sum=rss, points_inside=inside)


def match_scan(
    levels: list[LogOddsGrid],
    points_by_level: list[FloatArray],
    start: FloatArray,
    *,
    iterations_fine: int,
    iterations_coarse: int,
    max_rotation_step_rad: float,
    converge_m: float,
    converge_rad: float,
    min_constraint_points: float,
) -> LevelResult:
    """Match coarse to fine; ``points_by_level[k]`` are the laser-frame points used on level k."""
    pose = np.array(start, dtype=np.float64)
    result: LevelResult | None = None
    for k in range(len(levels) - 1, -1, -1):
        result = match_level(
            levels[k],
            points_by_level[k],
            pose,
            iterations=iterations_fine if k == 0 else iterations_coarse,
            max_rotation_step_rad=max_rotation_step_rad,
            converge_m=converge_m,
            converge_rad=converge_rad,
            min_constraint_points=min_constraint_points,
        )
        pose = result.pose
    if result is None:
        raise ValueError("at least one map level is needed")
    return result


def occupancy_at(grid: LogOddsGrid, xy_m: FloatArray) -> FloatArray:
    """Bilinearly interpolated occupancy probability at world points (n, 2); 0.5 outside."""
    u = (xy_m[:, 0] - grid.origin_x_m) / grid.resolution_m - 0.5
    v = (xy_m[:, 1] - grid.origin_y_m) / grid.resolution_m - 0.5
    w, h = grid.width, grid.height
    inside = (u >= 0.0) & (u < w - 1) & (v >= 0.0) & (v < h - 1)
    u0, v0 = np.floor(u), np.floor(v)
    fu, fv = u - u0, v - v0
    iu = np.where(inside, u0, 0.0).astype(np.intp)
    iv = np.where(inside, v0, 0.0).astype(np.intp)
    m00, m10, m01, m11 = _corners(grid, iu, iv, inside)
    val = (1 - fv) * ((1 - fu) * m00 + fu * m10) + fv * ((1 - fu) * m01 + fu * m11)
    return np.where(inside, val, 0.5)
