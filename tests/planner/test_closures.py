"""Creases closed after the escape guard refused them (companion/planner/closures.py,
`avoidance.close_creases`): what is closed, what the guidance then sees, and that the
guard keeps judging the true shapes."""

from __future__ import annotations

import math

import numpy as np

from companion.planner.closures import CreaseClosures
from companion.planner.merge import models_overlap
from companion.planner.obstacles import ObstacleState
from companion.planner.params import PlannerParams
from companion.planner.planner import Planner, TeamSnapshot
from companion.scenario import scenario_from_dict
from companion.scenario.checks import check_scenario
from companion.sim import crease_closures

EXP, BUF = 1.12, 60.0


def _cyl(i: str, x: float, y: float, r: float = 300.0, v: tuple = (0.0, 0.0, 0.0)
         ) -> ObstacleState:
    return ObstacleState(id=i, shape="cylinder", reference_m=[x, y, 0.0], velocity_mps=v,
                         radius_m=r, height_m=2000.0)


# a and b overlap (gap 100 m < their models' reach); c is far from both
A, B, C = _cyl("a", 1200.0, 350.0, 300.0), _cyl("b", 1200.0, -300.0, 250.0), _cyl("c", 5000.0, 0.0)
AT_CREASE = np.array([[700.0, 20.0, 900.0]])


def test_the_pair_is_a_crease_and_the_far_one_is_not() -> None:
    assert models_overlap(A, B, EXP, BUF)
    assert not models_overlap(A, C, EXP, BUF)


def test_nothing_is_closed_until_the_guard_refuses_at_a_crease() -> None:
    cl = CreaseClosures(EXP, BUF)
    states = (A, B, C)
    assert cl.view(states) is states
    assert not cl.note(states, AT_CREASE, np.array([False]))           # not guarded
    assert not cl.note(states, np.array([[5000.0, -600.0, 900.0]]), np.array([True]))  # lone
    assert not cl.note(states, np.array([[-3000.0, 0.0, 900.0]]), np.array([True]))  # far
    assert cl.groups == () and cl.view(states) is states


def test_a_refusal_at_the_crease_closes_it_for_the_guidance_only() -> None:
    cl = CreaseClosures(EXP, BUF)
    states = (A, B, C)
    assert cl.note(states, AT_CREASE, np.array([True]))
    assert cl.groups == (frozenset({"a", "b"}),)
    seen = cl.view(states)
    assert [s.id for s in seen] == ["c", "a+b"]
    merged = seen[1]
    # the merged model encloses both true discs
    for s in (A, B):
        d = np.hypot(*(s.reference_m[:2] - merged.reference_m[:2]))
        assert d + s.radius_m <= merged.radius_m + 1e-6
    assert not cl.note(states, AT_CREASE, np.array([True]))            # already closed
    assert cl.view(states)[1] is merged                                # built once


def test_a_third_overlapping_cylinder_joins_the_closed_group() -> None:
    d = _cyl("d", 1200.0, -850.0, 200.0)                               # overlaps b
    assert models_overlap(B, d, EXP, BUF)
    cl = CreaseClosures(EXP, BUF)
    states = (A, B, C, d)
    cl.note(states, AT_CREASE, np.array([True]))
    assert cl.note(states, np.array([[800.0, -620.0, 900.0]]), np.array([True]))
    assert cl.groups == (frozenset({"a", "b", "d"}),)
    assert [s.id for s in cl.view(states)] == ["c", "a+b+d"]


def test_moving_cylinders_and_absent_members_are_never_merged() -> None:
    cl = CreaseClosures(EXP, BUF)
    moving = _cyl("b", 1200.0, -300.0, 250.0, v=(5.0, 0.0, 0.0))
    assert not cl.note((A, moving), AT_CREASE, np.array([True]))
    cl.note((A, B), AT_CREASE, np.array([True]))
    assert cl.view((A, C)) == (A, C)                                   # b not active


def test_the_planner_guards_the_shapes_it_is_given_not_the_guidance_view() -> None:
    """guard_obstacles: the guidance sees nothing, the guard a wall just ahead."""
    pp = PlannerParams(n_uavs=1, escape_guard=True)
    wall = _cyl("wall", 400.0, 0.0, 250.0)
    snap = TeamSnapshot(t_s=0.0, positions_m=[[0.0, 0.0, 900.0]],
                        velocities_mps=[[40.0, 0.0, 0.0]],
                        target_position_m=[6000.0, 0.0, 0.0], target_velocity_mps=[0, 0, 0])
    plain = Planner(pp).step(snap, 0.5)
    guarded = Planner(pp).step(snap, 0.5, guard_obstacles=(wall,))
    assert not plain.info.get("escape_guard", np.zeros(1, bool)).any()
    assert guarded.info["escape_guard"][0]
    assert not np.allclose(plain.velocity_mps, guarded.velocity_mps)
    assert math.isfinite(float(guarded.velocity_mps.sum()))


def _data(**avoidance) -> dict:
    return {"scenario": {"name": "t", "duration_s": 10.0},
            "uav": [{"id": "uav1", "start": [0.0, 0.0, 800.0]}],
            "target": {"position": [5000.0, 0.0, 0.0]},
            "avoidance": avoidance}


def test_the_option_needs_the_escape_guard() -> None:
    """On by default with the guard; off with it when the guard is switched off (the
    paper's planner in one key); asked for explicitly without the guard it does nothing,
    and the checks say so (a written-out scenario.toml still runs with the guard off)."""
    inert = scenario_from_dict(_data(close_creases=True, escape_guard=False))
    assert crease_closures(inert) is None
    found = [f for f in check_scenario(inert) if f.path == "avoidance.close_creases"]
    assert [f.level for f in found] == ["warning"] and "escape_guard" in found[0].message
    assert crease_closures(scenario_from_dict(_data())) is not None
    default = scenario_from_dict(_data()).avoidance
    assert default.close_creases and default.escape_guard
    paper = scenario_from_dict(_data(escape_guard=False)).avoidance
    assert not paper.close_creases and not paper.escape_guard
    alone = scenario_from_dict(_data(close_creases=False)).avoidance
    assert alone.escape_guard and not alone.close_creases

