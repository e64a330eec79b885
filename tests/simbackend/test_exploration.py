"""Exploration in the simulation: the coverage figures, and a whole exploring mission."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from onboard.datatypes import CELL_FREE, CELL_OCCUPIED, CELL_UNKNOWN, OccupancyView
from simbackend.exploration import ExplorationTruth, coverage_and_accuracy
from simbackend.groundtruth import occupancy_view
from simbackend.mission import MissionOptions, run_mission
from simbackend.scenes import load_scene

SCENES = Path(__file__).with_name("scenes")


def test_the_true_map_covers_everything_and_an_unknown_one_nothing() -> None:
    scene = load_scene(SCENES / "explore_corner.toml")
    truth = ExplorationTruth.of(scene, clearance_m=0.2)
    assert 10.0 < truth.reachable_m2 < 6.0 * 3.6
    assert truth.walls.sum() > 0
    grid = occupancy_view(scene, 0.05)
    assert coverage_and_accuracy(grid, truth) == (1.0, 1.0)
    blank = OccupancyView(np.full_like(grid.cells, CELL_UNKNOWN), 0.05, -0.1, -0.1)
    assert coverage_and_accuracy(blank, truth) == (0.0, 0.0)
    assert coverage_and_accuracy(None, truth) == (0.0, 0.0)


def test_coverage_counts_the_known_share_and_accuracy_allows_a_cell() -> None:
    scene = load_scene(SCENES / "explore_corner.toml")
    truth = ExplorationTruth.of(scene, clearance_m=0.2)
    grid = occupancy_view(scene, 0.05)
    west = grid.cells.copy()
    cols = west.shape[1]
    west[:, cols // 2 :] = CELL_UNKNOWN  # the east half never seen
    cov, acc = coverage_and_accuracy(
        OccupancyView(west, 0.05, grid.origin_x_m, grid.origin_y_m), truth
    )
    assert 0.3 < cov < 0.7 and 0.3 < acc < 0.7
    # a map one cell off still maps every wall within a cell; a free cell is a free cell
    shifted = np.roll(grid.cells, 1, axis=1)
    off = OccupancyView(shifted, 0.05, grid.origin_x_m, grid.origin_y_m)
    cov, acc = coverage_and_accuracy(off, truth)
    assert acc == 1.0 and cov > 0.97
    # a map of another resolution is looked up where each true cell lies
    coarse = occupancy_view(scene, 0.1)
    cov, acc = coverage_and_accuracy(coarse, truth)
    assert cov > 0.97 and acc > 0.97
    assert CELL_FREE != CELL_OCCUPIED


def test_the_robot_explores_the_hidden_corner_and_comes_home() -> None:
    scene = load_scene(SCENES / "explore_corner.toml")
    result = run_mission(scene, MissionOptions(seed=1))
    rep = result.report
    ex = rep["exploration"]
    assert rep["success"], rep["reason"]
    assert rep["collisions"] == 0
    assert ex["coverage"] >= 0.95 and ex["map_accuracy"] >= 0.95
    assert ex["came_home"] and ex["home_distance_m"] <= 0.3
    assert ex["frontiers_chosen"] >= 1 and "no frontier left" in ex["done_reason"]
    assert ex["time_to_90_s"] is not None and ex["time_to_90_s"] <= ex["time_s"]
    times = [t for t, _, _ in ex["coverage_over_time"]]
    assert times == sorted(times) and len(times) >= 5
    assert rep["slam_ate_m"]["rmse"] < 0.03
