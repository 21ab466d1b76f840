"""Level θ on obstacles no UAV can pass over or under (companion/planner/rolling_level.py):
which obstacles span the altitude band, the level tangents' search coordinates, and the
rolling search keeping θ level on such an obstacle and free on the others; on 6.4 the
threat is passed without the dive it took before (docs/rolling.md, "Level θ on
full-height obstacles")."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from companion.estimation.prediction import constant_velocity_prediction
from companion.planner.obstacles import ObstacleState
from companion.planner.params import PlannerParams
from companion.planner.planner import TeamSnapshot
from companion.planner.rolling import RollingConfig, RollingOptimizer
from companion.planner.rolling_level import level_z, snap_level, spans_band
from companion.scenario import load_scenario
from companion.table3 import run_horizon

PARAMS = PlannerParams(buffer_m=60.0)
SC64 = Path(__file__).resolve().parents[2] / "configs" / "scenarios" / "paper-6.4.toml"


def _cyl(base_z: float, height: float) -> ObstacleState:
    return ObstacleState("c", "cylinder", np.array([0.0, 0.0, base_z]), np.zeros(3),
                         radius_m=300.0, height_m=height)


def test_only_vertical_sided_obstacles_over_the_whole_band_span_it() -> None:
    assert spans_band(_cyl(0.0, 3000.0), 200.0, 3000.0)
    assert spans_band(_cyl(200.0, 2800.0), 200.0, 3000.0)
    assert not spans_band(_cyl(0.0, 2999.0), 200.0, 3000.0)       # a way over
    assert not spans_band(_cyl(201.0, 5000.0), 200.0, 3000.0)     # a way under
    box = ObstacleState("b", "box", np.array([0.0, 0.0, 1600.0]), np.zeros(3),
                        size_m=np.array([200.0, 200.0, 1400.0]))
    assert spans_band(box, 200.0, 3000.0)
    assert not spans_band(replace(box, size_m=np.array([200.0, 200.0, 1000.0])), 200.0,
                          3000.0)
    sphere = ObstacleState("s", "sphere", np.array([0.0, 0.0, 1600.0]), np.zeros(3),
                           radius_m=5000.0)
    assert not spans_band(sphere, 200.0, 3000.0)                  # not vertical-sided


def test_the_level_tangents_are_those_in_the_theta_range() -> None:
    assert np.allclose(level_z(-math.pi, math.pi), [0.0, 0.5, 1.0])
    assert np.allclose(level_z(0.0, math.pi), [0.0, 1.0])
    assert np.allclose(level_z(-1.0, 1.0), [0.5])
    assert level_z(0.2, 1.0).size == 0
    assert np.allclose(snap_level(np.array([0.1, 0.3, 0.7, 0.95]), level_z(-math.pi, math.pi)),
                       [0.0, 0.5, 0.5, 1.0])
    z = np.array([0.3, 0.6])
    assert np.array_equal(snap_level(z, np.zeros(0)), z)


def _close_snapshot() -> TeamSnapshot:
    """Three UAVs flying at a full-height cylinder threat 600 m ahead, a sphere beside."""
    obs = (ObstacleState("threat", "cylinder", np.array([1500.0, 900.0, 0.0]),
                         np.array([15.0, -15.0, 0.0]), radius_m=500.0, height_m=3000.0),
           ObstacleState("sphere", "sphere", np.array([900.0, -300.0, 1000.0]), np.zeros(3),
                         radius_m=300.0))
    pos = np.array([[900.0, 900.0, 1200.0], [900.0, 1150.0, 1000.0], [900.0, 1400.0, 800.0]])
    return TeamSnapshot(t_s=0.0, positions_m=pos, velocities_mps=np.array([[50.0, 0, 0]] * 3),
                        target_position_m=np.array([3000.0, 0.0, 0.0]),
                        target_velocity_mps=np.array([0.0, 20.0, 0.0]), obstacles=obs)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_search_keeps_theta_level_on_a_full_height_threat_only(seed: int) -> None:
    snap = _close_snapshot()
    pred = constant_velocity_prediction(snap, 5, 1.0)
    thetas = {}
    for level in (True, False):
        opt = RollingOptimizer(PARAMS, RollingConfig(horizon=5, seed=seed,
                                                     level_full_height=level))
        for _ in range(3):
            _, _, theta = opt.settings(snap, pred, 1.0)
        thetas[level] = theta[:, 0]                                   # the threat's
    level_theta = np.abs(np.sin(thetas[True]))
    assert np.all(level_theta < 1e-9), thetas[True]
    assert np.abs(np.sin(thetas[False])).max() > 0.05, thetas[False]


@pytest.mark.slow
def test_the_64_threat_is_passed_without_a_dive() -> None:
    """6.4 at N = 5, search seed 0 (Table 3's main column, as `companion table3` flies
    it): with θ free on the threat (which reaches h_max) the search took uav2 down at
    −23.7° beside it, past the paper's −18.8°; kept level, uav2's γ stays within the
    paper's row [−18.8°, 17.2°] and the run is as feasible."""
    sc = load_scenario(SC64)
    got = {}
    for level in (True, False):
        res = run_horizon(sc, 5, None, seed=0, rolling={"level_full_height": level})
        got[level] = (res["metrics"]["uav"]["uav2"]["gamma_deg"], res["metrics"]["feasible"])
    assert got[False][0][0] < -18.8, got
    assert -18.8 <= got[True][0][0] and got[True][0][1] <= 17.2, got
    assert got[True][1], got
