"""Scenes: the arena, the snake's start, goals, obstacles and an optional moving target.

A scene is a TOML file (format in ``docs/scenes.md``) parsed with ``tomllib`` and validated by
the frozen pydantic model :class:`Scene`. Shipped scenes live in ``simbackend/scenes/*.toml``
and are loaded by name (``load_scene("corridor")``); any other file by its path. A bad file
raises :class:`SceneError` naming the file, the key and the problem, e.g.
``scenes/x.toml: obstacles[2].radius: Input should be greater than 0``. The file is read within
the limits of :mod:`protocol.userfiles` (:data:`MAX_SCENE_BYTES`, nesting, value count); every
number must be finite, lengths and coordinates within :data:`MAX_ARENA_M`, the time limit within
:data:`MAX_TIME_LIMIT_S`.

Frames and units: world frame, x/y in metres with the arena spanning (0, 0) to ``size_m``,
z up; angles in degrees in the file (``yaw_deg``, counter-clockwise from world x).
The start pose is the pose of the snake's head centre; the body lies straight behind it.
"""

from __future__ import annotations

import itertools
import math
import os
import stat
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from protocol.userfiles import InputFileError, load_toml, printable
from simbackend.body import BodyParams

SCENE_DIR = Path(__file__).with_name("scenes")
#: The largest scene file read.
MAX_SCENE_BYTES = 1024 * 1024
#: The longest arena side, obstacle size and farthest coordinate, m (the LiDAR sees 25 m; the
#: simulated walls and the SLAM's map must stay of a size the machine can hold).
MAX_ARENA_M = 100.0
#: The longest time limit, simulated seconds (one day).
MAX_TIME_LIMIT_S = 86_400.0

PositiveFloat = Annotated[float, Field(gt=0.0, le=MAX_ARENA_M)]
Coordinate = Annotated[float, Field(ge=-MAX_ARENA_M, le=2.0 * MAX_ARENA_M)]
Point2 = tuple[Coordinate, Coordinate]


class SceneError(ValueError):
    """A scene file is missing, is not TOML, or fails validation; the message says where."""


class _Frozen(BaseModel):
    # allow_inf_nan: a NaN centre or an infinite arena is an error, not a scene
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False)


class Arena(_Frozen):
    """The rectangular arena from (0, 0) to ``size_m`` (metres).

    ``friction`` is the floor's lateral friction coefficient (pybullet multiplies it with the
    body's, ``BodyParams.friction``); ``walls`` puts walls of ``wall_height_m`` and
    ``wall_thickness_m`` just outside the rectangle, so the free interior is exactly the arena.
    ``obstacle_friction`` applies to walls and obstacles.
    """

    size_m: tuple[PositiveFloat, PositiveFloat]
    friction: float = Field(default=1.0, ge=0.0, le=5.0)
    walls: bool = True
    wall_height_m: float = Field(default=0.5, gt=0.0, le=5.0)
    wall_thickness_m: float = Field(default=0.1, gt=0.0, le=2.0)
    obstacle_friction: float = Field(default=0.5, ge=0.0, le=5.0)

    def wall_boxes(self) -> list[tuple[float, float, float, float, float]]:
        """The walls as boxes standing on the floor, (centre x, centre y, half size x, half
        size y, height) m, axis-aligned: west, east, south, north; none if ``walls`` is off.
        The west and east walls run past the corners so the four close the rectangle."""
        if not self.walls:
            return []
        sx, sy = self.size_m
        t, h = self.wall_thickness_m, self.wall_height_m
        return [
            (-t / 2.0, sy / 2.0, t / 2.0, sy / 2.0 + t, h),
            (sx + t / 2.0, sy / 2.0, t / 2.0, sy / 2.0 + t, h),
            (sx / 2.0, -t / 2.0, sx / 2.0, t / 2.0, h),
            (sx / 2.0, sy + t / 2.0, sx / 2.0, t / 2.0, h),
        ]

    def contains(self, x_m: float, y_m: float, margin_m: float = 0.0) -> bool:
        """Whether (x, y) lies inside the arena at least ``margin_m`` from its edges."""
        sx, sy = self.size_m
        return margin_m <= x_m <= sx - margin_m and margin_m <= y_m <= sy - margin_m


class StartPose(_Frozen):
    """The head centre's start position (m, world) and heading (degrees, CCW from x)."""

    x: Coordinate
    y: Coordinate
    yaw_deg: float = 0.0

    @property
    def yaw_rad(self) -> float:
        return math.radians(self.yaw_deg)


class Goal(_Frozen):
    """A goal for the head: position (m, world), optional heading (deg), arrival radius (m)."""

    x: Coordinate
    y: Coordinate
    yaw_deg: float | None = None
    tolerance_m: float = Field(default=0.3, gt=0.0, le=MAX_ARENA_M)


class BoxObstacle(_Frozen):
    """A box standing on the floor: ``center`` (x, y) m, ``size`` (sx, sy, sz) m before the
    rotation by ``yaw_deg`` (CCW) about its vertical axis; sz is its height."""

    shape: Literal["box"]
    center: Point2
    size: tuple[PositiveFloat, PositiveFloat, PositiveFloat]
    yaw_deg: float = 0.0

    @property
    def height_m(self) -> float:
        return self.size[2]

    def distance_m(self, x_m: float, y_m: float) -> float:
        """Distance (m) from a floor point to the box's footprint, 0 inside."""
        c, s = math.cos(math.radians(self.yaw_deg)), math.sin(math.radians(self.yaw_deg))
        dx, dy = x_m - self.center[0], y_m - self.center[1]
        lx, ly = c * dx + s * dy, -s * dx + c * dy
        ex = max(abs(lx) - self.size[0] / 2.0, 0.0)
        ey = max(abs(ly) - self.size[1] / 2.0, 0.0)
        return math.hypot(ex, ey)


class CylinderObstacle(_Frozen):
    """An upright cylinder: ``center`` (x, y) m, ``radius`` m, ``height`` m."""

    shape: Literal["cylinder"]
    center: Point2
    radius: PositiveFloat
    height: PositiveFloat = 0.5

    @property
    def height_m(self) -> float:
        return self.height

    def distance_m(self, x_m: float, y_m: float) -> float:
        """Distance (m) from a floor point to the cylinder's footprint, 0 inside."""
        d = math.hypot(x_m - self.center[0], y_m - self.center[1])
        return max(d - self.radius, 0.0)


Obstacle = Annotated[BoxObstacle | CylinderObstacle, Field(discriminator="shape")]


class ExploreSpec(_Frozen):
    """``[explore]``: the robot explores on its own instead of visiting goals.

    ``return_home`` asks it back to its start when done; ``max_duration_s`` (0: none) is the
    explorer's own time limit. The run succeeds when the exploration ends by itself (or at its
    limit), with no collision, back within ``home_tolerance_m`` of the start when asked, with
    at least ``min_coverage`` of the reachable area known free and ``min_accuracy`` of the walls
    within reach mapped (``simbackend.exploration``).
    """

    return_home: bool = True
    max_duration_s: float = Field(default=0.0, ge=0.0, le=1e6)
    home_tolerance_m: float = Field(default=0.3, gt=0.0, le=10.0)
    min_coverage: float = Field(default=0.95, ge=0.0, le=1.0)
    min_accuracy: float = Field(default=0.95, ge=0.0, le=1.0)


class TargetSpec(_Frozen):
    """A round target (upright cylinder) moving along ``waypoints`` (m, world) at ``speed_mps``.

    It starts at the first waypoint and waits ``start_delay_s``; ``mode`` says what happens at
    the last waypoint: ``stop`` there, ``loop`` back to the first, or ``pingpong`` back along
    the waypoints.
    """

    radius: PositiveFloat = 0.12
    height: PositiveFloat = 0.5
    speed_mps: float = Field(default=0.02, ge=0.0, le=2.0)
    waypoints: list[Point2] = Field(min_length=1)
    mode: Literal["stop", "loop", "pingpong"] = "stop"
    start_delay_s: float = Field(default=0.0, ge=0.0, le=MAX_TIME_LIMIT_S)

    def route(self) -> TargetRoute:
        """The route worked out (legs and their lengths), for many :meth:`position_at` calls."""
        pts = list(self.waypoints)
        if self.mode == "loop" and len(pts) > 1:
            pts.append(pts[0])
        elif self.mode == "pingpong" and len(pts) > 1:
            pts = pts + pts[-2::-1]
        seg = [math.dist(a, b) for a, b in itertools.pairwise(pts)]
        return TargetRoute(tuple(pts), tuple(seg), sum(seg), self)

    def position_at(self, t_s: float) -> Point2:
        """The target centre (m, world) at simulated time ``t_s`` (s since the start)."""
        return self.route().position_at(t_s)


@dataclass(frozen=True, slots=True)
class TargetRoute:
    """A target's route, from :meth:`TargetSpec.route`: the points in the order it passes
    them (the first again for a loop, the way back for a ping-pong), each leg's length and
    the total, m. The world asks for the target's position every physics step."""

    points: tuple[Point2, ...]
    legs_m: tuple[float, ...]
    total_m: float
    spec: TargetSpec

    def position_at(self, t_s: float) -> Point2:
        """The target centre (m, world) at simulated time ``t_s`` (s since the start)."""
        pts, spec, total = self.points, self.spec, self.total_m
        s = max(t_s - spec.start_delay_s, 0.0) * spec.speed_mps
        if total <= 0.0 or not math.isfinite(s):
            return pts[0]
        s = min(s, total) if spec.mode == "stop" else math.fmod(s, total)
        for (a, b), length in zip(itertools.pairwise(pts), self.legs_m, strict=True):
            if s <= length and length > 0.0:
                f = s / length
                return (a[0] + f * (b[0] - a[0]), a[1] + f * (b[1] - a[1]))
            s -= length
        return pts[-1]


# ---------------------------------------------------------------------------- faults
# A scene may script device faults, as the rig's fault injection offers them
# (simbackend/devices/faults.py), plus a blind LiDAR; docs/scenes.md, "Faults".

FaultDevice = Literal["lidar", "imu", "fpga"]
FaultKind = Literal["drop", "corrupt", "delay", "stall", "unplug", "blind"]


class FaultSpec(_Frozen):
    """One scripted fault: ``device`` suffers ``kind`` from ``start_s`` (simulated seconds
    after the service starts) for ``duration_s``. ``probability`` is the share of outgoing
    bytes hit (drop, corrupt); ``delay_s`` how long bytes are held back (delay); ``blind``
    (LiDAR only) leaves ``range_m`` of range, so the scans hold almost no returns."""

    device: FaultDevice
    kind: FaultKind
    start_s: float = Field(ge=0.0, allow_inf_nan=False)
    duration_s: float = Field(gt=0.0, le=3600.0, allow_inf_nan=False)
    probability: float = Field(default=1.0, gt=0.0, le=1.0)
    delay_s: float = Field(default=0.2, gt=0.0, le=60.0, allow_inf_nan=False)
    range_m: float = Field(default=0.3, gt=0.0, le=100.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _blind_is_the_lidars(self) -> FaultSpec:
        if self.kind == "blind" and self.device != "lidar":
            raise ValueError("only the lidar can be blind")
        return self

    @property
    def end_s(self) -> float:
        return self.start_s + self.duration_s


class Scene(_Frozen):
    """A whole scene; see ``docs/scenes.md``. ``body`` overrides :class:`BodyParams` fields."""

    # The name makes the suite's file names (NAME.json, NAME_map.png): no path in it.
    name: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    description: str = Field(default="", max_length=4096)
    arena: Arena
    start: StartPose
    goals: list[Goal] = Field(default_factory=list)
    obstacles: list[Obstacle] = Field(default_factory=list)
    target: TargetSpec | None = None
    explore: ExploreSpec | None = None
    time_limit_s: float | None = Field(default=None, gt=0.0, le=MAX_TIME_LIMIT_S)
    body: BodyParams = Field(default_factory=BodyParams)
    #: The emulated LiDAR unit (simbackend.devices.lidar.PROFILES): "A3" or the older "A1".
    lidar_profile: Literal["A3", "A1"] = "A3"
    faults: list[FaultSpec] = Field(default_factory=list, max_length=100)

    @model_validator(mode="after")
    def _check_layout(self) -> Scene:
        problems = [
            f"body.{name}: must be a finite number, not {value}"
            for name, value in self.body.model_dump().items()
            if isinstance(value, float) and not math.isfinite(value)
        ]
        if problems:  # the layout is computed from the body: no sense checking it
            raise ValueError("\n".join(problems))
        problems = layout_problems(self)
        if problems:
            raise ValueError("\n".join(problems))
        return self

    def clearance_m(self, x_m: float, y_m: float) -> float:
        """Distance (m) from a floor point to the nearest obstacle (walls not included)."""
        return min((o.distance_m(x_m, y_m) for o in self.obstacles), default=math.inf)

    def goals_or_start(self) -> list[Point2]:
        """The goal positions (m), or the start if the scene has none (a target scene)."""
        if self.goals:
            return [(g.x, g.y) for g in self.goals]
        return [(self.start.x, self.start.y)]


def layout_problems(scene: Scene) -> list[str]:
    """Geometric problems of a scene, each as ``key: problem``; empty when the scene is sound.

    Checks that the start, goals and target waypoints lie inside the arena and outside the
    obstacles, and that the straight body behind the start pose fits the arena without
    touching an obstacle.
    """
    problems: list[str] = []
    arena = scene.arena
    half_w = scene.body.module_width_m / 2.0
    if not arena.contains(scene.start.x, scene.start.y):
        problems.append("start: outside the arena")
    else:
        problems.extend(_body_problems(scene, half_w))
    for i, goal in enumerate(scene.goals):
        if not arena.contains(goal.x, goal.y):
            problems.append(f"goals[{i}]: ({goal.x}, {goal.y}) is outside the arena")
        elif scene.clearance_m(goal.x, goal.y) <= 0.0:
            problems.append(f"goals[{i}]: ({goal.x}, {goal.y}) is inside an obstacle")
    if scene.target is not None:
        r = scene.target.radius
        for i, (x, y) in enumerate(scene.target.waypoints):
            if not arena.contains(x, y, r):
                problems.append(f"target.waypoints[{i}]: ({x}, {y}) is outside the arena")
    if not scene.goals and scene.target is None and scene.explore is None:
        problems.append("goals: a scene needs at least one goal, a target or [explore]")
    if scene.explore is not None and (scene.goals or scene.target is not None):
        problems.append("explore: an exploring scene has no goals and no target")
    return problems


def _body_problems(scene: Scene, half_w_m: float) -> list[str]:
    body = scene.body
    yaw = scene.start.yaw_rad
    ux, uy = math.cos(yaw), math.sin(yaw)
    front = body.head_length_m / 2.0
    back = body.length_m - front
    steps = max(int(body.length_m / 0.02), 2)
    for k in range(steps + 1):
        along = front - (front + back) * k / steps
        x, y = scene.start.x + along * ux, scene.start.y + along * uy
        if not scene.arena.contains(x, y, half_w_m):
            return [
                f"start: the straight {body.length_m:.2f} m body behind the head leaves the "
                f"arena at ({x:.2f}, {y:.2f}); move the start or turn yaw_deg"
            ]
        if scene.clearance_m(x, y) < half_w_m:
            return [f"start: the body at ({x:.2f}, {y:.2f}) overlaps an obstacle"]
    return []


def list_scenes() -> list[str]:
    """Names of the shipped scenes, sorted."""
    return sorted(p.stem for p in SCENE_DIR.glob("*.toml"))


def load_scene(name_or_path: str | os.PathLike[str]) -> Scene:
    """Load a shipped scene by name or any scene file by path; raise :class:`SceneError`."""
    text = os.fspath(name_or_path)
    candidate = Path(text)
    if candidate.suffix != ".toml" and os.sep not in text and not candidate.exists():
        candidate = SCENE_DIR / f"{text}.toml"
        if not candidate.is_file():
            shipped = ", ".join(list_scenes())
            raise SceneError(f"{printable(text)}: no such scene; shipped scenes: {shipped}")
    name = printable(str(candidate))
    try:
        if not stat.S_ISREG(candidate.stat().st_mode):  # a FIFO would block the open
            raise SceneError(f"{name}: cannot read: not a regular file")
        with candidate.open("rb") as fp:
            data = load_toml(fp, name, max_bytes=MAX_SCENE_BYTES)
    except OSError as exc:
        raise SceneError(f"{name}: cannot read: {exc.strerror or exc}") from None
    except InputFileError as exc:
        raise SceneError(str(exc)) from None
    except ValueError as exc:  # a name the OS cannot take (an embedded NUL)
        raise SceneError(f"{name}: cannot read: {exc}") from None
    return parse_scene(data, source=name)


def parse_scene(data: dict[str, Any], source: str = "<scene>") -> Scene:
    """Validate an already-parsed TOML table; ``source`` names it in errors."""
    try:
        return Scene.model_validate(data)
    except ValidationError as exc:
        lines = [f"{source}: {line}" for err in exc.errors() for line in _format_error(err)]
        raise SceneError("\n".join(lines)) from exc


def _format_error(err: Any) -> list[str]:
    loc = list(err.get("loc", ()))
    msg = str(err.get("msg", "invalid"))
    msg = msg.removeprefix("Value error, ")
    parts: list[str] = []
    for i, item in enumerate(loc):
        if isinstance(item, int):
            parts[-1:] = [f"{parts[-1]}[{item}]"] if parts else [f"[{item}]"]
        elif i > 0 and isinstance(loc[i - 1], int) and item in ("box", "cylinder"):
            continue  # the discriminated union's tag, not a key of the file
        else:
            parts.append(printable(str(item)))
    key = ".".join(parts)
    if not key:
        # Layout problems already carry their key ("goals[1]: ..."), one per line.
        return msg.splitlines()
    return [f"{key}: {msg}"]
