"""The optional search variables: the per-UAV speed scale on the phase-law speed
(AvoidanceSettings.speed_scale, RollingConfig.speed_scale_range) and ρ, σ, θ of the
virtual spheres (AvoidanceSettings.virtual, RollingConfig.tune_virtual). The rollout
flies them as Planner.step does, the search keeps them inside their ranges and never
worse than the defaults, and the defaults (off / None / all ones) are the old planner."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation.prediction import constant_velocity_prediction
from companion.planner.obstacles import ObstacleState, build_field
from companion.planner.params import PlannerParams
from companion.planner.planner import AvoidanceSettings, Planner, TeamSnapshot
from companion.planner.rolling import RollingConfig, RollingOptimizer, rollout, rollout_cost
from companion.planner.rolling_rollout import rollout as rollout_direct

# the scene of test_rolling.py: a moving threat cylinder and a sphere, target at 20 m/s
PARAMS = PlannerParams(buffer_m=60.0)
START = np.array([[0.0, 0.0, 1200.0], [0.0, 250.0, 1000.0], [0.0, 500.0, 800.0]])


def snapshot(t_s: float, pos: np.ndarray, vel: np.ndarray) -> TeamSnapshot:
    tv = np.array([0.0, 20.0, 0.0])
    threat = np.array([1500.0, 900.0, 0.0]) + np.array([15.0, -15.0, 0.0]) * t_s
    obstacles = (
        ObstacleState("threat", "cylinder", threat, np.array([15.0, -15.0, 0.0]),
                      radius_m=500.0, height_m=3000.0),
        ObstacleState("sphere", "sphere", np.array([900.0, -300.0, 1000.0]), np.zeros(3),
                      radius_m=300.0))
    return TeamSnapshot(t_s=t_s, positions_m=pos, velocities_mps=vel,
                        target_position_m=np.array([3000.0, 0.0, 0.0]) + tv * t_s,
                        target_velocity_mps=tv, obstacles=obstacles)


def close_snapshot() -> TeamSnapshot:
    """UAVs flying straight at the threat 600 m ahead: the search has work to do."""
    pos = np.array([[900.0, 900.0, 1200.0], [900.0, 1150.0, 1000.0], [900.0, 1400.0, 800.0]])
    return snapshot(0.0, pos, np.array([[50.0, 0.0, 0.0]] * 3))


VEL0 = np.array([[50.0, 0.0, 0.0], [30.0, -40.0, 0.0], [50.0, 0.0, 0.0]])  # 2 closes on 1
# uav2 168 m from uav1, its sphere deflecting it at times (a
# deflecting sphere, cooperation.deflects); uav3 apart
START3 = START + np.array([[0.0, 0.0, 0.0], [0.0, -90.0, 150.0], [0.0, 900.0, 0.0]])


def random_settings(seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    return (rng.uniform(0.2, 4.0, (3, 2)), rng.uniform(0.2, 4.0, (3, 2)),
            rng.uniform(-3.0, 3.0, (3, 2)))


def planner_path(settings: AvoidanceSettings, k_sub: int, steps: int) -> np.ndarray:
    planner = Planner(PARAMS)
    h = 1.0 / k_sub
    pos, vel = START3.copy(), VEL0.copy()
    out = [pos.copy()]
    for s in range(steps * k_sub):
        vel = planner.step(snapshot(s * h, pos, vel), h, settings).velocity_mps
        pos = pos + vel * h
        out.append(pos.copy())
    return np.array(out)


def test_rollout_with_a_speed_scale_reproduces_the_planner():
    k_sub, steps = 7, 4
    rho, sigma, theta = random_settings(0)
    scale = np.array([0.85, 1.15, 0.9])
    expect = planner_path(AvoidanceSettings(rho, sigma, theta, scale), k_sub, steps)
    snap0 = snapshot(0.0, START3, VEL0)
    pred = constant_velocity_prediction(snap0, steps, 1.0)
    field = build_field(snap0.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    ro = rollout(PARAMS, START3, VEL0, pred, field, rho[None], sigma[None], theta[None],
                 1.0, k_sub, speed_scale=scale[None])
    np.testing.assert_allclose(np.moveaxis(ro.positions_m[0], 1, 0), expect, rtol=0,
                               atol=1e-6)
    plain = planner_path(AvoidanceSettings(rho, sigma, theta), k_sub, steps)
    assert np.abs(plain - expect).max() > 10.0          # the scale does move the team
    # the cost's w4 term is against the phase law, the command is the scaled one
    assert ro.speeds_law_mps is not None
    lim = PARAMS.limits
    np.testing.assert_allclose(
        ro.speeds_cmd_mps[0], np.clip(ro.speeds_law_mps[0] * scale[:, None], lim.v_min_mps,
                                      lim.v_max_mps), atol=1e-12)


def test_unit_scale_is_the_phase_law_exactly():
    rho, sigma, theta = random_settings(1)
    planner = Planner(PARAMS)
    snap = snapshot(0.0, START3, VEL0)
    a = planner.step(snap, 0.5, AvoidanceSettings(rho, sigma, theta))
    b = planner.step(snap, 0.5, AvoidanceSettings(rho, sigma, theta, np.ones(3)))
    np.testing.assert_array_equal(a.velocity_mps, b.velocity_mps)
    np.testing.assert_array_equal(a.info["speeds_mps"], b.info["speeds_mps"])
    c = planner.step(snap, 0.5, AvoidanceSettings(rho, sigma, theta, np.full(3, 0.8)))
    lim = PARAMS.limits
    np.testing.assert_allclose(c.info["speeds_mps"], np.clip(
        0.8 * a.info["speeds_mps"], lim.v_min_mps, lim.v_max_mps))


def test_the_defaults_search_neither_speed_nor_virtual_spheres():
    """RollingConfig() is the old search: settings carry no speed scale and no virtual
    sphere parameters (the planner flies the phase law and the scenario's ρ, σ, θ)."""
    snap = close_snapshot()
    pred = constant_velocity_prediction(snap, 3, 1.0)
    cfg = RollingConfig(horizon=3, population=16)
    assert cfg.speed_scale_range == (1.0, 1.0) and not cfg.tune_virtual
    opt = RollingOptimizer(PARAMS, cfg)
    opt.settings(snap, pred, 1.0)
    assert opt.last_info["searched"]
    assert opt.extra.last_speed_scale is None and opt.last_virtual is None


def _search_case(cfg, extra):
    """(optimizer, snapshot, prediction, cost(r, s, t, x), cost of the defaults) on the
    close-encounter snapshot; `extra(x)` gives the rollout's keyword for the searched x."""
    opt = RollingOptimizer(PARAMS, cfg)
    snap = close_snapshot()
    pred = constant_velocity_prediction(snap, 5, 1.0)
    field = build_field(snap.obstacles, PARAMS.expansion, PARAMS.buffer_m)

    def cost(r, s, t, x):
        ro = rollout(PARAMS, snap.positions_m, snap.velocities_mps, pred, field, r[None],
                     s[None], t[None], 1.0, cfg.substeps, **extra(x))
        return float(rollout_cost(PARAMS, cfg, ro, pred, snap.velocities_mps, 1.0)[0])

    default = cost(np.full((3, 2), PARAMS.rho), np.full((3, 2), PARAMS.sigma),
                   np.full((3, 2), PARAMS.theta_rad), None)
    return opt, snap, pred, cost, default


@pytest.mark.parametrize("mode", ["joint", "leader_first"])
def test_searched_scale_stays_in_range_and_is_never_worse_than_the_defaults(mode):
    cfg = RollingConfig(horizon=5, population=16, mode=mode, speed_scale_range=(0.8, 1.2))
    opt, snap, pred, cost, default = _search_case(
        cfg, lambda scale: {"speed_scale": None if scale is None else scale[None]})
    scales = []
    for _ in range(4):
        r, s, t = opt.settings(snap, pred, 1.0)
        scale = opt.extra.last_speed_scale
        assert scale is not None and scale.shape == (3,)
        assert np.all((scale >= 0.8 - 1e-12) & (scale <= 1.2 + 1e-12))
        assert cost(r, s, t, scale) <= default + 1e-9
        scales.append(scale)
    assert not np.allclose(np.array(scales), 1.0)      # the search does use the scale


def test_bad_speed_scale_is_rejected():
    with pytest.raises(ValueError, match="speed_scale_range"):
        RollingConfig(speed_scale_range=(1.1, 1.2))
    with pytest.raises(ValueError, match="speed_scale_range"):
        RollingConfig(speed_scale_range=(0.0, 1.2))
    rho, sigma, theta = random_settings(2)
    with pytest.raises(ValueError, match="speed_scale"):
        AvoidanceSettings(rho, sigma, theta, np.array([1.0, -0.5, 1.0]))
    with pytest.raises(ValueError, match="speed_scale"):
        AvoidanceSettings(rho, sigma, theta, np.ones(2))


def random_virtual(seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.stack([rng.uniform(0.2, 4.0, (3, 2)), rng.uniform(0.2, 4.0, (3, 2)),
                     rng.uniform(-3.0, 3.0, (3, 2))])


def test_rollout_with_virtual_sphere_settings_reproduces_the_planner():
    k_sub, steps = 7, 4
    rho, sigma, theta = random_settings(0)
    virt = random_virtual(5)
    expect = planner_path(AvoidanceSettings(rho, sigma, theta, virtual=virt), k_sub, steps)
    snap0 = snapshot(0.0, START3, VEL0)
    pred = constant_velocity_prediction(snap0, steps, 1.0)
    field = build_field(snap0.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    ro = rollout_direct(PARAMS, START3, VEL0, pred, field, rho[None], sigma[None],
                        theta[None], 1.0, k_sub, virtual=virt[:, None])
    np.testing.assert_allclose(np.moveaxis(ro.positions_m[0], 1, 0), expect, rtol=0,
                               atol=1e-6)
    plain = planner_path(AvoidanceSettings(rho, sigma, theta), k_sub, steps)
    assert np.abs(plain - expect).max() > 0.1        # uav2 did meet uav1's sphere
    # the scenario's values given explicitly are the default exactly
    dflt = np.broadcast_to(np.array([PARAMS.rho, PARAMS.sigma, PARAMS.theta_rad])[:, None,
                                                                                  None],
                           (3, 3, 2))
    same = planner_path(AvoidanceSettings(rho, sigma, theta, virtual=dflt), k_sub, 1)
    np.testing.assert_array_equal(same, plain[:k_sub + 1])


def test_searched_virtual_spheres_stay_in_range_and_are_never_worse_than_the_defaults():
    cfg = RollingConfig(horizon=5, population=16, tune_virtual=True)
    opt, snap, pred, cost, default = _search_case(
        cfg, lambda virt: {"virtual": None if virt is None else virt[:, None]})
    for _ in range(3):
        r, s, t = opt.settings(snap, pred, 1.0)
        virt = opt.last_virtual
        assert virt is not None and virt.shape == (3, 3, 2)
        (lo_r, hi_r), (lo_s, hi_s) = PARAMS.rho_range, PARAMS.sigma_range
        assert np.all((virt[0] >= lo_r - 1e-9) & (virt[0] <= hi_r + 1e-9))
        assert np.all((virt[1] >= lo_s - 1e-9) & (virt[1] <= hi_s + 1e-9))
        # column j is used only by UAVs i > j: the others keep the scenario's values
        unused = ~np.tri(3, 2, -1, dtype=bool)
        np.testing.assert_array_equal(virt[0][unused], PARAMS.rho)
        np.testing.assert_array_equal(virt[2][unused], PARAMS.theta_rad)
        assert cost(r, s, t, virt) <= default + 1e-9
    used = np.tri(3, 2, -1, dtype=bool)
    assert not np.allclose(virt[2][used], PARAMS.theta_rad)   # the search did move them


def test_bad_virtual_settings_are_rejected():
    rho, sigma, theta = random_settings(3)
    with pytest.raises(ValueError, match="virtual"):
        AvoidanceSettings(rho, sigma, theta, virtual=np.ones((3, 3, 3)))
    bad = random_virtual(1)
    bad[1, 2, 0] = 0.0
    with pytest.raises(ValueError, match="virtual"):
        AvoidanceSettings(rho, sigma, theta, virtual=bad)
