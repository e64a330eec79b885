"""Gauss-Newton scan matching steps only along the directions a scan constrains.

``data/plateau_scan.npz`` is one scan of ``snake-sim run open --seed 1`` (t = 249.6 s) and the
three map levels it was matched on (cropped to the 8 m arena, log-odds per cell), with the
gyro-seeded prediction the SLAM started from and the LiDAR's true position. The walls of the
coarse levels have been hit so often that two cells across each face are saturated: the
occupancy is flat there, most end points have no gradient and the Hessian is nearly singular
(in every direction at the prediction, in one after a step), so an undamped step from a
prediction 1 cm off can land decimetres away, outside the basin, where the cost is flat again
and the finer levels cannot pull it back. A straight corridor is the same degeneracy by
geometry: nothing in the map varies along it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from onboard.slam.grid import LogOddsGrid
from onboard.slam.matcher import match_level, match_scan, occupancy_at
from onboard.slam.params import SlamParams

DATA = Path(__file__).parent / "data" / "plateau_scan.npz"
P = SlamParams()
GN = {
    "max_rotation_step_rad": P.max_rotation_step_rad,
    "converge_m": P.convergence_translation_m,
    "converge_rad": P.convergence_rotation_rad,
    "min_constraint_points": P.min_constraint_points,
}


def _grid(log_odds: np.ndarray, ox: float, oy: float, res: float) -> LogOddsGrid:
    """A grid holding ``log_odds`` (rows = y) with its lower left corner at (ox, oy)."""
    h, w = log_odds.shape
    grid = LogOddsGrid(
        res,
        origin_x_m=ox,
        origin_y_m=oy,
        width=w,
        height=h,
        log_odds_free=P.log_odds_free,
        log_odds_occupied=P.log_odds_occupied,
        limit=P.log_odds_limit,
        tile_cells=16,
    )
    flat = np.arange(w * h, dtype=np.intp)
    values = log_odds.astype(np.float32).reshape(-1)
    grid._write(flat, grid.codes.intern(values))  # the cells as given
    return grid


def _level(data: np.lib.npyio.NpzFile, k: int) -> LogOddsGrid:
    ox, oy, res = (float(v) for v in data[f"level{k}_origin"])
    return _grid(data[f"level{k}_log_odds"], ox, oy, res)  # the recorded cells as they were


@pytest.fixture(scope="module")
def plateau() -> tuple[list[LogOddsGrid], np.ndarray, np.ndarray, np.ndarray]:
    with np.load(DATA) as data:
        levels = [_level(data, k) for k in range(3)]
        return levels, data["points"], data["start"], data["truth"]


def _cost(grid: LogOddsGrid, points: np.ndarray, pose: np.ndarray) -> float:
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x = c * points[:, 0] - s * points[:, 1] + pose[0]
    y = s * points[:, 0] + c * points[:, 1] + pose[1]
    world = np.column_stack((x, y))
    return float(np.sum((1.0 - occupancy_at(grid, world)) ** 2))


def test_the_recorded_scan_fits_the_map_at_the_truth(
    plateau: tuple[list[LogOddsGrid], np.ndarray, np.ndarray, np.ndarray],
) -> None:
    levels, points, start, truth = plateau
    assert math.dist(start[:2], truth) < 0.015  # the prediction was good
    at_truth = np.array([truth[0], truth[1], start[2]])
    for grid in levels:
        assert _cost(grid, points, at_truth) < 0.02 * points.shape[0]


def test_no_step_is_taken_off_a_saturated_plateau(
    plateau: tuple[list[LogOddsGrid], np.ndarray, np.ndarray, np.ndarray],
) -> None:
    levels, points, start, truth = plateau
    coarse = levels[-1]
    result = match_level(coarse, points, start, iterations=P.iterations_coarse, **GN)
    # undamped, the second step went 0.37 m along the ill-conditioned direction
    assert math.dist(result.pose[:2], truth) < coarse.resolution_m
    assert _cost(coarse, points, result.pose) <= _cost(coarse, points, start) + 1e-6


def test_matching_coarse_to_fine_from_a_good_prediction_stays_at_the_truth(
    plateau: tuple[list[LogOddsGrid], np.ndarray, np.ndarray, np.ndarray],
) -> None:
    levels, points, start, truth = plateau
    result = match_scan(
        levels,
        [points] * len(levels),
        start,
        iterations_fine=P.iterations_fine,
        iterations_coarse=P.iterations_coarse,
        **GN,
    )
    # the SLAM took this match 14 cm off and wrote a second wall into the map with it
    assert math.dist(result.pose[:2], truth) < 0.01


@pytest.mark.parametrize("level", [0, 1, 2])
def test_no_level_ends_at_a_higher_cost_than_it_started(
    plateau: tuple[list[LogOddsGrid], np.ndarray, np.ndarray, np.ndarray], level: int
) -> None:
    levels, points, start, _ = plateau
    rng = np.random.default_rng(level)
    grid = levels[level]
    for _ in range(40):
        s = start + np.array([*rng.normal(0.0, 0.03, 2), rng.normal(0.0, 0.01)])
        result = match_level(grid, points, s, iterations=5, **GN)
        assert _cost(grid, points, result.pose) <= _cost(grid, points, s) * (1 + 1e-3) + 1e-3


def _corridor(noise: float) -> LogOddsGrid:
    """A 10 m x 10 m level of 0.05 m cells: walls along x through y = -0.975 and 1.025 m (cell
    centres), free between them, plus uniform log-odds noise of +-``noise`` on every cell."""
    res, n = 0.05, 200
    log_odds = np.zeros((n, n))
    log_odds[81:120, :] = -2.0
    log_odds[[80, 120], :] = 3.0
    log_odds += np.random.default_rng(7).uniform(-noise, noise, log_odds.shape)
    return _grid(log_odds, -5.0, -5.0, res)


@pytest.mark.parametrize("noise", [0.0, 1e-3])
def test_a_corridor_is_matched_across_it_and_left_alone_along_it(noise: float) -> None:
    # the laser at (0, 0.025) heading +x sees both walls 1 m away over 3 m of their length
    along = np.linspace(-1.5, 1.5, 121)
    points = np.concatenate([np.column_stack((along, np.full_like(along, s))) for s in (1.0, -1.0)])
    start = np.array([0.04, 0.045, 0.0])  # 4 cm along the corridor, 2 cm across it
    result = match_level(_corridor(noise), points, start, iterations=5, **GN)
    # across: back to the centre line; along: the map says nothing, the start is kept
    assert result.pose[1] == pytest.approx(0.025, abs=5e-3)  # a tenth of a cell
    assert result.pose[0] == pytest.approx(start[0], abs=1e-3)
    assert result.pose[2] == pytest.approx(0.0, abs=2e-3)
