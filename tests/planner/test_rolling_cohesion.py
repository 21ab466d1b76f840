"""Same-side cohesion of the rolling search (companion.planner.rolling_cohesion): the
spacing look-ahead beyond the horizon, the abeam pass separation, the cost's blame, and
the team cases where two members used to split round one obstacle beyond d_inf."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

from companion.estimation.prediction import constant_velocity_prediction
from companion.metrics import run_metrics
from companion.planner.obstacles import ObstacleState, build_field
from companion.planner.params import PlannerParams
from companion.planner.planner import TeamSnapshot
from companion.planner.rolling import (
    RollingConfig,
    RollingOptimizer,
    make_settings_fn,
    scenario_config,
)
from companion.planner.rolling_cohesion import (
    cohesion_cost,
    cohesion_term,
    lookahead_separation,
    pass_separation,
    shared_theta,
)
from companion.sim import simulate

ROOT = Path(__file__).resolve().parents[2]
IU, JU = np.array([0]), np.array([1])


def test_lookahead_extrapolates_the_opening_rate_of_each_pair():
    """A pair 1000 m apart opening at 30 m/s is 1600 m apart 20 s on; one closing at
    30 m/s 400 m; a pair moving side by side stays at its spacing."""
    pos = np.array([[[0.0, 0.0, 1000.0], [1000.0, 0.0, 1000.0]]] * 3)
    vel = np.array([[[50.0, 0.0, 0.0], [80.0, 0.0, 0.0]],
                    [[50.0, 0.0, 0.0], [20.0, 0.0, 0.0]],
                    [[0.0, 50.0, 0.0], [0.0, 50.0, 0.0]]])
    got = lookahead_separation(pos, vel, IU, JU, 20.0)[:, 0]
    np.testing.assert_allclose(got, [1600.0, 400.0, 1000.0])
    # capped (the width of the obstacle the pair shares): the opening at most 250 m
    capped = lookahead_separation(pos, vel, IU, JU, 20.0, np.array([250.0]))[:, 0]
    np.testing.assert_allclose(capped, [1250.0, 400.0, 1000.0])


def test_pass_separation_sees_opposite_sides_of_an_obstacle():
    """Two UAVs flying north abreast towards a sphere (R 1000 m, buffered model larger):
    300 m apart on one side they pass 300 m apart; 300 m apart but astride the centre
    line, each is pushed out to the model, so they pass at least its diameter apart."""
    sphere = ObstacleState("s", "sphere", np.array([0.0, 2000.0, 1000.0]), np.zeros(3),
                           radius_m=1000.0)
    field = build_field([sphere], 1.12, 100.0)
    vel = np.array([[[0.0, 50.0, 0.0], [0.0, 50.0, 0.0]]] * 2)
    pos = np.array([[[1500.0, 0.0, 1000.0], [1800.0, 0.0, 1000.0]],
                    [[-150.0, 0.0, 1000.0], [150.0, 0.0, 1000.0]]])
    sep = pass_separation(pos, vel, field, field.center_m, np.ones((1, 1), bool), IU, JU)
    assert sep[0, 0] == pytest.approx(300.0)
    assert sep[1, 0] >= 2.0 * 1000.0
    none = pass_separation(pos, vel, field, field.center_m, np.zeros((1, 1), bool), IU, JU)
    assert not none.any()


def test_cohesion_cost_blames_the_follower_and_only_beyond_the_threshold():
    sep = np.array([[1700.0, 2200.0, 1000.0]])          # pairs (0,1), (0,2), (1,2)
    iu, ju = np.triu_indices(3, 1)
    c = cohesion_cost(sep, ju, 3, 2000.0, 0.9, 100.0)
    assert c.shape == (1, 3)
    assert c[0, 0] == 0.0 and c[0, 1] == 0.0          # leader never blamed; 1700 < 1800
    assert c[0, 2] == pytest.approx(100.0 * 400.0 / 2000.0)


def _paper_scenarios():
    spec = importlib.util.spec_from_file_location(
        "paper_scenarios_cohesion", ROOT / "tests" / "test_paper_scenarios.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


# (team size, rolling seed, generated start set or None = the test's starts): the runs
# that split round one obstacle beyond d_inf (or under d_safe) before the cohesion term
# (guard: the scenario's default, the escape guard on; False: the paper's planner)
SPLITS = [pytest.param(3, 2, None, True), pytest.param(4, 3, 4, True),
          pytest.param(4, 0, 2, True),
          pytest.param(4, 0, 2, False, id="4-0-2-paper"), pytest.param(6, 0, 2, True),
          pytest.param(4, 3, 5, True)]


@pytest.mark.slow
@pytest.mark.parametrize("n_uavs,seed,start_set,guard", SPLITS)
def test_63_team_keeps_together_round_the_obstacles(n_uavs, seed, start_set, guard):
    """6.3 with the rolling search: every pair within [d_safe, d_inf] and the buffer kept;
    with the cohesion term off (w_cohesion = 0) these runs broke the spacing."""
    sc = _paper_scenarios().team_scenario(n_uavs, True, start_set)
    if not guard:
        sc = dataclasses.replace(sc, avoidance=dataclasses.replace(
            sc.avoidance, escape_guard=False, close_creases=False))
    cfg = scenario_config(sc, seed=seed)
    m = run_metrics(simulate(sc, settings_fn=make_settings_fn(sc, config=cfg)))
    bad = [v for u in m["uav"].values() for v in u["violations"]]
    assert not m["spacing_violations"], m["spacing_violations"]
    assert not bad, bad
    assert m["feasible"]


def test_cohesion_term_is_zero_for_pairs_that_share_no_obstacle():
    """Pairs opening fast but with no obstacle in common pay nothing (the term is about
    splitting round an obstacle, not about the spacing in general)."""
    rng = np.random.default_rng(3)
    pos = rng.uniform(-3000.0, 3000.0, (4, 3, 11, 3))
    sphere = ObstacleState("s", "sphere", np.array([0.0, 2000.0, 1000.0]), np.zeros(3),
                           radius_m=1000.0)
    field = build_field([sphere], 1.12, 100.0)
    args = (field, field.center_m, 2000.0, 0.9, 100.0, 20.0)
    none = cohesion_term(pos, 2.0, np.zeros((3, 1), bool), 3, *args, True)
    assert none.shape == (4, 3) and not none.any()
    some = cohesion_term(pos, 2.0, np.ones((3, 1), bool), 3, *args, True)
    assert some[:, 0].max() == 0.0 and some.max() > 0.0    # the leader is never blamed


def test_config_rejects_negative_cohesion_settings():
    with pytest.raises(ValueError, match="w_cohesion"):
        RollingConfig(w_cohesion=-1.0)
    with pytest.raises(ValueError, match="cohesion_lookahead_s"):
        RollingConfig(cohesion_lookahead_s=-5.0)


def test_shared_theta_followers_fly_the_owners_theta():
    """share_theta: every UAV that searches an obstacle an earlier UAV also searches
    flies that UAV's θ on it (ρ, σ stay its own)."""
    params = PlannerParams(buffer_m=60.0)
    sphere = ObstacleState("s", "sphere", np.array([650.0, 250.0, 1000.0]), np.zeros(3),
                           radius_m=400.0)
    pos = np.array([[0.0, 0.0, 1100.0], [0.0, 250.0, 1000.0], [0.0, 500.0, 900.0]])
    vel = np.tile([50.0, 0.0, 0.0], (3, 1))
    snap = TeamSnapshot(t_s=0.0, positions_m=pos, velocities_mps=vel,
                        target_position_m=np.array([3000.0, 0.0, 0.0]),
                        target_velocity_mps=np.zeros(3), obstacles=(sphere,))
    pred = constant_velocity_prediction(snap, 5, 1.0)
    opt = RollingOptimizer(params, RollingConfig(share_theta=True, seed=1))
    for _ in range(3):
        rho, sigma, theta = opt.settings(snap, pred, 1.0)
    assert opt.last_info["tuned"] == 3
    assert theta[1, 0] == theta[0, 0] and theta[2, 0] == theta[0, 0]
    assert len({float(r) for r in rho[:, 0]}) > 1        # ρ is searched per UAV
    i, k, owner = shared_theta(np.array([[False, True], [True, True], [True, False]]))
    assert list(zip(i, k, owner, strict=True)) == [(1, 1, 0), (2, 0, 1)]


def test_cap_ignores_a_fast_opening_round_a_small_obstacle():
    """Two UAVs 1000 m apart opening at 50 m/s round a 100 m sphere: extrapolated 20 s
    that is 2000 m (beyond 0.9 d_inf), but a split round so small an obstacle cannot
    open the pair by more than its width, so the capped rule does not charge it."""
    sphere = ObstacleState("s", "sphere", np.array([0.0, 500.0, 1000.0]), np.zeros(3),
                           radius_m=100.0)
    field = build_field([sphere], 1.12, 100.0)
    end = np.array([[-500.0, 500.0, 1000.0], [500.0, 500.0, 1000.0]])
    prev = end - np.array([[-12.5, 25.0, 0.0], [12.5, 25.0, 0.0]])     # 0.5 s sub-step
    pos = np.stack([prev, end], axis=1)[None]                          # (1, 2, 2, 3)
    args = (np.ones((1, 1), bool), 2, field, field.center_m, 2000.0, 0.9, 100.0, 20.0, False)
    assert cohesion_term(pos, 2.0, *args)[0, 1] > 0.0
    assert cohesion_term(pos, 2.0, *args, True)[0, 1] == 0.0
