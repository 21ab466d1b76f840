"""Loading scenario files: defaults, round trip, overrides, and errors naming file/path."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from companion.errors import ScenarioError
from companion.scenario import (
    Limits,
    load_scenario,
    parse_override,
    scenario_from_dict,
    scenario_to_toml,
)

CONFIGS = sorted((Path(__file__).parents[2] / "configs" / "scenarios").glob("*.toml"))
PAPER_63 = next(p for p in CONFIGS if p.name == "paper-6.3.toml")

MINIMAL = {
    "scenario": {"name": "m", "duration_s": 100},
    "uav": [{"id": "a", "start": [0, 0, 1000]}, {"id": "b", "start": [0, 300, 1000]},
            {"id": "c", "start": [0, 600, 1000]}],
    "target": {"position": ["1000 + 20*t", "0", "0"]},
}


def _minimal() -> dict:
    return copy.deepcopy(MINIMAL)


def test_defaults_are_table_2() -> None:
    sc = scenario_from_dict(_minimal())
    assert sc.dt_s == 1.0                                  # ΔT
    assert sc.rolling.horizon == 5 and sc.rolling.enabled   # N
    lim = sc.limits
    assert (lim.v0_mps, lim.v_min_mps, lim.v_max_mps) == (50, 30, 70)
    assert lim.omega_max_dps == 30
    assert (lim.gamma_min_deg, lim.gamma_max_deg) == (-30, 30)
    assert (lim.h_min_m, lim.h_max_m) == (200, 3000)
    assert (sc.cooperation.d_safe_m, sc.cooperation.d_inf_m) == (100, 2000)
    assert sc.cooperation.delta_d_m == pytest.approx(0.1 * 2000)
    tr = sc.tracking
    assert (tr.standoff_radius_m, tr.height_m, tr.height_gain) == (500, 500, 0.01)
    assert tr.phase_gains == (0.005, 0.008) and tr.guidance == "lgvf"
    av = sc.avoidance
    assert av.rho_range == (0.1, 5) and av.sigma_range == (0.1, 5)
    assert av.theta_range_rad == (-math.pi, math.pi)
    assert av.expansion == 1.12 and av.method == "iifds"
    assert sc.sensing.detect_radius_m == 2000
    est = sc.estimation
    assert (est.enabled, est.model, est.process_noise_mps2) == (True, "cv", 1.0)
    assert (est.init_pos_std_m, est.init_vel_std_mps) == (50, 20)
    assert est.brief_velocity is False
    assert sc.origin.lat_deg == 47.397742 and sc.origin.alt_m == 488.0
    assert sc.target.known is False and sc.obstacles == ()


def test_values_are_plain_floats() -> None:
    sc = load_scenario(PAPER_63)
    assert type(sc.limits.v0_mps) is float and type(sc.uavs[0].start_m[0]) is float
    assert isinstance(sc.uavs[0].start_m, tuple)


def test_delta_d_follows_d_inf() -> None:
    d = _minimal()
    d["cooperation"] = {"d_inf_m": 3000}
    assert scenario_from_dict(d).cooperation.delta_d_m == pytest.approx(300)


def test_phase_gains_extended_and_truncated() -> None:
    d = _minimal()
    d["uav"].append({"id": "d", "start": [0, 900, 1000]})
    d["tracking"] = {"phase_gains": [0.004]}
    assert scenario_from_dict(d).tracking.phase_gains == (0.004, 0.004, 0.004)
    d["uav"] = d["uav"][:1]
    assert scenario_from_dict(d).tracking.phase_gains == ()


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_round_trip(path: Path) -> None:
    sc = load_scenario(path)
    text = scenario_to_toml(sc)
    again = scenario_from_dict(tomllib.loads(text), "<round trip>")
    assert again == sc
    # and the motions evaluate the same
    t = np.linspace(0, sc.duration_s, 7)
    assert_allclose(again.target.motion.position_m(t), sc.target.motion.position_m(t))


def test_round_trip_waypoints_windows_and_shapes() -> None:
    d = _minimal()
    d["target"] = {"waypoints": [[0, 0, 0, 0], [10, 100, 0, 0], [20, 100, 50, 0]],
                   "known": True}
    d["obstacle"] = [
        {"id": "b", "shape": "box", "center": ["t", 0, "5"], "size_m": [1, 2, 3],
         "start_s": 5, "end_s": 50},
        {"id": "q", "shape": "superquadric", "center": [0, 0, 0], "size_m": [1, 2, 3],
         "exponents": [1, 1, 4], "known_motion": False},
        {"id": "w", "shape": "cone", "waypoints": [[0, 1, 2, 0], [5, 6, 2, 0]],
         "radius_m": 5, "height_m": 9},
    ]
    sc = scenario_from_dict(d)
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(sc))) == sc
    assert sc.obstacles[0].active(5) and not sc.obstacles[0].active(4.9)
    assert not sc.obstacles[0].active(50)
    assert not sc.obstacles[0].is_static and sc.obstacles[1].is_static
    assert sc.obstacles[1].known_motion is False


def test_round_trip_awkward_strings() -> None:
    d = _minimal()
    d["scenario"]["name"] = 'quote " back\\ tab\t del\x7f é ✓'
    d["uav"][0]["id"] = "a\nb"
    sc = scenario_from_dict(d)
    assert scenario_from_dict(tomllib.loads(scenario_to_toml(sc))) == sc


def test_waypoint_motion() -> None:
    d = _minimal()
    d["target"] = {"waypoints": [[10, 0, 0, 0], [20, 100, 0, 0], [30, 100, 50, 10]]}
    m = scenario_from_dict(d).target.motion
    assert_allclose(m.position_m(np.array([0, 15, 25, 99])),
                    [[0, 0, 0], [50, 0, 0], [100, 25, 5], [100, 50, 10]])
    assert_allclose(m.velocity_mps(np.array([0, 15, 25, 99])),
                    [[0, 0, 0], [10, 0, 0], [0, 5, 1], [0, 0, 0]])


def test_expression_velocity_is_exact() -> None:
    sc = load_scenario(PAPER_63)
    cone = sc.obstacles[0].motion
    t = np.array([0.0, 7.0, 100.0])
    assert_allclose(cone.velocity_mps(t),
                    np.stack([np.full(3, -10.0), 15 * np.cos(0.05 * t), np.zeros(3)], -1))


# --- errors: (mutation of the minimal document, expected path, fragment of reason) ------

def _set(path: list, value):
    def mutate(d: dict) -> None:
        node = d
        for key in path[:-1]:
            node = node.setdefault(key, {}) if isinstance(key, str) else node[key]
        node[path[-1]] = value
    return mutate


def _del(path: list):
    def mutate(d: dict) -> None:
        node = d
        for key in path[:-1]:
            node = node[key]
        del node[path[-1]]
    return mutate


OBST = {"id": "s", "shape": "sphere", "center": [5000, 0, 0], "radius_m": 10}

ERRORS = [
    (_set(["bogus"], 1), "bogus", "unknown key"),
    (_set(["limits", "v_maxx_mps"], 1), "limits.v_maxx_mps", "unknown key"),
    (_del(["scenario", "name"]), "scenario.name", "required"),
    (_del(["scenario"]), "scenario", "required"),
    (_del(["target"]), "target", "required"),
    (_del(["uav"]), "uav", "required"),
    (_del(["uav", 0, "start"]), "uav[0].start", "required"),
    (_set(["uav", 1, "start"], [0, 0]), "uav[1].start", "3 numbers"),
    (_set(["uav", 1, "start"], [0, "x", 0]), "uav[1].start[1]", "number"),
    (_set(["uav", 2, "id"], "a"), "uav[2].id", "duplicate"),
    (_set(["scenario", "dt_s"], 0), "scenario.dt_s", "> 0"),
    (_set(["scenario", "duration_s"], "long"), "scenario.duration_s", "number"),
    (_set(["limits", "v_min_mps"], 80), "limits.v_min_mps", "v_min 80 > v_max 70"),
    (_set(["limits", "omega_max_dps"], True), "limits.omega_max_dps", "number"),
    (_set(["tracking", "standoff_radius_m"], -5), "tracking.standoff_radius_m", "> 0"),
    (_set(["tracking", "guidance"], "pn"), "tracking.guidance", "one of"),
    (_set(["avoidance", "method"], "apf"), "avoidance.method", "one of"),
    (_set(["avoidance", "rho_range"], [5, 1]), "avoidance.rho_range", "lo 5 > hi 1"),
    (_set(["rolling", "horizon"], 2.5), "rolling.horizon", "integer"),
    (_set(["rolling", "enabled"], "yes"), "rolling.enabled", "true or false"),
    (_set(["estimation", "model"], "ca"), "estimation.model", "one of"),
    (_set(["sensing", "noise_m"], -1), "sensing.noise_m", "≥ 0"),
    (_set(["target", "position"], ["__import__('os')", "0", "0"]), "target.position[0]",
     "unexpected '__import__' at column 1"),
    (_set(["target", "position"], ["sqrt(t - 5)", "0", "0"]), "target.position",
     "not finite at t = 0"),
    (_set(["target", "waypoints"], [[0, 0, 0, 0]]), "target.waypoints", "either"),
    (_set(["target"], {"waypoints": [[0, 0, 0, 0], [5, 1, 1, 1], [5, 2, 2, 2]]}),
     "target.waypoints[2]", "times must increase"),
    (_set(["target"], {"waypoints": [[0, 0, 0]]}), "target.waypoints[0]", "4 numbers"),
    (_set(["target"], {"position": [0, 0, 0], "known": 1}), "target.known", "true or false"),
    (_set(["obstacle"], [OBST, {**OBST, "radius_m": -1, "id": "t"}]), "obstacle[1].radius_m",
     "> 0"),
    (_set(["obstacle"], [OBST, OBST]), "obstacle[1].id", "duplicate"),
    (_set(["obstacle"], [{**OBST, "shape": "torus"}]), "obstacle[0].shape", "one of"),
    (_set(["obstacle"], [{**OBST, "base": [0, 0, 0]}]), "obstacle[0].base", "not a key"),
    (_set(["obstacle"], [{k: v for k, v in OBST.items() if k != "radius_m"}]),
     "obstacle[0].radius_m", "required"),
    (_set(["obstacle"], [{**OBST, "start_s": 10, "end_s": 5}]), "obstacle[0].end_s", "after"),
    (_set(["obstacle"], [{"id": "c", "shape": "cylinder", "base": [0, 0, 0],
                          "radius_m": 1}]), "obstacle[0].height_m", "required"),
    (_set(["obstacles_random"], {"count": 3, "seed": 1, "region": [[0, 0], [-1, 5]],
                                 "radius_m": [1, 2], "height_m": [1, 2]}),
     "obstacles_random.region", "xmin < xmax"),
    (_set(["obstacles_random"], {"count": 3, "seed": 1, "region": [[0, 0], [1, 5]],
                                 "radius_m": [3, 2], "height_m": [1, 2]}),
     "obstacles_random.radius_m", "lo 3 > hi 2"),
    (_set(["obstacles_random"], {"count": 2, "seed": 1, "region": [[-10, -10], [10, 10]],
                                 "radius_m": [50, 60], "height_m": [2000, 2500]}),
     "obstacles_random", "could not place"),
]


@pytest.mark.parametrize(("mutate", "path", "fragment"), ERRORS,
                         ids=[e[1] + ":" + e[2] for e in ERRORS])
def test_errors_name_file_path_reason(mutate, path: str, fragment: str) -> None:
    d = _minimal()
    mutate(d)
    with pytest.raises(ScenarioError) as info:
        scenario_from_dict(d, "mission.toml")
    err = info.value
    assert (err.file, err.path) == ("mission.toml", path)
    assert fragment in err.reason
    assert str(err).startswith(f"mission.toml: {path}: ")


def test_an_error_survives_pickling_with_its_fields() -> None:
    """A scenario error raised in a worker process (scripts/sweep_*.py) reaches the
    parent whole, not as a TypeError of the pool."""
    import pickle

    from companion.errors import ConfigError

    for cls in (ScenarioError, ConfigError):
        err = pickle.loads(pickle.dumps(cls("mission.toml", "avoidance.rho", "must be > 0")))
        assert type(err) is cls and str(err) == "mission.toml: avoidance.rho: must be > 0"
        assert (err.file, err.path, err.reason) == ("mission.toml", "avoidance.rho",
                                                    "must be > 0")


def test_file_errors(tmp_path: Path) -> None:
    bad = tmp_path / "bad.toml"
    bad.write_text("[scenario\nname=1")
    with pytest.raises(ScenarioError, match="not valid TOML") as info:
        load_scenario(bad)
    assert info.value.file == str(bad)
    with pytest.raises(ScenarioError, match="cannot read"):
        load_scenario(tmp_path / "missing.toml")


# --- overrides --------------------------------------------------------------------------

def test_parse_override_values() -> None:
    assert parse_override("rolling.horizon=3") == ("rolling.horizon", 3)
    assert parse_override("uav[1].start=[0,0,900]") == ("uav[1].start", [0, 0, 900])
    assert parse_override("avoidance.method=ifds") == ("avoidance.method", "ifds")
    assert parse_override('scenario.name="x y"') == ("scenario.name", "x y")
    assert parse_override("rolling.enabled=false") == ("rolling.enabled", False)


def test_overrides_apply() -> None:
    sc = load_scenario(PAPER_63, {"rolling.horizon": "3", "uav[1].start": "[0, 0, 900]",
                                  "avoidance.method": "ifds", "limits.v0_mps": 45,
                                  "obstacle[2].radius_m": "800",
                                  "scenario.origin.alt_m": "500"})
    assert sc.rolling.horizon == 3 and sc.uavs[1].start_m == (0.0, 0.0, 900.0)
    assert sc.avoidance.method == "ifds" and sc.limits.v0_mps == 45.0
    assert sc.obstacles[2].radius_m == 800.0 and sc.origin.alt_m == 500.0


def test_override_creates_missing_section(tmp_path: Path) -> None:
    f = tmp_path / "m.toml"
    f.write_text('[scenario]\nname = "m"\nduration_s = 100\n'
                 '[[uav]]\nid = "a"\nstart = [0, 0, 1000]\n'
                 '[target]\nposition = [0, 0, 0]\n')
    sc = load_scenario(f, {"limits.v_max_mps": "80"})
    assert sc.limits == Limits(v_max_mps=80.0)


def test_overrides_leave_input_untouched() -> None:
    from companion.scenario.overrides import apply_overrides

    doc = _minimal()
    out = apply_overrides(doc, {"uav[0].start": "[1, 2, 3]", "rolling.horizon": "2"})
    assert doc == MINIMAL and out["uav"][0]["start"] == [1, 2, 3]


@pytest.mark.parametrize(("override", "fragment"), [
    ("rolling.horizn=3", "unknown key 'horizn'"),
    ("bogus=1", "unknown key 'bogus'"),
    ("uav[7].start=[0,0,0]", "uav[7] does not exist"),
    ("rolling[0].horizon=1", "not an array"),
    ("limits.v0_mps.x=1", "unknown key 'x'"),
    ("uav[0].start[1]=3", "not an array of tables"),
])
def test_bad_overrides(override: str, fragment: str) -> None:
    path, value = override.split("=", 1)
    with pytest.raises(ScenarioError) as info:
        load_scenario(PAPER_63, {path: value})
    assert info.value.file == "<override>" and info.value.path == path
    assert fragment in info.value.reason


def test_bad_override_syntax() -> None:
    with pytest.raises(ScenarioError) as info:
        parse_override("rolling.horizon")
    assert info.value.file == "<override>"
    with pytest.raises(ScenarioError, match="unknown key 'horizn'"):
        parse_override("rolling.horizn=4")


def test_override_value_is_validated() -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(PAPER_63, {"tracking.standoff_radius_m": "-1"})
    assert info.value.path == "tracking.standoff_radius_m"


# --- the speed-keeping option (docs/scenario-extensions.md) ------------------------------

def test_speed_keep_keys_default_off_and_reach_the_planner() -> None:
    from companion.planner.params import PlannerParams

    off = load_scenario(PAPER_63)
    assert not off.avoidance.speed_keep and not off.avoidance.speed_keep_turn_cap
    assert PlannerParams.from_scenario(off).speed_keep_band is None
    on = load_scenario(PAPER_63, {"avoidance.speed_keep": "true",
                                  "avoidance.speed_keep_band": "0.1",
                                  "avoidance.speed_keep_turn_cap": "true"})
    pp = PlannerParams.from_scenario(on)
    assert pp.speed_keep_band == 0.1 and pp.speed_keep_turn_cap is True
    # a band given while the option is off stays off
    band_only = load_scenario(PAPER_63, {"avoidance.speed_keep_band": "0.2"})
    assert PlannerParams.from_scenario(band_only).speed_keep_band is None
    again = scenario_from_dict(tomllib.loads(scenario_to_toml(on)))
    assert again.avoidance == on.avoidance


@pytest.mark.parametrize(("override", "fragment"), [
    ("avoidance.speed_keep=1", "must be true or false"),
    ("avoidance.speed_keep_band=-0.1", "must be ≥ 0"),
    ("avoidance.speed_keep_band=\"wide\"", "must be a number"),
])
def test_bad_speed_keep_values(override: str, fragment: str) -> None:
    path, value = override.split("=", 1)
    with pytest.raises(ScenarioError) as info:
        load_scenario(PAPER_63, {path: value})
    assert info.value.path == path and fragment in info.value.reason


# --- the approach-weighted hand-over (docs/scenario-extensions.md) ----------------------

def test_approach_floor_key_defaults_off_and_reaches_the_planner() -> None:
    from companion.planner.params import PlannerParams

    off = load_scenario(PAPER_63)
    assert off.avoidance.approach_floor == 1.0
    assert PlannerParams.from_scenario(off).approach_floor == 1.0
    on = load_scenario(PAPER_63, {"avoidance.approach_floor": "0.25"})
    assert PlannerParams.from_scenario(on).approach_floor == 0.25
    again = scenario_from_dict(tomllib.loads(scenario_to_toml(on)))
    assert again.avoidance == on.avoidance


@pytest.mark.parametrize(("value", "fragment"), [
    ("0", "must be > 0"), ("-0.5", "must be > 0"), ("1.5", "must be ≤ 1"),
    ("\"half\"", "must be a number"), ("true", "must be a number"),
])
def test_bad_approach_floor_values(value: str, fragment: str) -> None:
    with pytest.raises(ScenarioError) as info:
        load_scenario(PAPER_63, {"avoidance.approach_floor": value})
    assert info.value.path == "avoidance.approach_floor" and fragment in info.value.reason


def test_brief_velocity_must_be_a_boolean() -> None:
    d = _minimal()
    d["estimation"] = {"brief_velocity": "yes"}
    with pytest.raises(ScenarioError, match=r"estimation\.brief_velocity: must be true or false"):
        scenario_from_dict(d)
    d["estimation"] = {"brief_velocity": True}
    assert scenario_from_dict(d).estimation.brief_velocity is True
