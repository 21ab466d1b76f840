"""Pre-run feasibility checks, the seeded random field, and the shipped scenario files."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest

from companion.geometry import signed_distance_m
from companion.scenario import load_scenario, scenario_from_dict
from companion.scenario.checks import LGVF_NO_ROOT, check_scenario, lambda_bound

CONFIGS = sorted((Path(__file__).parents[2] / "configs" / "scenarios").glob("*.toml"))
BASE = {
    "scenario": {"name": "c", "duration_s": 100},
    "uav": [{"id": "a", "start": [0, 0, 1000]}, {"id": "b", "start": [0, 300, 1000]}],
    "target": {"position": [3000, 0, 0]},
}


def _findings(**changes) -> list:
    d = copy.deepcopy(BASE)
    for key, value in changes.items():
        section, _, name = key.partition("__")
        if name:
            d.setdefault(section, {})[name] = value
        else:
            d[section] = value
    return check_scenario(scenario_from_dict(d))


def _only(findings, level: str, path: str):
    hits = [f for f in findings if f.level == level and f.path == path]
    assert hits, findings
    return hits[0]


def test_clean_scenario_has_no_findings() -> None:
    assert _findings() == []


def test_lambda_bound_table_2() -> None:
    sc = scenario_from_dict(copy.deepcopy(BASE))
    assert lambda_bound(sc, 200, 3000) == pytest.approx(0.0165, abs=5e-5)
    # by hand: −tan(−30°)·500²/(3000² − 500²)
    assert lambda_bound(sc, 200, 3000) == pytest.approx(math.tan(math.radians(30)) * 2.5e5 / 8.75e6)


def test_height_gain_above_bound_warns() -> None:
    f = _only(_findings(tracking__height_gain=0.02), "warning", "tracking.height_gain")
    assert "section 3 feasibility" in f.message and "0.0165" in f.message


def test_radius_below_turn_radius_is_error() -> None:
    f = _only(_findings(tracking__standoff_radius_m=90), "error", "tracking.standoff_radius_m")
    assert "section 3 feasibility: R ≥ v0/ω_max" in f.message
    assert "95.5" in f.message    # 50 / (30° in rad)
    assert not [x for x in _findings(tracking__standoff_radius_m=96) if x.level == "error"]


def test_target_faster_than_v_max_is_error() -> None:
    f = _only(_findings(target={"position": ["75*t", "0", "0"]}), "error", "target")
    assert LGVF_NO_ROOT in f.message and "75.0" in f.message


def test_target_faster_than_v_min_warns() -> None:
    fs = _findings(target={"position": ["0", "35*t", "0"]})
    _only(fs, "warning", "target")
    assert not [x for x in fs if x.level == "error"]


def test_goal_guidance_skips_lgvf_conditions() -> None:
    fs = _findings(tracking__guidance="goal", tracking__standoff_radius_m=10,
                   target={"position": ["75*t", "0", "0"]})
    assert fs == []


def test_height_outside_band_is_error() -> None:
    _only(_findings(tracking__height_m=3500), "error", "tracking.height_m")
    # a target at 2700 m leaves only 300 m above it
    _only(_findings(target={"position": [3000, 0, 2700]}), "error", "tracking.height_m")


def test_start_inside_obstacle_is_error_and_buffer_warns() -> None:
    sphere = {"id": "s", "shape": "sphere", "center": [0, 0, 1000], "radius_m": 50}
    f = _only(_findings(obstacle=[sphere]), "error", "uav[0].start")
    assert "inside obstacle 's'" in f.message
    near = {**sphere, "center": [0, 0, 1120]}      # 70 m of clearance < buffer 100
    _only(_findings(obstacle=[near]), "warning", "uav[0].start")
    later = {**sphere, "start_s": 10}                # not there at t = 0
    assert _findings(obstacle=[later]) == []


def test_start_inside_true_cone_not_its_bounding_box() -> None:
    # (0,0,1000) is 1000 m above a cone base at (400, 0, 0) of radius 500, height 2000:
    # inside the bounding cylinder, but outside the true cone only when high enough.
    cone = {"id": "k", "shape": "cone", "base": [400, 0, 0], "radius_m": 500,
            "height_m": 2000}
    fs = _findings(obstacle=[cone])
    assert not [x for x in fs if x.level == "error" and x.path == "uav[0].start"]
    _only(_findings(obstacle=[{**cone, "base": [100, 0, 0]}]), "error", "uav[0].start")


def test_fast_obstacle_warns() -> None:
    fast = {"id": "f", "shape": "sphere", "center": ["5000 + 55*t", "0", "500"],
            "radius_m": 50}
    f = _only(_findings(obstacle=[fast]), "warning", "obstacle[0]")
    assert "section 4.1" in f.message and "55.0" in f.message
    slow = {**fast, "center": ["5000 + 45*t", "0", "500"]}
    assert _findings(obstacle=[slow]) == []
    gone = {**fast, "end_s": 0.5, "center": ["5000 + 55*max(0, t - 1)", "0", "500"]}
    assert _findings(obstacle=[gone]) == []


def test_start_altitude_and_spacing_warn() -> None:
    fs = _findings(uav=[{"id": "a", "start": [0, 0, 100]}, {"id": "b", "start": [0, 50, 100]}])
    assert {f.path for f in fs if f.level == "warning"} >= {"uav[0].start", "uav[1].start"}
    assert any("d_safe" in f.message for f in fs)


# --- random field ------------------------------------------------------------------------

FIELD = {"count": 12, "seed": 7, "region": [[-2000, -2000], [2000, 2000]],
         "radius_m": [200, 500], "height_m": [800, 2500]}


def test_random_field_is_reproducible_and_seeded() -> None:
    a = scenario_from_dict({**copy.deepcopy(BASE), "obstacles_random": dict(FIELD)})
    b = scenario_from_dict({**copy.deepcopy(BASE), "obstacles_random": dict(FIELD)})
    c = scenario_from_dict({**copy.deepcopy(BASE), "obstacles_random": {**FIELD, "seed": 8}})
    assert a.obstacles == b.obstacles and a.obstacles != c.obstacles
    assert [o.id for o in a.obstacles] == [f"random{i}" for i in range(1, 13)]
    for o in a.obstacles:
        x, y, z = o.motion.source
        assert -2000 <= x <= 2000 and -2000 <= y <= 2000 and z == 0
        assert 200 <= o.radius_m <= 500 and 800 <= o.height_m <= 2500
        assert o.shape == "cylinder" and o.is_static


def test_random_field_stream_is_stable() -> None:
    # The first cylinder is the first four uniforms of default_rng(seed): the documented
    # recipe, so another machine (or a reader) can reproduce the field.
    u = np.random.default_rng(7).uniform(size=4)
    sc = scenario_from_dict({**copy.deepcopy(BASE), "uav": [{"id": "a",
                             "start": [9000, 9000, 1000]}], "obstacles_random": dict(FIELD)})
    first = sc.obstacles[0]
    assert first.motion.source[:2] == pytest.approx((-2000 + 4000 * u[0], -2000 + 4000 * u[1]))
    assert first.radius_m == pytest.approx(200 + 300 * u[2])


def test_random_field_keeps_clear_of_starts() -> None:
    sc = scenario_from_dict({**copy.deepcopy(BASE), "obstacles_random": dict(FIELD)})
    starts = np.array([u.start_m for u in sc.uavs])
    for o in sc.obstacles:
        d = signed_distance_m(o, np.array(o.motion.source), starts)
        assert np.all(d >= sc.avoidance.buffer_m)


# --- shipped files -------------------------------------------------------------------

@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_config_loads_and_passes_checks(path: Path) -> None:
    sc = load_scenario(path)
    errors = [f for f in check_scenario(sc) if f.level == "error"]
    assert errors == []


def test_expected_configs_present() -> None:
    names = {p.stem for p in CONFIGS}
    assert names >= {"paper-6.1", "paper-6.1-vt0", "paper-6.1-vt5", "paper-6.1-vt10",
                     "paper-6.1-vt20", "paper-6.2-sphere", "paper-6.2-trap", "paper-6.3",
                     "paper-6.4"}


def test_paper_61_target_speed_is_20() -> None:
    sc = load_scenario(next(p for p in CONFIGS if p.stem == "paper-6.1"))
    t = np.linspace(0, 300, 3001)
    v = sc.target.motion.velocity_mps(t)
    assert np.allclose(np.hypot(v[:, 0], v[:, 1]), 20.0, atol=1e-9)
    assert sc.target.motion.position_m(0.0) == pytest.approx([1000, 0, 0])
    # an S: the heading turns left, then right
    heading = np.unwrap(np.arctan2(v[:, 1], v[:, 0]))
    assert heading[1500] - heading[0] == pytest.approx(math.pi / 2, abs=1e-2)
    assert heading[-2] - heading[1500] == pytest.approx(-math.pi / 2, abs=1e-2)


def test_paper_64_matches_paper() -> None:
    sc = load_scenario(next(p for p in CONFIGS if p.stem == "paper-6.4"))
    assert [u.start_m for u in sc.uavs] == [(0, 0, 1200), (0, 250, 1000), (0, 500, 800)]
    assert sc.avoidance.buffer_m == 60 and sc.duration_s == 400
    threat = sc.obstacles[0]
    assert threat.radius_m == 500
    assert threat.motion.position_m(10.0) == pytest.approx(
        [2100 + 150, 2300 - 150 + 200 * math.sin(1.0), 0])
    assert sc.target.motion.position_m(100.0) == pytest.approx(
        [5000 * math.cos(0.4), 5000 * math.sin(0.4), 0])
    assert sum(o.id.startswith("random") for o in sc.obstacles) == 8


def _cyl(i: str, x: float, r: float = 300.0) -> dict:
    return {"id": i, "shape": "cylinder", "base": [x, 2000, 0], "radius_m": r,
            "height_m": 2000}


@pytest.mark.parametrize("gap_m, warns", [(-50.0, True), (60.0, True), (600.0, False)])
def test_obstacles_whose_models_overlap_are_a_warning(gap_m: float, warns: bool) -> None:
    """Two cylinders of radius 300 m: crossing, 60 m apart (the buffered models, each
    grown by ≥ buffer 100 m, intersect), 600 m apart (clear)."""
    found = _findings(obstacle=[_cyl("left", 1000.0), _cyl("right", 1600.0 + gap_m)])
    hits = [f for f in found if f.path == "obstacles"]
    assert bool(hits) == warns, found
    if warns:
        assert hits[0].level == "warning"
        assert "'left' and 'right'" in hits[0].message and "crease" in hits[0].message


def test_a_moving_obstacle_is_not_an_overlap_pair() -> None:
    moving = dict(_cyl("right", 1550.0), base=["1550 + 5*t", 2000, 0])
    assert not [f for f in _findings(obstacle=[_cyl("left", 1000.0), moving])
                if f.path == "obstacles"]


def test_the_shipped_6_4_field_has_overlapping_models() -> None:
    """What the warning tells a user of paper-6.4 (the ψ̇ spike's pair, docs/rolling.md)."""
    from companion.scenario.checks import overlapping_models

    sc = load_scenario(Path(__file__).parents[2] / "configs" / "scenarios" / "paper-6.4.toml")
    assert ("random4", "random7") in overlapping_models(sc)
