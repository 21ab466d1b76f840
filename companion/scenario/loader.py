"""Reading and validating scenario files (spec/scenario.md) into `Scenario` values.

Owns the one boundary where TOML becomes frozen values: every key is checked for being
known, present when required, of the right type and in range, and every failure is a
`ScenarioError(file, dotted.path, reason)`. Sections other than [scenario], [[uav]] and
[target] default to the paper's Table 2 values (model.py). `load_scenario` is the only
function here that touches the file system.
"""

from __future__ import annotations

import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from companion.errors import ScenarioError
from companion.scenario import expr
from companion.scenario.model import (
    SHAPES,
    Avoidance,
    Cooperation,
    Estimation,
    Limits,
    ObstacleSpec,
    Origin,
    Rolling,
    Scenario,
    Sensing,
    TargetSpec,
    Tracking,
    UavSpec,
)
from companion.scenario.motion import Motion

_MISSING: Any = object()

# Allowed keys per table (also used to check override paths).
TOP_KEYS = ("scenario", "limits", "tracking", "cooperation", "avoidance", "rolling",
            "sensing", "estimation", "uav", "target", "obstacle", "obstacles_random")
SCENARIO_KEYS = ("name", "duration_s", "dt_s", "origin")
ORIGIN_KEYS = ("lat_deg", "lon_deg", "alt_m")
UAV_KEYS = ("id", "start", "heading_deg")
TARGET_KEYS = ("position", "waypoints", "known")
OBSTACLE_KEYS = ("id", "shape", "center", "base", "waypoints", "radius_m", "height_m",
                 "size_m", "exponents", "start_s", "end_s", "known_motion")
RANDOM_KEYS = ("count", "seed", "region", "radius_m", "height_m")
SECTION_KEYS = {
    "limits": tuple(Limits.__dataclass_fields__),
    "tracking": tuple(Tracking.__dataclass_fields__),
    "cooperation": tuple(Cooperation.__dataclass_fields__),
    "avoidance": tuple(Avoidance.__dataclass_fields__),
    "rolling": tuple(Rolling.__dataclass_fields__),
    "sensing": tuple(Sensing.__dataclass_fields__),
    "estimation": tuple(Estimation.__dataclass_fields__),
}
# Which keys each shape needs (besides id/shape and its reference point).
SHAPE_KEYS = {
    "sphere": ("center", ("radius_m",)),
    "cylinder": ("base", ("radius_m", "height_m")),
    "cone": ("base", ("radius_m", "height_m")),
    "box": ("center", ("size_m",)),
    "superquadric": ("center", ("size_m", "exponents")),
}


class _Reader:
    """Typed access to one file's tables; every failure names file and dotted path."""

    def __init__(self, file: str) -> None:
        self.file = file

    def error(self, path: str, reason: str) -> ScenarioError:
        return ScenarioError(self.file, path, reason)

    def table(self, value: Any, path: str, allowed: tuple[str, ...]) -> dict[str, Any]:
        if not isinstance(value, dict):
            raise self.error(path, f"must be a table, got {_kind(value)}")
        for key in value:
            if key not in allowed:
                raise self.error(_join(path, key), f"unknown key (allowed: {', '.join(allowed)})")
        return value

    def get(self, d: dict[str, Any], key: str, path: str, default: Any) -> Any:
        if key in d:
            return d[key]
        if default is _MISSING:
            raise self.error(_join(path, key), "required key is missing")
        return default

    def number(self, d: dict[str, Any], key: str, path: str, default: Any = _MISSING, *,
               gt: float | None = None, ge: float | None = None,
               lt: float | None = None, le: float | None = None) -> float:
        p = _join(path, key)
        value = self.get(d, key, path, default)
        return self.check_number(value, p, gt=gt, ge=ge, lt=lt, le=le)

    def check_number(self, value: Any, p: str, *, gt: float | None = None,
                     ge: float | None = None, lt: float | None = None,
                     le: float | None = None) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(p, f"must be a number, got {_kind(value)}")
        v = float(value)
        if not math.isfinite(v):
            raise self.error(p, f"must be finite, got {v}")
        if gt is not None and not v > gt:
            raise self.error(p, f"must be > {gt:g}, got {v:g}")
        if ge is not None and not v >= ge:
            raise self.error(p, f"must be ≥ {ge:g}, got {v:g}")
        if lt is not None and not v < lt:
            raise self.error(p, f"must be < {lt:g}, got {v:g}")
        if le is not None and not v <= le:
            raise self.error(p, f"must be ≤ {le:g}, got {v:g}")
        return v

    def integer(self, d: dict[str, Any], key: str, path: str, default: Any = _MISSING, *,
                ge: int | None = None) -> int:
        p = _join(path, key)
        value = self.get(d, key, path, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(p, f"must be an integer, got {_kind(value)}")
        if ge is not None and value < ge:
            raise self.error(p, f"must be ≥ {ge}, got {value}")
        return value

    def boolean(self, d: dict[str, Any], key: str, path: str, default: Any = _MISSING) -> bool:
        value = self.get(d, key, path, default)
        if not isinstance(value, bool):
            raise self.error(_join(path, key), f"must be true or false, got {_kind(value)}")
        return value

    def string(self, d: dict[str, Any], key: str, path: str, default: Any = _MISSING,
               choices: tuple[str, ...] | None = None) -> str:
        p = _join(path, key)
        value = self.get(d, key, path, default)
        if not isinstance(value, str):
            raise self.error(p, f"must be a string, got {_kind(value)}")
        if choices is not None and value not in choices:
            raise self.error(p, f"must be one of {', '.join(map(repr, choices))}, got {value!r}")
        if not value:
            raise self.error(p, "must not be empty")
        return value

    def vector(self, value: Any, p: str, n: int | None, *, gt: float | None = None) -> tuple:
        if not isinstance(value, list) or (n is not None and len(value) != n):
            size = f"{n} numbers" if n is not None else "numbers"
            raise self.error(p, f"must be a list of {size}, got {_kind(value)}")
        return tuple(self.check_number(v, f"{p}[{i}]", gt=gt) for i, v in enumerate(value))

    def range_(self, d: dict[str, Any], key: str, path: str, default: Any, *,
               gt: float | None = None) -> tuple[float, float]:
        p = _join(path, key)
        value = self.get(d, key, path, default)
        lo, hi = self.vector(list(value) if isinstance(value, tuple) else value, p, 2, gt=gt)
        if lo > hi:
            raise self.error(p, f"range lo {lo:g} > hi {hi:g}")
        return (lo, hi)

    def motion(self, d: dict[str, Any], key: str, path: str, duration_s: float,
               dt_s: float) -> Motion:
        """A position key (3 numbers or expressions) or `waypoints`, exactly one given."""
        has_pos, has_wp = key in d, "waypoints" in d
        if has_pos and has_wp:
            raise self.error(_join(path, "waypoints"), f"give either {key!r} or 'waypoints'")
        if not has_pos and not has_wp:
            raise self.error(_join(path, key), "required key is missing (or give 'waypoints')")
        if has_wp:
            p = _join(path, "waypoints")
            rows = d["waypoints"]
            if not isinstance(rows, list) or not rows:
                raise self.error(p, "must be a non-empty list of [t, x, y, z] rows")
            out = [self.vector(r, f"{p}[{i}]", 4) for i, r in enumerate(rows)]
            for i in range(1, len(out)):
                if not out[i][0] > out[i - 1][0]:
                    raise self.error(f"{p}[{i}]", f"waypoint times must increase: "
                                     f"{out[i][0]:g} after {out[i - 1][0]:g}")
            motion = Motion.waypoints(tuple(out))
        else:
            p = _join(path, key)
            value = d[key]
            if not isinstance(value, list) or len(value) != 3:
                raise self.error(p, f"must be a list of 3 numbers or expressions, got "
                                 f"{_kind(value)}")
            if all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
                motion = Motion.constant(self.vector(value, p, 3))
            else:
                texts = []
                for i, v in enumerate(value):
                    if isinstance(v, str):
                        texts.append(v)
                    else:
                        texts.append(repr(self.check_number(v, f"{p}[{i}]")))
                for i, text in enumerate(texts):
                    try:
                        expr.parse(text)
                    except expr.ExpressionError as e:
                        raise self.error(f"{p}[{i}]", str(e)) from None
                motion = Motion.expressions((texts[0], texts[1], texts[2]))
        _check_finite(self, motion, _join(path, "waypoints" if has_wp else key),
                      duration_s, dt_s)
        return motion


def _check_finite(rd: _Reader, motion: Motion, p: str, duration_s: float, dt_s: float) -> None:
    n = int(min(100_000, duration_s / dt_s + 1))
    t = np.linspace(0.0, duration_s, max(n, 2))
    for what, values in (("position", motion.position_m(t)), ("velocity", motion.velocity_mps(t))):
        bad = ~np.isfinite(values).all(axis=-1)
        if bad.any():
            raise rd.error(p, f"{what} is not finite at t = {t[np.argmax(bad)]:g} s")


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _kind(value: Any) -> str:
    if isinstance(value, bool):
        return f"boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"string {value!r}"
    if isinstance(value, int | float):
        return f"number {value!r}"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    if isinstance(value, dict):
        return "a table"
    return type(value).__name__


# --- sections -------------------------------------------------------------------------

def _section(rd: _Reader, data: dict[str, Any], name: str) -> dict[str, Any]:
    return rd.table(data.get(name, {}), name, SECTION_KEYS[name])


def _limits(rd: _Reader, data: dict[str, Any]) -> Limits:
    s, p, d = _section(rd, data, "limits"), "limits", Limits()
    v_min = rd.number(s, "v_min_mps", p, d.v_min_mps, gt=0)
    v_max = rd.number(s, "v_max_mps", p, d.v_max_mps, gt=0)
    if v_min > v_max:
        raise rd.error("limits.v_min_mps", f"v_min {v_min:g} > v_max {v_max:g}")
    v0 = rd.number(s, "v0_mps", p, d.v0_mps, ge=v_min, le=v_max)
    g_min = rd.number(s, "gamma_min_deg", p, d.gamma_min_deg, gt=-90, lt=0)
    g_max = rd.number(s, "gamma_max_deg", p, d.gamma_max_deg, gt=0, lt=90)
    h_min = rd.number(s, "h_min_m", p, d.h_min_m, ge=0)
    h_max = rd.number(s, "h_max_m", p, d.h_max_m, gt=h_min)
    omega = rd.number(s, "omega_max_dps", p, d.omega_max_dps, gt=0)
    return Limits(v0, v_min, v_max, omega, g_min, g_max, h_min, h_max)


def _tracking(rd: _Reader, data: dict[str, Any], n_uav: int) -> Tracking:
    s, p, d = _section(rd, data, "tracking"), "tracking", Tracking()
    gains_raw = rd.get(s, "phase_gains", p, list(d.phase_gains))
    gains = list(rd.vector(gains_raw, "tracking.phase_gains", None, gt=0))
    need = max(n_uav - 1, 0)
    if need and not gains:
        raise rd.error("tracking.phase_gains", f"needs {need} gain(s) for {n_uav} UAVs")
    # A shorter list is extended with its last value; extra gains are dropped.
    gains = (gains + [gains[-1]] * need)[:need] if gains else []
    return Tracking(
        standoff_radius_m=rd.number(s, "standoff_radius_m", p, d.standoff_radius_m, gt=0),
        height_m=rd.number(s, "height_m", p, d.height_m, gt=0),
        height_gain=rd.number(s, "height_gain", p, d.height_gain, gt=0),
        phase_gains=tuple(gains),
        guidance=rd.string(s, "guidance", p, d.guidance, ("lgvf", "goal")),
    )


def _cooperation(rd: _Reader, data: dict[str, Any]) -> Cooperation:
    s, p, d = _section(rd, data, "cooperation"), "cooperation", Cooperation()
    d_safe = rd.number(s, "d_safe_m", p, d.d_safe_m, gt=0)
    d_inf = rd.number(s, "d_inf_m", p, d.d_inf_m, gt=d_safe)
    delta = rd.number(s, "delta_d_m", p, 0.1 * d_inf, gt=0)
    return Cooperation(d_safe, d_inf, delta)


def _avoidance(rd: _Reader, data: dict[str, Any]) -> Avoidance:
    s, p, d = _section(rd, data, "avoidance"), "avoidance", Avoidance()
    guard = rd.boolean(s, "escape_guard", p, d.escape_guard)
    # close_creases defaults to on with the guard and to off without it; set true without
    # the guard it does nothing (check_scenario warns): a run folder's scenario.toml, with
    # every default written out, still runs with --set avoidance.escape_guard=false
    close = rd.boolean(s, "close_creases", p, guard and d.close_creases)
    return Avoidance(
        expansion=rd.number(s, "expansion", p, d.expansion, ge=1),
        buffer_m=rd.number(s, "buffer_m", p, d.buffer_m, ge=0),
        rho=rd.number(s, "rho", p, d.rho, gt=0),
        sigma=rd.number(s, "sigma", p, d.sigma, gt=0),
        theta_rad=rd.number(s, "theta_rad", p, d.theta_rad),
        rho_range=rd.range_(s, "rho_range", p, d.rho_range, gt=0),
        sigma_range=rd.range_(s, "sigma_range", p, d.sigma_range, gt=0),
        theta_range_rad=rd.range_(s, "theta_range_rad", p, d.theta_range_rad),
        moving_decay=rd.number(s, "moving_decay", p, d.moving_decay, gt=0),
        method=rd.string(s, "method", p, d.method, ("iifds", "ifds")),
        speed_keep=rd.boolean(s, "speed_keep", p, d.speed_keep),
        speed_keep_band=rd.number(s, "speed_keep_band", p, d.speed_keep_band, ge=0),
        speed_keep_turn_cap=rd.boolean(s, "speed_keep_turn_cap", p, d.speed_keep_turn_cap),
        approach_floor=rd.number(s, "approach_floor", p, d.approach_floor, gt=0, le=1),
        merge_overlaps=rd.boolean(s, "merge_overlaps", p, d.merge_overlaps),
        escape_guard=guard,
        close_creases=close,
        guard_spacing=rd.boolean(s, "guard_spacing", p, d.guard_spacing),
        guard_movers=rd.boolean(s, "guard_movers", p, d.guard_movers),
    )


def _rolling(rd: _Reader, data: dict[str, Any]) -> Rolling:
    s, p, d = _section(rd, data, "rolling"), "rolling", Rolling()
    return Rolling(rd.integer(s, "horizon", p, d.horizon, ge=1),
                   rd.boolean(s, "enabled", p, d.enabled),
                   rd.number(s, "release_s", p, d.release_s, ge=0))


def _sensing(rd: _Reader, data: dict[str, Any]) -> Sensing:
    s, p, d = _section(rd, data, "sensing"), "sensing", Sensing()
    return Sensing(rd.number(s, "detect_radius_m", p, d.detect_radius_m, gt=0),
                   rd.number(s, "noise_m", p, d.noise_m, ge=0),
                   rd.integer(s, "seed", p, d.seed, ge=0))


def _estimation(rd: _Reader, data: dict[str, Any]) -> Estimation:
    s, p, d = _section(rd, data, "estimation"), "estimation", Estimation()
    return Estimation(
        enabled=rd.boolean(s, "enabled", p, d.enabled),
        model=rd.string(s, "model", p, d.model, ("cv", "ct")),
        process_noise_mps2=rd.number(s, "process_noise_mps2", p, d.process_noise_mps2, gt=0),
        init_pos_std_m=rd.number(s, "init_pos_std_m", p, d.init_pos_std_m, gt=0),
        init_vel_std_mps=rd.number(s, "init_vel_std_mps", p, d.init_vel_std_mps, gt=0),
        brief_velocity=rd.boolean(s, "brief_velocity", p, d.brief_velocity),
    )


def _uavs(rd: _Reader, data: dict[str, Any]) -> tuple[UavSpec, ...]:
    raw = rd.get(data, "uav", "", _MISSING)
    if not isinstance(raw, list) or not raw:
        raise rd.error("uav", "needs at least one [[uav]] table")
    out: list[UavSpec] = []
    for i, u in enumerate(raw):
        p = f"uav[{i}]"
        u = rd.table(u, p, UAV_KEYS)
        uid = rd.string(u, "id", p)
        if any(o.id == uid for o in out):
            raise rd.error(f"{p}.id", f"duplicate UAV id {uid!r}")
        start = rd.vector(rd.get(u, "start", p, _MISSING), f"{p}.start", 3)
        out.append(UavSpec(uid, start, rd.number(u, "heading_deg", p, 0.0)))
    return tuple(out)


def _obstacles(rd: _Reader, data: dict[str, Any], duration_s: float,
               dt_s: float) -> list[ObstacleSpec]:
    raw = data.get("obstacle", [])
    if not isinstance(raw, list):
        raise rd.error("obstacle", "must be an array of [[obstacle]] tables")
    out: list[ObstacleSpec] = []
    for i, o in enumerate(raw):
        p = f"obstacle[{i}]"
        o = rd.table(o, p, OBSTACLE_KEYS)
        oid = rd.string(o, "id", p)
        if any(x.id == oid for x in out):
            raise rd.error(f"{p}.id", f"duplicate obstacle id {oid!r}")
        shape = rd.string(o, "shape", p, choices=SHAPES)
        ref_key, dims = SHAPE_KEYS[shape]
        other_ref = "base" if ref_key == "center" else "center"
        allowed = {"id", "shape", ref_key, "waypoints", "start_s", "end_s", "known_motion", *dims}
        for key in o:
            if key not in allowed:
                raise rd.error(f"{p}.{key}", f"not a key of a {shape}"
                               + (f" (a {shape} uses {ref_key!r})" if key == other_ref else ""))
        motion = rd.motion(o, ref_key, p, duration_s, dt_s)
        start_s = rd.number(o, "start_s", p, None) if "start_s" in o else None
        end_s = rd.number(o, "end_s", p, None) if "end_s" in o else None
        if start_s is not None and end_s is not None and not end_s > start_s:
            raise rd.error(f"{p}.end_s", f"end_s {end_s:g} must be after start_s {start_s:g}")
        size = rd.vector(rd.get(o, "size_m", p, _MISSING), f"{p}.size_m", 3, gt=0) \
            if "size_m" in dims else None
        exps = rd.vector(rd.get(o, "exponents", p, _MISSING), f"{p}.exponents", 3, gt=0) \
            if "exponents" in dims else None
        out.append(ObstacleSpec(
            id=oid, shape=shape, motion=motion,
            radius_m=rd.number(o, "radius_m", p, gt=0) if "radius_m" in dims else None,
            height_m=rd.number(o, "height_m", p, gt=0) if "height_m" in dims else None,
            size_m=size, exponents=exps, start_s=start_s, end_s=end_s,
            known_motion=rd.boolean(o, "known_motion", p, True),
        ))
    return out


def _random_field(rd: _Reader, data: dict[str, Any], uavs: tuple[UavSpec, ...],
                  buffer_m: float) -> list[ObstacleSpec]:
    from companion.scenario.random_field import RandomFieldSpec, draw_cylinders

    if "obstacles_random" not in data:
        return []
    p = "obstacles_random"
    s = rd.table(data[p], p, RANDOM_KEYS)
    region = rd.get(s, "region", p, _MISSING)
    if not isinstance(region, list) or len(region) != 2:
        raise rd.error(f"{p}.region", "must be [[xmin, ymin], [xmax, ymax]]")
    lo = rd.vector(region[0], f"{p}.region[0]", 2)
    hi = rd.vector(region[1], f"{p}.region[1]", 2)
    if not (lo[0] < hi[0] and lo[1] < hi[1]):
        raise rd.error(f"{p}.region", "needs xmin < xmax and ymin < ymax")
    spec = RandomFieldSpec(
        count=rd.integer(s, "count", p, ge=0), seed=rd.integer(s, "seed", p, ge=0),
        region=(lo, hi), radius_m=rd.range_(s, "radius_m", p, _MISSING, gt=0),
        height_m=rd.range_(s, "height_m", p, _MISSING, gt=0))
    starts = np.array([u.start_m for u in uavs])
    obstacles = draw_cylinders(spec, starts, buffer_m)
    if obstacles is None:
        raise rd.error(p, "could not place every cylinder clear of the UAV starts "
                       "(increase the region or lower count/radius_m)")
    return obstacles


def scenario_from_dict(data: dict[str, Any], source: str = "<string>") -> Scenario:
    """Validate a parsed TOML document into a Scenario (ScenarioError names file/path)."""
    rd = _Reader(source)
    data = rd.table(data, "", TOP_KEYS)
    s = rd.table(rd.get(data, "scenario", "", _MISSING), "scenario", SCENARIO_KEYS)
    name = rd.string(s, "name", "scenario")
    duration_s = rd.number(s, "duration_s", "scenario", gt=0)
    dt_s = rd.number(s, "dt_s", "scenario", 1.0, gt=0, le=duration_s)
    o = rd.table(s.get("origin", {}), "scenario.origin", ORIGIN_KEYS)
    d_o = Origin()
    origin = Origin(rd.number(o, "lat_deg", "scenario.origin", d_o.lat_deg, ge=-90, le=90),
                    rd.number(o, "lon_deg", "scenario.origin", d_o.lon_deg, ge=-180, le=180),
                    rd.number(o, "alt_m", "scenario.origin", d_o.alt_m))
    uavs = _uavs(rd, data)
    t = rd.table(rd.get(data, "target", "", _MISSING), "target", TARGET_KEYS)
    target = TargetSpec(rd.motion(t, "position", "target", duration_s, dt_s),
                        rd.boolean(t, "known", "target", False))
    avoidance = _avoidance(rd, data)
    obstacles = _obstacles(rd, data, duration_s, dt_s)
    for ob in _random_field(rd, data, uavs, avoidance.buffer_m):
        if any(x.id == ob.id for x in obstacles):
            raise rd.error("obstacles_random", f"id {ob.id!r} is already an obstacle's id")
        obstacles.append(ob)
    return Scenario(
        name=name, duration_s=duration_s, dt_s=dt_s, origin=origin,
        limits=_limits(rd, data), tracking=_tracking(rd, data, len(uavs)),
        cooperation=_cooperation(rd, data), avoidance=avoidance, rolling=_rolling(rd, data),
        sensing=_sensing(rd, data), estimation=_estimation(rd, data), uavs=uavs,
        target=target, obstacles=tuple(obstacles), source=source,
    )


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Read a scenario file, apply `overrides` ({"rolling.horizon": "3"}), validate.

    Override values given as strings are parsed as TOML values (else kept as a bare
    string); other values are used as they are.
    """
    from companion.scenario.overrides import apply_overrides

    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ScenarioError(str(path), "", f"cannot read: {e.strerror or e}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(str(path), "", f"not valid TOML: {e}") from None
    if overrides:
        data = apply_overrides(data, overrides)
    return scenario_from_dict(data, str(path))
