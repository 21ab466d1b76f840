"""Command-line overrides of scenario keys: `parse_override("uav[1].start=[0,0,900]")`.

A path is dotted keys with optional `[i]` indices into arrays of tables (`uav`,
`obstacle`). The value is parsed as a TOML value (`3`, `true`, `[0, 0, 900]`,
`"text"`), else kept as a bare string (`method=ifds`). A path naming a key the scenario
format does not have, or an index past the end of an array, is a
ScenarioError("<override>", path, reason) before the file is validated.
"""

from __future__ import annotations

import copy
import re
import tomllib
from collections.abc import Mapping
from typing import Any

from companion.errors import ScenarioError
from companion.scenario import loader

OVERRIDE = "<override>"
_SEGMENT = re.compile(r"^([A-Za-z_][A-Za-z_0-9]*)(?:\[(\d+)\])?$")

# What may be overridden: a dict is a table (its keys), a list[dict] an array of tables.
_SCHEMA: dict[str, Any] = {
    "scenario": {**{k: None for k in loader.SCENARIO_KEYS},
                 "origin": {k: None for k in loader.ORIGIN_KEYS}},
    **{name: {k: None for k in keys} for name, keys in loader.SECTION_KEYS.items()},
    "uav": [{k: None for k in loader.UAV_KEYS}],
    "target": {k: None for k in loader.TARGET_KEYS},
    "obstacle": [{k: None for k in loader.OBSTACLE_KEYS}],
    "obstacles_random": {k: None for k in loader.RANDOM_KEYS},
}


def parse_value(text: str) -> Any:
    """A TOML value, else the text itself as a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def parse_override(text: str) -> tuple[str, Any]:
    """"a.b=value" → ("a.b", parsed value); the path is checked against the format."""
    if "=" not in text:
        raise ScenarioError(OVERRIDE, text, "an override is 'key.path=value'")
    path, value = text.split("=", 1)
    path = path.strip()
    _segments(path)
    return path, parse_value(value)


def _segments(path: str) -> list[tuple[str, int | None]]:
    segs: list[tuple[str, int | None]] = []
    schema: Any = _SCHEMA
    for part in path.split("."):
        m = _SEGMENT.match(part)
        if m is None:
            raise ScenarioError(OVERRIDE, path, f"bad key {part!r} (use a.b or a[0].b)")
        key, idx = m.group(1), m.group(2)
        if not isinstance(schema, dict) or key not in schema:
            raise ScenarioError(OVERRIDE, path, f"unknown key {key!r}")
        schema = schema[key]
        if idx is not None:
            if not isinstance(schema, list):
                raise ScenarioError(OVERRIDE, path, f"{key!r} is not an array of tables")
            schema = schema[0]
        segs.append((key, int(idx) if idx is not None else None))
    return segs


def apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    """A deep copy of `data` with every override set (string values parsed as TOML)."""
    out = copy.deepcopy(data)
    for path, raw in overrides.items():
        value = parse_value(raw) if isinstance(raw, str) else raw
        segs = _segments(path)
        node: Any = out
        for n, (key, idx) in enumerate(segs):
            last = n == len(segs) - 1
            if idx is not None:
                arr = node.get(key)
                if not isinstance(arr, list) or idx >= len(arr):
                    have = len(arr) if isinstance(arr, list) else 0
                    raise ScenarioError(OVERRIDE, path, f"{key}[{idx}] does not exist "
                                        f"(the scenario has {have})")
                if last:
                    arr[idx] = value
                else:
                    node = arr[idx]
            elif last:
                node[key] = value
            else:
                nxt = node.setdefault(key, {})
                if not isinstance(nxt, dict):
                    raise ScenarioError(OVERRIDE, path, f"{key!r} is not a table here")
                node = nxt
    return out
