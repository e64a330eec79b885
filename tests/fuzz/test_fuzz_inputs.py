"""Property fuzzing of every reader of user input: whatever comes in, the answer is a value or
the package's own one-line error, never another exception.

Readers: protocol.userfiles (TOML and token bytes), the onboard configuration (as a file and as
a parsed mapping), scenes, the LiDAR log readers, and the argument parsers of every entry point
(parsing only: a valid command line would start a mission or dial the robot).
"""

from __future__ import annotations

import contextlib
import io
import math
import tomllib
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hostlink.cli import _parser as host_parser
from onboard.cli import build_parser as onboard_parser
from onboard.config import OnboardConfig, config_from_mapping, load_config
from onboard.errors import ConfigError
from onboard.tools.logformats import iter_carmen, iter_mines
from onboard.tools.slam_replay import build_parser as replay_parser
from protocol.userfiles import InputFileError, parse_tokens, parse_toml
from simbackend.cli import build_parser as sim_parser
from simbackend.scenes import SceneError, load_scene, parse_scene

FUZZ = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

# ----- values a hostile file holds -----------------------------------------------------------

hostile_floats = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-300, 1e300, -1.0, 1e12, 0.025, 0.05, 16.0]),
)
hostile_text = st.one_of(
    st.text(max_size=40),
    st.sampled_from(["", "\x00", "a\x00b", "../../etc/passwd", "/dev/zero", "\n", "é" * 30]),
)
scalars = st.one_of(
    hostile_floats,
    st.integers(min_value=-(2**70), max_value=2**70),
    st.booleans(),
    hostile_text,
)


def _config_keys() -> list[str]:
    keys: list[str] = []

    def walk(model: type[Any], prefix: str) -> None:
        for name, info in model.model_fields.items():
            keys.append(name)
            ann = info.annotation
            if isinstance(ann, type) and hasattr(ann, "model_fields"):
                walk(ann, f"{prefix}{name}.")

    walk(OnboardConfig, "")
    return sorted(set(keys))


KEYS = _config_keys()
keys = st.one_of(st.sampled_from(KEYS), st.text(min_size=1, max_size=12))
trees = st.recursive(
    scalars,
    lambda inner: st.one_of(st.lists(inner, max_size=4), st.dictionaries(keys, inner, max_size=5)),
    max_leaves=25,
)
configs = st.dictionaries(keys, trees, max_size=8)


def _one_line_each(message: str, source: str) -> None:
    lines = message.splitlines()
    assert lines
    assert all(line.startswith(source) or line.startswith("...") for line in lines), message


# ----- protocol.userfiles ------------------------------------------------------------------


@FUZZ
@given(st.binary(max_size=400))
def test_parse_toml_answers_a_table_or_its_own_error(raw: bytes) -> None:
    try:
        data = parse_toml(raw, "f.toml")
    except InputFileError as exc:
        assert str(exc).startswith("f.toml: ") and "\n" not in str(exc)
    else:
        assert isinstance(data, dict)


@FUZZ
@given(st.integers(min_value=1, max_value=3000), st.sampled_from(["[", "{a = ", "[{b = ["]))
def test_deep_nesting_is_one_error_at_any_depth(depth: int, opener: str) -> None:
    closer = {"[": "]", "{a = ": "}", "[{b = [": "]}]"}[opener]
    raw = ("x = " + opener * depth + "1" + closer * depth).encode()
    try:
        data = parse_toml(raw, "f.toml")
    except InputFileError as exc:
        assert "nested deeper" in str(exc) or "not valid TOML" in str(exc)
    else:
        assert depth < 16
        assert "x" in data


@FUZZ
@given(st.binary(max_size=200))
def test_parse_tokens_answers_tokens_or_its_own_error(raw: bytes) -> None:
    try:
        tokens = parse_tokens(raw, "tok")
    except InputFileError as exc:
        assert str(exc).startswith("tok: ")
    else:
        assert tokens and all(len(t) >= 16 and t.isprintable() and t.isascii() for t in tokens)


# ----- the onboard configuration ----------------------------------------------------------


@FUZZ
@given(configs)
def test_any_mapping_is_a_config_or_a_config_error(data: dict[str, Any]) -> None:
    try:
        config = config_from_mapping(data, source="c.toml", env={})
    except ConfigError as exc:
        _one_line_each(str(exc), "c.toml: ")
    else:
        for value in _floats(config):
            assert math.isfinite(value)


def _floats(model: Any) -> list[float]:
    out: list[float] = []
    for name in type(model).model_fields:
        value = getattr(model, name)
        if hasattr(type(value), "model_fields"):
            out.extend(_floats(value))
        elif isinstance(value, float):
            out.append(value)
        elif isinstance(value, tuple | list):
            out.extend(v for v in value if isinstance(v, float))
    return out


@FUZZ
@given(st.sampled_from(KEYS), st.sampled_from(KEYS), hostile_floats)
def test_a_hostile_number_in_any_section_is_refused_or_finite(
    section: str, key: str, value: float
) -> None:
    try:
        config = config_from_mapping({section: {key: value}}, source="c.toml", env={})
    except ConfigError as exc:
        _one_line_each(str(exc), "c.toml: ")
    else:
        assert all(math.isfinite(v) for v in _floats(config))


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=300), st.sampled_from(["", "[service]\n", "[uplink]\n"]))
def test_any_config_file_is_loaded_or_refused_in_lines(
    tmp_path_factory: pytest.TempPathFactory, raw: bytes, head: str
) -> None:
    path = tmp_path_factory.mktemp("cfg") / "c.toml"
    path.write_bytes(head.encode() + raw)
    try:
        load_config(path, env={})
    except ConfigError as exc:
        _one_line_each(str(exc), str(path))


@FUZZ
@given(st.text(max_size=60))
def test_any_environment_override_is_a_config_or_a_config_error(raw: str) -> None:
    try:
        config_from_mapping({}, source="c.toml", env={"SNAKE_ONBOARD__SERVICE__IMU_STALE_S": raw})
    except ConfigError as exc:
        _one_line_each(str(exc), "c.toml: ")


# ----- scenes -----------------------------------------------------------------------------

_BASE_SCENE = tomllib.loads((Path(load_scene.__code__.co_filename).parent / "scenes" / "open.toml")
                            .read_text(encoding="utf-8"))  # fmt: skip


def _mutate(base: Any, path: list[str | int], value: Any) -> Any:
    if not path:
        return value
    head, rest = path[0], path[1:]
    if isinstance(base, dict) and isinstance(head, str):
        out = dict(base)
        out[head] = _mutate(base.get(head), rest, value)
        return out
    if isinstance(base, list) and isinstance(head, int) and base:
        out_list = list(base)
        i = head % len(base)
        out_list[i] = _mutate(base[i], rest, value)
        return out_list
    return value


def _scene_paths(node: Any, prefix: list[str | int]) -> list[list[str | int]]:
    out = [prefix] if prefix else []
    if isinstance(node, dict):
        for k, v in node.items():
            out.extend(_scene_paths(v, [*prefix, k]))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            out.extend(_scene_paths(v, [*prefix, i]))
    return out


SCENE_PATHS = _scene_paths(_BASE_SCENE, [])


@FUZZ
@given(st.sampled_from(SCENE_PATHS), trees)
def test_any_mutated_scene_is_a_scene_or_a_scene_error(path: list[str | int], value: Any) -> None:
    data = _mutate(_BASE_SCENE, path, value)
    try:
        scene = parse_scene(data, source="s.toml")
    except SceneError as exc:
        _one_line_each(str(exc), "s.toml: ")
    else:
        w, h = scene.arena.size_m
        assert math.isfinite(w) and math.isfinite(h) and w <= 100.0 and h <= 100.0
        assert "/" not in scene.name


# ----- LiDAR logs -------------------------------------------------------------------------

log_tokens = st.one_of(
    st.sampled_from(["FLASER", "ROBOTLASER1", "RAWLASER1", "ODOM", "nan", "inf", "-inf", "1e300"]),
    hostile_floats.map(repr),
    st.integers(min_value=-5, max_value=400).map(str),
    st.text(max_size=6),
)
log_lines = st.lists(st.lists(log_tokens, max_size=40).map(" ".join), max_size=6)


@FUZZ
@given(log_lines)
def test_log_readers_skip_what_they_cannot_read(lines: list[str]) -> None:
    for reader in (iter_carmen, iter_mines):
        for record in reader(lines):
            pose = record.odometry
            if pose is not None:
                assert all(math.isfinite(v) for v in (pose.x_m, pose.y_m, pose.yaw_rad))
            assert math.isfinite(float(record.scan.stamp_s))


# ----- command lines ----------------------------------------------------------------------

ARG_WORDS = [
    "run", "check-config", "default-config", "slam-replay", "suite", "scenes", "status",
    "watch", "goal", "gait", "steering", "map", "save", "show", "record", "estop",
    "--config", "--seed", "--port", "--time-limit", "--jobs", "--timeout", "--duration",
    "--interval", "--yaw", "--amplitude-deg", "--kp", "--resolution", "--max-scans",
    "--format", "carmen", "mines", "--map-out", "--trajectory-out", "--token-file", "--no-files",
    "--url", "--realtime", "--report",
    "0", "-1", "1", "65536", "4294967296", "1e-6", "1e6", "inf", "-inf", "nan", "NaN", "1e400",
    "0x10", "", " ", "\x00", "é", "--", "-",
]  # fmt: skip
argvs = st.lists(st.one_of(st.sampled_from(ARG_WORDS), st.text(max_size=8)), max_size=8)
PARSERS = {
    "snake-onboard": onboard_parser,
    "slam-replay": replay_parser,
    "snake-sim": sim_parser,
    "snake-host": host_parser,
}


@pytest.mark.parametrize("name", sorted(PARSERS))
@settings(max_examples=200, deadline=None)
@given(argv=argvs)
def test_any_command_line_parses_or_is_one_usage_line(name: str, argv: list[str]) -> None:
    if any(a in ("-h", "--help") or a.startswith("--h") for a in argv):
        return  # help is many lines on purpose
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            args = PARSERS[name]().parse_args(argv)
        except SystemExit as exc:
            assert exc.code == 2, (argv, exc.code)
            lines = err.getvalue().splitlines()
            assert len(lines) == 1 and ": error: " in lines[0], err.getvalue()
            return
    for key, value in vars(args).items():
        if isinstance(value, float):
            assert math.isfinite(value), (key, value)
