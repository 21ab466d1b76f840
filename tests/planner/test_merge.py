"""Overlapping static cylinders as one model (companion/planner/merge.py, the option
`avoidance.merge_overlaps`)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from companion.errors import ScenarioError
from companion.planner.merge import merge_overlapping, merged_cylinder, models_overlap
from companion.planner.obstacles import ObstacleState
from companion.scenario import scenario_from_dict
from companion.sim import _obstacle_states, guidance_obstacles

EXP, BUF = 1.12, 60.0


def _cyl(i: str, x: float, y: float = 0.0, r: float = 300.0, h: float = 2000.0,
         z: float = 0.0, v: tuple = (0.0, 0.0, 0.0)) -> ObstacleState:
    return ObstacleState(id=i, shape="cylinder", reference_m=[x, y, z], velocity_mps=v,
                         radius_m=r, height_m=h)


def _contains(big: ObstacleState, s: ObstacleState) -> bool:
    """Every point of s's true disc and height span is inside big's."""
    d = float(np.hypot(*(s.reference_m[:2] - big.reference_m[:2])))
    z0, z1 = big.reference_m[2], big.reference_m[2] + big.height_m
    return (d + s.radius_m <= big.radius_m + 1e-6 and z0 <= s.reference_m[2] + 1e-9
            and s.reference_m[2] + s.height_m <= z1 + 1e-6)


def test_a_pair_whose_models_overlap_becomes_one_enclosing_cylinder() -> None:
    a, b, far = _cyl("a", 0.0), _cyl("b", 620.0, r=250.0, h=1200.0), _cyl("far", 5000.0)
    assert models_overlap(a, b, EXP, BUF) and not models_overlap(a, far, EXP, BUF)
    out = merge_overlapping((far, a, b), EXP, BUF)
    assert [s.id for s in out] == ["far", "a+b"]
    m = out[1]
    assert m.shape == "cylinder" and _contains(m, a) and _contains(m, b)
    assert m.radius_m == pytest.approx((620.0 + 300.0 + 250.0) / 2)   # exact for a pair


def test_nothing_to_merge_returns_the_states_unchanged() -> None:
    states = (_cyl("a", 0.0), _cyl("b", 2000.0),
              ObstacleState(id="s", shape="sphere", reference_m=[300, 0, 1000],
                            velocity_mps=[0, 0, 0], radius_m=400.0),
              _cyl("moving", 550.0, v=(5.0, 0.0, 0.0)))
    out = merge_overlapping(states, EXP, BUF)
    assert [s.id for s in out] == ["a", "b", "s", "moving"]
    assert all(x is y for x, y in zip(out, states, strict=True))


def test_a_chain_merges_transitively() -> None:
    chain = [_cyl(f"c{k}", 560.0 * k) for k in range(3)]
    out = merge_overlapping(chain, EXP, BUF)
    assert [s.id for s in out] == ["c0+c1+c2"]
    assert all(_contains(out[0], c) for c in chain)


@given(st.lists(st.tuples(st.floats(-800, 800), st.floats(-800, 800), st.floats(100, 500),
                          st.floats(0, 300), st.floats(500, 2500)), min_size=2, max_size=6))
def test_the_merged_cylinder_encloses_every_member(discs) -> None:
    members = [_cyl(f"m{k}", x, y, r, h, z) for k, (x, y, r, z, h) in enumerate(discs)]
    m = merged_cylinder(members)
    assert all(_contains(m, s) for s in members)


def _scenario(merge: bool) -> object:
    return scenario_from_dict({
        "scenario": {"name": "m", "duration_s": 10},
        "avoidance": {"buffer_m": BUF, "merge_overlaps": merge},
        "uav": [{"id": "u", "start": [0, 0, 1000]}],
        "target": {"position": [5000, 0, 0]},
        "obstacle": [{"id": "a", "shape": "cylinder", "base": [2000, 0, 0], "radius_m": 300,
                      "height_m": 2000},
                     {"id": "b", "shape": "cylinder", "base": [2000, 580, 0],
                      "radius_m": 300, "height_m": 2000}]})


def test_the_option_changes_what_the_planner_sees_not_the_scenario() -> None:
    off, on = _scenario(False), _scenario(True)
    true_off = _obstacle_states(off, 0.0, {}, None)[0]
    assert [s.id for s in guidance_obstacles(off, true_off)] == ["a", "b"]
    states, refs = _obstacle_states(on, 0.0, {}, None)
    assert [s.id for s in states] == ["a", "b"] and set(refs) == {"a", "b"}  # the guard's
    assert [s.id for s in guidance_obstacles(on, states)] == ["a+b"]         # the field's
    assert [o.id for o in on.obstacles] == ["a", "b"]          # clearance: the true shapes


def test_the_option_is_a_boolean_key() -> None:
    with pytest.raises(ScenarioError, match="avoidance.merge_overlaps"):
        scenario_from_dict({"scenario": {"name": "m", "duration_s": 10},
                            "avoidance": {"merge_overlaps": "yes"},
                            "uav": [{"id": "u", "start": [0, 0, 1000]}],
                            "target": {"position": [5000, 0, 0]}})
