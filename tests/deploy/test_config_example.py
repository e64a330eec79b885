"""deploy/config.example.toml: complete, valid, and the defaults except where it says otherwise."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from onboard.config import OnboardConfig, load_config

EXAMPLE = Path(__file__).resolve().parents[2] / "deploy" / "config.example.toml"
# Keys whose value in the example differs from the built-in default, each marked in the file
# with a "differs from the default" comment on the line above it.
DOCUMENTED_DIFFERENCES = {
    "service.realtime_priority": 20,
    "uplink.token_file": "/etc/snake-onboard/secrets/token",
}


def model_keys(model: type[BaseModel], prefix: str = "") -> set[str]:
    """Every leaf key of the configuration model, dotted (``service.lidar_stale_s``)."""
    keys: set[str] = set()
    for name, info in model.model_fields.items():
        key = f"{prefix}.{name}" if prefix else name
        annotation = info.annotation
        if isinstance(annotation, type) and issubclass(annotation, BaseModel):
            keys |= model_keys(annotation, key)
        else:
            keys.add(key)
    return keys


def example_keys(text: str) -> set[str]:
    """Every key the example sets or shows commented out (``# key = ...``), dotted."""
    keys: set[str] = set()
    section = ""
    for line in text.splitlines():
        head = re.fullmatch(r"\[([A-Za-z0-9_.]+)\]", line.strip())
        if head:
            section = head.group(1)
            continue
        key = re.match(r"^(?:# )?([a-z][a-z0-9_]*) = ", line)
        if key:
            keys.add(f"{section}.{key.group(1)}" if section else key.group(1))
    return keys


def flatten(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in data.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            out.update(flatten(v, key))
        else:
            out[key] = v
    return out


def test_the_example_loads() -> None:
    config = load_config(EXAMPLE, env={})
    assert isinstance(config, OnboardConfig)


def test_every_model_field_appears_in_the_example() -> None:
    shown = example_keys(EXAMPLE.read_text(encoding="utf-8"))
    missing = model_keys(OnboardConfig) - shown
    unknown = shown - model_keys(OnboardConfig)
    assert not missing, f"add to deploy/config.example.toml: {sorted(missing)}"
    assert not unknown, f"not configuration keys: {sorted(unknown)}"


def test_the_example_equals_the_defaults_except_where_documented() -> None:
    loaded = flatten(load_config(EXAMPLE, env={}).model_dump(mode="json"))
    defaults = flatten(OnboardConfig().model_dump(mode="json"))
    differing = {k: v for k, v in loaded.items() if v != defaults[k]}
    assert differing == DOCUMENTED_DIFFERENCES
    lines = EXAMPLE.read_text(encoding="utf-8").splitlines()
    for key in DOCUMENTED_DIFFERENCES:
        name = key.rsplit(".", 1)[-1]
        index = next(i for i, line in enumerate(lines) if line.startswith(f"{name} = "))
        assert "differs from the default" in lines[index - 1], key


def test_the_example_is_plain_toml_with_sections_in_model_order() -> None:
    data = tomllib.loads(EXAMPLE.read_text(encoding="utf-8"))
    assert list(data) == [k for k in OnboardConfig.model_fields if k in data], (
        "top-level keys and sections follow the model's order"
    )
