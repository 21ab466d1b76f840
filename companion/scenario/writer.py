"""Writing a Scenario back to TOML, every default filled in (`scenario_to_toml`).

The text loads back to an equal Scenario. Seeded random cylinders are written as
explicit [[obstacle]] tables (ids random1, …) and `obstacles_random` is not written, so
loading the output does not draw them a second time.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any

from companion.scenario.loader import SHAPE_KEYS
from companion.scenario.model import Scenario


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        # JSON escapes are valid TOML basic-string escapes; TOML also forbids raw DEL
        return json.dumps(v, ensure_ascii=False).replace("\x7f", "\\u007f")
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_value(x)}" for k, x in v.items()) + " }"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def _table(header: str, items: dict[str, Any]) -> list[str]:
    return [header] + [f"{k} = {_value(v)}" for k, v in items.items()] + [""]


def scenario_to_toml(sc: Scenario) -> str:
    """The scenario as run, as TOML text with every value explicit."""
    lines = [f"# scenario {sc.name!r} as run (from {sc.source!r}); every default filled in", ""]
    lines += _table("[scenario]", {"name": sc.name, "duration_s": sc.duration_s,
                                   "dt_s": sc.dt_s, "origin": dataclasses.asdict(sc.origin)})
    for name in ("limits", "tracking", "cooperation", "avoidance", "rolling", "sensing",
                 "estimation"):
        lines += _table(f"[{name}]", dataclasses.asdict(getattr(sc, name)))
    for u in sc.uavs:
        lines += _table("[[uav]]", {"id": u.id, "start": u.start_m, "heading_deg": u.heading_deg})
    tkey = "waypoints" if sc.target.motion.kind == "waypoints" else "position"
    lines += _table("[target]", {tkey: sc.target.motion.to_toml_value(),
                                 "known": sc.target.known})
    for o in sc.obstacles:
        ref_key, dims = SHAPE_KEYS[o.shape]
        key = "waypoints" if o.motion.kind == "waypoints" else ref_key
        items: dict[str, Any] = {"id": o.id, "shape": o.shape, key: o.motion.to_toml_value()}
        for dim in dims:
            items[dim] = getattr(o, dim)
        if o.start_s is not None:
            items["start_s"] = o.start_s
        if o.end_s is not None:
            items["end_s"] = o.end_s
        items["known_motion"] = o.known_motion
        lines += _table("[[obstacle]]", items)
    return "\n".join(lines)
