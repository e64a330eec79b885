"""The sweep file, and the runs it stands for.

A sweep file (TOML; format in ``docs/sweeps.md``) names scenes (shipped names, paths relative
to the file, globs), generated random scenes by seed, the mission seeds, and parameter values
over configuration keys (``gait.amplitude_deg``) and scene keys (``arena.friction``): a
``[grid]`` of every combination, or a list of ``[[points]]``. :func:`load_sweep` validates it
all before anything runs: every parameter key must name a field of the scene or of the onboard
configuration, and every scene under every combination must load and every configuration must
validate, so a sweep never fails at its 400th run on a typo. Errors are :class:`SweepError`,
one line each, naming the file and the key.

:func:`expand` turns a sweep into :class:`RunSpec` values. A run carries its whole scene (the
table after the overrides) so that a worker on another machine needs no scene file, and its id
is a hash of what it runs (the scene's values that differ from the defaults, seed,
configuration overrides, time limit): a run whose inputs changed since the last sweep into the
same directory is a new run, never a stale result, while a field added to the scene format with
a default leaves the ids of finished runs alone.
"""

from __future__ import annotations

import glob
import hashlib
import itertools
import json
import math
import tomllib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator

from onboard.config import OnboardConfig, config_from_mapping
from onboard.errors import ConfigError
from simbackend.randomscenes import generate
from simbackend.scenes import Scene, SceneError, load_scene, parse_scene

__all__ = ["RunSpec", "Sweep", "SweepError", "expand", "load_sweep", "parse_sweep"]

MAX_SWEEP_BYTES = 1 << 20
MAX_RUNS = 100_000
Scalar = bool | int | float | str


class SweepError(ValueError):
    """A sweep file is missing, is not TOML, or fails validation; the message says where."""


class RandomScenes(BaseModel):
    """Generated scenes: ``count`` of each seed (``simbackend.randomscenes``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    seeds: list[int] = Field(min_length=1)
    count: int = Field(default=6, ge=1, le=1000)


class SweepFile(BaseModel):
    """The file's tables as read; :class:`Sweep` is what they resolve to."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    name: str | None = Field(default=None, min_length=1, max_length=100)
    scenes: list[str] = Field(default_factory=list)
    random: RandomScenes | None = None
    seeds: list[int] = Field(default_factory=lambda: [1], min_length=1)
    time_limit_s: float | None = Field(default=None, gt=0.0, le=1e6)
    grid: dict[str, list[Scalar]] = Field(default_factory=dict)
    points: list[dict[str, Scalar]] = Field(default_factory=list)

    @field_validator("grid")
    @classmethod
    def _grid_values(cls, grid: dict[str, list[Scalar]]) -> dict[str, list[Scalar]]:
        for key, values in grid.items():
            if not values:
                raise ValueError(f"{key}: needs at least one value")
        return grid

    @field_validator("time_limit_s")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("must be finite")
        return v


@dataclass(frozen=True, slots=True)
class RunSpec:
    """One mission of a sweep: everything a worker needs, and nothing it must look up."""

    run_id: str
    scene: str  # the scene's name
    scene_table: dict[str, Any]  # the scene after the overrides (Scene.model_dump)
    seed: int
    params: tuple[tuple[str, Scalar], ...]  # the swept values, in the file's key order
    config_overrides: tuple[tuple[str, Scalar], ...]
    time_limit_s: float | None

    def label(self) -> str:
        values = " ".join(f"{k}={v}" for k, v in self.params)
        return f"{self.scene} seed {self.seed}" + (f" {values}" if values else "")

    def to_json(self) -> dict[str, Any]:
        return {
            "run_id": self.run_id,
            "scene": self.scene,
            "scene_table": self.scene_table,
            "seed": self.seed,
            "params": [list(p) for p in self.params],
            "config_overrides": [list(p) for p in self.config_overrides],
            "time_limit_s": self.time_limit_s,
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> RunSpec:
        return cls(
            run_id=data["run_id"],
            scene=data["scene"],
            scene_table=data["scene_table"],
            seed=data["seed"],
            params=tuple((k, v) for k, v in data["params"]),
            config_overrides=tuple((k, v) for k, v in data["config_overrides"]),
            time_limit_s=data["time_limit_s"],
        )


@dataclass(frozen=True, slots=True)
class Sweep:
    """A validated sweep: its scenes (parsed), seeds and parameter combinations."""

    name: str
    source: str
    scenes: tuple[Scene, ...]
    seeds: tuple[int, ...]
    keys: tuple[str, ...]  # the swept keys, in the file's order
    combinations: tuple[tuple[Scalar, ...], ...]  # one value per key; () when nothing is swept
    time_limit_s: float | None
    generated: tuple[str, ...] = ()  # names of the scenes drawn by seed ([random])

    @property
    def run_count(self) -> int:
        return len(self.scenes) * len(self.seeds) * max(1, len(self.combinations))


def _scene_fields() -> set[str]:
    return set(Scene.model_fields)


def _config_sections() -> set[str]:
    return set(OnboardConfig.model_fields)


def key_target(key: str) -> tuple[str, str]:
    """Where a parameter key points: ``("scene", path)`` or ``("config", path)``. A key may
    say so itself (``scene.arena.friction``, ``config.gait.amplitude_deg``); otherwise its
    first part decides (a scene field or a configuration section)."""
    parts = key.split(".")
    if any(not p for p in parts):
        raise SweepError(f"{key}: not a dotted key")
    if parts[0] in ("scene", "config") and len(parts) > 1:
        return parts[0], ".".join(parts[1:])
    in_scene = parts[0] in _scene_fields()
    in_config = parts[0] in _config_sections()
    if in_scene and in_config:
        raise SweepError(
            f"{key}: both a scene and a configuration key; write scene.{key} or config.{key}"
        )
    if in_scene:
        return "scene", key
    if in_config:
        return "config", key
    raise SweepError(
        f"{key}: neither a scene key ({', '.join(sorted(_scene_fields()))}) nor a configuration "
        f"section ({', '.join(sorted(_config_sections()))})"
    )


def _set_path(table: dict[str, Any], path: str, value: Scalar) -> None:
    node: Any = table
    parts = path.split(".")
    for part in parts[:-1]:
        if isinstance(node, list):
            node = node[_index(node, part, path)]
        elif isinstance(node, dict):
            if part not in node or node[part] is None:
                node[part] = {}
            node = node[part]
        else:
            raise SweepError(f"{path}: {part} is not a table")
    last = parts[-1]
    if isinstance(node, list):
        node[_index(node, last, path)] = value
    elif isinstance(node, dict):
        node[last] = value
    else:
        raise SweepError(f"{path}: {last} is not a table")


def _index(items: list[Any], part: str, path: str) -> int:
    if not part.isdigit() or int(part) >= len(items):
        raise SweepError(f"{path}: {part} is not an index of a list of {len(items)}")
    return int(part)


def _nested(overrides: Sequence[tuple[str, Scalar]]) -> dict[str, Any]:
    data: dict[str, Any] = {}
    for path, value in overrides:
        _set_path(data, path, value)
    return data


def apply_scene(scene: Scene, overrides: Sequence[tuple[str, Scalar]]) -> Scene:
    """The scene with ``overrides`` (path, value) applied, validated again."""
    if not overrides:
        return scene
    table = scene.model_dump(mode="json")
    for path, value in overrides:
        _set_path(table, path, value)
    return parse_scene(table, source=scene.name)


def _run_id(
    table: dict[str, Any], seed: int, config: Sequence[tuple[str, Scalar]], limit: float | None
) -> str:
    blob = json.dumps([table, seed, list(config), limit], sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def load_sweep(path: str | Path) -> Sweep:
    """Read and validate a sweep file; raise :class:`SweepError` (one line a problem)."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except OSError as exc:
        raise SweepError(f"{p}: cannot read: {exc.strerror or exc}") from None
    if len(raw) > MAX_SWEEP_BYTES:
        raise SweepError(f"{p}: {len(raw)} bytes; a sweep file is at most {MAX_SWEEP_BYTES}")
    try:
        data = tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise SweepError(f"{p}: not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{p}: not valid TOML: {exc}") from None
    except RecursionError:
        raise SweepError(f"{p}: nested too deeply") from None
    return parse_sweep(data, source=str(p), base_dir=p.parent)


def _format(source: str, exc: ValidationError) -> str:
    lines = []
    for err in exc.errors():
        loc = ".".join(str(x) for x in err.get("loc", ()))
        lines.append(
            f"{source}: {loc}: {err.get('msg', 'invalid')}"
            if loc
            else f"{source}: {err.get('msg')}"
        )
    return "\n".join(lines)


def _resolve_scenes(names: Sequence[str], source: str, base_dir: Path) -> list[Scene]:
    scenes: list[Scene] = []
    for i, ref in enumerate(names):
        where = f"{source}: scenes[{i}]"
        if any(ch in ref for ch in "*?["):
            pattern = ref if Path(ref).is_absolute() else str(base_dir / ref)
            matches = sorted(glob.glob(pattern))
            if not matches:
                raise SweepError(f"{where}: {ref!r} matches no file")
            refs = matches
        elif ref.endswith(".toml") or "/" in ref:
            refs = [ref if Path(ref).is_absolute() else str(base_dir / ref)]
        else:
            refs = [ref]
        for r in refs:
            try:
                scenes.append(load_scene(r))
            except SceneError as exc:
                raise SweepError(f"{where}: {exc}") from None
    return scenes


def parse_sweep(data: dict[str, Any], *, source: str = "<sweep>", base_dir: Path = Path()) -> Sweep:
    """Validate a parsed sweep table (see :func:`load_sweep`)."""
    try:
        spec = SweepFile.model_validate(data)
    except ValidationError as exc:
        raise SweepError(_format(source, exc)) from None
    if spec.grid and spec.points:
        raise SweepError(f"{source}: give a [grid] or [[points]], not both")
    scenes = _resolve_scenes(spec.scenes, source, base_dir)
    generated: list[str] = []
    if spec.random is not None:
        for seed in spec.random.seeds:
            drawn = [scene for _, scene in generate(seed, spec.random.count)]
            scenes.extend(drawn)
            generated.extend(scene.name for scene in drawn)
    if not scenes:
        raise SweepError(f"{source}: scenes: name at least one scene (or a [random] table)")
    names = [s.name for s in scenes]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise SweepError(f"{source}: scenes: {', '.join(dupes)} named twice")
    if spec.points:
        keys = tuple(dict.fromkeys(k for point in spec.points for k in point))
        for i, point in enumerate(spec.points):
            missing = [k for k in keys if k not in point]
            if missing:
                raise SweepError(f"{source}: points[{i}]: missing {', '.join(missing)}")
        combos = tuple(tuple(point[k] for k in keys) for point in spec.points)
    else:
        keys = tuple(spec.grid)
        combos = tuple(itertools.product(*(spec.grid[k] for k in keys))) if keys else ()
    for key in keys:
        try:
            key_target(key)
        except SweepError as exc:
            raise SweepError(f"{source}: {exc}") from None
    sweep = Sweep(
        name=spec.name or Path(source).stem,
        source=source,
        scenes=tuple(scenes),
        seeds=tuple(dict.fromkeys(spec.seeds)),
        keys=keys,
        combinations=combos,
        time_limit_s=spec.time_limit_s,
        generated=tuple(generated),
    )
    if sweep.run_count > MAX_RUNS:
        raise SweepError(f"{source}: {sweep.run_count} runs; a sweep holds at most {MAX_RUNS}")
    expand(sweep)  # every scene and configuration under every combination must validate
    return sweep


def _split(
    keys: Sequence[str], values: Sequence[Scalar]
) -> tuple[list[tuple[str, Scalar]], list[tuple[str, Scalar]]]:
    scene_o: list[tuple[str, Scalar]] = []
    config_o: list[tuple[str, Scalar]] = []
    for key, value in zip(keys, values, strict=True):
        where, path = key_target(key)
        (scene_o if where == "scene" else config_o).append((path, value))
    return scene_o, config_o


def expand(sweep: Sweep) -> list[RunSpec]:
    """Every run of the sweep: scenes × combinations × seeds, in that order."""
    combos = sweep.combinations or ((),)
    runs: list[RunSpec] = []
    checked: set[tuple[tuple[str, Scalar], ...]] = set()
    for combo in combos:
        scene_o, config_o = _split(sweep.keys, combo)
        where = ", ".join(f"{k} = {v!r}" for k, v in zip(sweep.keys, combo, strict=True))
        if tuple(config_o) not in checked:
            try:
                config_from_mapping(_nested(config_o), source=f"{sweep.source} ({where})", env={})
            except ConfigError as exc:
                raise SweepError(str(exc).splitlines()[0]) from None
            except SweepError as exc:
                raise SweepError(f"{sweep.source} ({where}): {exc}") from None
            checked.add(tuple(config_o))
        for base in sweep.scenes:
            try:
                scene = apply_scene(base, scene_o)
            except (SceneError, SweepError) as exc:
                first = str(exc).splitlines()[0]
                raise SweepError(f"{sweep.source} ({where}): {first}") from None
            table = scene.model_dump(mode="json")
            # what the user set, not the model's defaults: a new scene field with a default
            # leaves every finished run's id as it was
            given = scene.model_dump(mode="json", exclude_defaults=True)
            for seed in sweep.seeds:
                runs.append(
                    RunSpec(
                        run_id=_run_id(given, seed, config_o, sweep.time_limit_s),
                        scene=scene.name,
                        scene_table=table,
                        seed=seed,
                        params=tuple(zip(sweep.keys, combo, strict=True)),
                        config_overrides=tuple(config_o),
                        time_limit_s=sweep.time_limit_s,
                    )
                )
    return runs
