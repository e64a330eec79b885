"""Random walled scenes, for hunting failures on layouts nobody tuned the stack for.

A walled arena of random size and floor friction, random boxes (any yaw) and cylinders, a start
of random heading and one or two goals. A layout is kept only when the scene loads (the start
leaves room for the body, no goal in an obstacle) and a disc of 0.55 m radius can move from the
start to every goal on the true map (a 1.1 m passage, as ``tests/simbackend/test_scenes.py`` asks
of the shipped scenes); otherwise it is drawn again. The same seed gives the same scenes, named
``random-SEED-INDEX``. ``python -m bench.random_scenes`` writes them as files; ``snake-sim sweep``
runs them by seed.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np
import tomli_w
from scipy import ndimage

from simbackend.groundtruth import occupancy_view
from simbackend.scenes import Scene, SceneError, parse_scene

__all__ = ["draw", "generate", "to_toml"]

PASSAGE_CLEARANCE_M = 0.55  # a disc this wide must reach every goal (a 1.1 m passage)
MAX_DRAWS = 400


def _reachable(scene: Scene, goals: list[tuple[float, float]]) -> bool:
    view = occupancy_view(scene, 0.05)
    free = ndimage.distance_transform_edt(~view.occupied()) * view.resolution_m
    labels, _ = ndimage.label(free > PASSAGE_CLEARANCE_M)
    sx, sy = view.world_to_cell(scene.start.x, scene.start.y)
    if labels[sy, sx] == 0:
        return False
    for gx_m, gy_m in goals:
        gx, gy = view.world_to_cell(gx_m, gy_m)
        if labels[gy, gx] != labels[sy, sx]:
            return False
    return True


def _obstacle(rng: np.random.Generator, size: tuple[float, float]) -> dict[str, Any]:
    cx, cy = (float(rng.uniform(0.3, s - 0.3)) for s in size)
    if rng.random() < 0.6:
        long, short = float(rng.uniform(0.3, 2.0)), float(rng.uniform(0.1, 0.5))
        return {
            "shape": "box",
            "center": [round(cx, 2), round(cy, 2)],
            "size": [round(long, 2), round(short, 2), 0.5],
            "yaw_deg": round(float(rng.choice([0.0, 90.0, rng.uniform(-90.0, 90.0)])), 1),
        }
    return {
        "shape": "cylinder",
        "center": [round(cx, 2), round(cy, 2)],
        "radius": round(float(rng.uniform(0.08, 0.35)), 2),
        "height": 0.5,
    }


def draw(rng: np.random.Generator, name: str) -> tuple[dict[str, Any], Scene]:
    """One scene table and its parsed scene, redrawn until it loads and is passable."""
    for _ in range(MAX_DRAWS):
        size = (float(rng.uniform(6.0, 9.0)), float(rng.uniform(5.0, 8.0)))
        start = [float(rng.uniform(0.8, size[0] - 0.8)), float(rng.uniform(0.8, size[1] - 0.8))]
        goals = []
        for _ in range(int(rng.integers(1, 3))):
            goals.append(
                [float(rng.uniform(0.6, size[0] - 0.6)), float(rng.uniform(0.6, size[1] - 0.6))]
            )
        legs = [math.dist(start, goals[0])] + [
            math.dist(a, b) for a, b in itertools.pairwise(goals)
        ]
        if min(legs) < 1.5 or sum(legs) > 9.0:
            continue
        table: dict[str, Any] = {
            "name": name,
            "description": "random scene (bench/random_scenes.py)",
            "time_limit_s": 900.0,
            "arena": {
                "size_m": [round(size[0], 2), round(size[1], 2)],
                "friction": round(float(rng.uniform(0.7, 1.3)), 2),
                "walls": True,
            },
            "start": {
                "x": round(start[0], 2),
                "y": round(start[1], 2),
                "yaw_deg": round(float(rng.uniform(-180.0, 180.0)), 1),
            },
            "goals": [{"x": round(x, 2), "y": round(y, 2)} for x, y in goals],
            "obstacles": [_obstacle(rng, size) for _ in range(int(rng.integers(3, 10)))],
        }
        try:
            scene = parse_scene(table, name)
        except SceneError:
            continue
        if _reachable(scene, [(g.x, g.y) for g in scene.goals]):
            return table, scene
    raise RuntimeError(f"no passable layout in {MAX_DRAWS} draws")


def generate(seed: int, count: int) -> list[tuple[dict[str, Any], Scene]]:
    """The first ``count`` scenes of ``seed`` (``random-SEED-0`` ...), tables and parsed."""
    rng = np.random.default_rng(seed)
    return [draw(rng, f"random-{seed}-{i}") for i in range(count)]


def to_toml(table: dict[str, Any]) -> str:
    """A scene table as a TOML file's text (tomli-w; ``load_scene`` reads it back)."""
    return tomli_w.dumps(table)
