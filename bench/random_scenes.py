"""Random scenes for hunting failures on layouts nobody tuned the stack for.

Writes ``--count`` scene files to ``--out``: a walled arena of random size and floor friction,
random boxes (any yaw) and cylinders, a start of random heading and one or two goals. A layout
is kept only when the scene loads (the start leaves room for the body, no goal in an obstacle)
and a disc of 0.55 m radius can move from the start to every goal on the true map (a 1.1 m
passage, as ``tests/simbackend/test_scenes.py`` asks of the shipped scenes); otherwise it is
drawn again. The same ``--seed`` writes the same files. Run them with::

    .venv/bin/python -m bench.random_scenes --count 8 --seed 1 --out /tmp/rand
    .venv/bin/snake-sim suite --jobs 2 /tmp/rand/*.toml

Not part of the test command: a mission takes minutes.
"""

from __future__ import annotations

import argparse
import itertools
import math
import tomllib
from pathlib import Path
from typing import Any

import numpy as np
from scipy import ndimage

from simbackend.groundtruth import occupancy_view
from simbackend.scenes import Scene, SceneError, parse_scene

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


def _toml(table: dict[str, Any]) -> str:
    def value(v: Any) -> str:
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, str):
            return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
        if isinstance(v, list):
            return "[" + ", ".join(value(x) for x in v) + "]"
        return repr(float(v)) if isinstance(v, float) else str(v)

    out = [f"{k} = {value(v)}" for k, v in table.items() if not isinstance(v, dict | list)]
    for key in ("arena", "start"):
        out += ["", f"[{key}]", *(f"{k} = {value(v)}" for k, v in table[key].items())]
    for key in ("goals", "obstacles"):
        for item in table[key]:
            out += ["", f"[[{key}]]", *(f"{k} = {value(v)}" for k, v in item.items())]
    return "\n".join(out) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--count", type=int, default=8)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(args.seed)
    for i in range(args.count):
        name = f"random-{args.seed}-{i}"
        table, _ = draw(rng, name)
        text = _toml(table)
        assert parse_scene(tomllib.loads(text), name) is not None  # the file says what we drew
        path = args.out / f"{name}.toml"
        path.write_text(text)
        print(path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
