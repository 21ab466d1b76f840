"""The approach-weighted hand-over (PlannerParams.approach_floor, handover.approach_weights):
at floor 1 the paper's Table 1 weights to the bit; below 1 an obstacle the flow passes
tangentially gives way to one it flies at; surfaces stay impenetrable; the rollout's
shared geometry and the planner apply it alike."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import companion.planner.rolling_rollout as rr
from companion.estimation.prediction import constant_velocity_prediction
from companion.planner.handover import approach_weights
from companion.planner.iifds import modulate, weights
from companion.planner.obstacles import ObstacleState, build_field, gamma, gamma_normal
from companion.planner.params import PlannerParams
from companion.planner.planner import AvoidanceSettings, Planner, TeamSnapshot

SETTINGS = settings(max_examples=50, deadline=None)
GAMMAS = st.lists(st.one_of(st.floats(0.0, 3.0), st.floats(1.0, 1e6),
                            st.sampled_from([1.0, 1e300])), min_size=1, max_size=6)


def _normals_and_flows(seed: int, w: int):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(w, 3))
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    rel = rng.uniform(-60.0, 60.0, (w, 3))
    return n, rel


@SETTINGS
@given(GAMMAS, st.integers(0, 10_000))
def test_floor_one_is_table_1_bit_for_bit(gs, seed):
    g = np.array(gs)
    n, rel = _normals_and_flows(seed, len(gs))
    assert np.array_equal(approach_weights(g, n, rel, 1.0), weights(g))


@SETTINGS
@given(GAMMAS, st.integers(0, 10_000), st.floats(0.05, 1.0))
def test_weights_sum_to_one_and_a_touched_surface_takes_all(gs, seed, floor):
    g = np.array(gs + [1.0])             # a point on the surface of one more obstacle
    n, rel = _normals_and_flows(seed, len(g))
    rel[0] = 0.0                         # no relative flow: counts as tangential
    om = approach_weights(g, n, rel, floor)
    assert np.isfinite(om).all() and (om >= 0.0).all()
    assert om.sum() == pytest.approx(1.0, abs=1e-12)
    touched = np.maximum(g - 1.0, 0.0) == 0.0
    np.testing.assert_allclose(om[touched], 1.0 / touched.sum(), atol=1e-12)


@SETTINGS
@given(st.floats(1e-3, 50.0), st.floats(1e-3, 50.0), st.floats(0.0, 1.0),
       st.floats(0.0, 1.0), st.floats(0.05, 1.0))
def test_two_obstacles_share_by_margin_over_approach(g_a, g_b, c_a, c_b, floor):
    """ω̃_B = h_A / (h_A + h_B), h = (Γ − 1) / (f + (1 − f) cos of the inward angle): an
    obstacle flown at head-on keeps Table 1's margin, a tangential one counts 1/f farther."""
    n = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    # flows at inward cosines c_a (into A, along −x) and c_b (into B, along +x)
    rel = np.array([[-c_a, math.sqrt(1.0 - c_a * c_a), 0.0],
                    [c_b, math.sqrt(1.0 - c_b * c_b), 0.0]]) * 40.0
    om = approach_weights(np.array([1.0 + g_a, 1.0 + g_b]), n, rel, floor)
    h_a, h_b = g_a / (floor + (1 - floor) * c_a), g_b / (floor + (1 - floor) * c_b)
    assert om[1] == pytest.approx(h_a / (h_a + h_b), rel=1e-9)


def test_bad_floor_is_refused():
    n, rel = _normals_and_flows(0, 2)
    for bad in (0.0, 1.5, math.nan):
        with pytest.raises(ValueError, match="floor must lie in"):
            approach_weights(np.array([2.0, 3.0]), n, rel, bad)
    for bad in (0.0, -0.5, 1.01):
        with pytest.raises(ValueError, match="approach_floor"):
            PlannerParams(approach_floor=bad)


def _pair_field():
    """Two cylinders 1.6 km apart (centres), a 600 m gap between their 60 m-buffered
    models: the hand-over geometry of 6.4 (a UAV flying between two obstacles)."""
    obs = (ObstacleState("a", "cylinder", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                         radius_m=400.0, height_m=2500.0),
           ObstacleState("b", "cylinder", (0.0, 1600.0, 0.0), (0.0, 0.0, 0.0),
                         radius_m=400.0, height_m=2500.0))
    return build_field(obs, 1.12, 60.0)


@pytest.mark.parametrize("floor", [0.1, 0.25, 0.5])
def test_a_neighbour_flown_at_gets_its_share_while_the_near_one_is_passed(floor):
    """6.4's hand-over in small: a UAV skims cylinder a (√Γ ≈ 1.1, flowing along its
    surface) straight at cylinder b ahead (√Γ ≈ 1.6). Table 1 gives b < 0.2 and ū flies
    on into b; with the option b's share and the turn off that line are larger."""
    obs = (ObstacleState("a", "cylinder", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                         radius_m=400.0, height_m=2500.0),
           ObstacleState("b", "cylinder", (800.0, 540.0, 0.0), (0.0, 0.0, 0.0),
                         radius_m=400.0, height_m=2500.0))
    fld = build_field(obs, 1.12, 60.0)
    p = np.array([0.0, 1.1 * fld.axes_m[0, 0], 1000.0])
    g, n = gamma_normal(fld, p)
    assert 1.15 < g[0] < 1.3 and 1.8 < g[1] < 3.0 and abs(n[0] @ [1.0, 0.0, 0.0]) < 1e-9
    u = np.array([50.0, 0.0, 0.0])                   # tangent to a, into b
    off = modulate(p, u, fld, 1.0, 1.0, 0.0)
    on = modulate(p, u, fld, 1.0, 1.0, 0.0, approach_floor=floor)
    om_off = weights(g)
    om_on = approach_weights(g, n, u - fld.velocity_mps, floor)
    assert om_off[1] < 0.2 and om_on[1] > 1.5 * om_off[1]
    assert -(n[1] @ on) < -(n[1] @ off) - 1.0        # closes on b > 1 m/s slower
    heading = {k: math.degrees(math.atan2(x[1], x[0])) for k, x in (("on", on), ("off", off))}
    # turned off the line into b sooner (which side is θ's: eq. 16's t̂ at θ = 0 here)
    assert abs(heading["on"]) > abs(heading["off"]) + 1.0


@SETTINGS
@given(st.integers(0, 10_000), st.floats(0.05, 1.0))
def test_surfaces_stay_tangent_with_the_option(seed, floor):
    """n̂·ū = 0 on either cylinder's surface (the other one near), any ρ, σ, θ."""
    rng = np.random.default_rng(seed)
    fld = _pair_field()
    k = int(rng.integers(2))
    az = rng.uniform(-math.pi, math.pi, 50)
    a = fld.axes_m[k, 0]
    pts = fld.center_m[k] + np.column_stack([a * np.cos(az), a * np.sin(az), np.zeros(50)])
    g, n = gamma_normal(fld, pts)
    on = (g[:, k] >= 1.0) & (g[:, k] < 1.0 + 1e-9)   # Γ < 1 is the lee-side rule's
    u = rng.uniform(-60.0, 60.0, (50, 3))
    rho, sigma = rng.uniform(0.2, 4.0, (2, 50, 2))
    theta = rng.uniform(-math.pi, math.pi, (50, 2))
    ubar = modulate(pts, u, fld, rho, sigma, theta, approach_floor=floor)
    assert on.sum() >= 5
    dot = (n[:, k] * ubar).sum(axis=-1)[on]
    np.testing.assert_allclose(dot, 0.0, atol=1e-9 * 60.0)


PARAMS = PlannerParams(buffer_m=60.0, approach_floor=0.25)
START = np.array([[-400.0, 800.0, 1000.0], [-400.0, 980.0, 950.0], [-600.0, 700.0, 1000.0]])


def _obstacles(t_s: float) -> tuple[ObstacleState, ...]:
    threat = np.array([900.0, 2600.0, 0.0]) + np.array([10.0, -15.0, 0.0]) * t_s
    return (
        ObstacleState("a", "cylinder", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                      radius_m=400.0, height_m=2500.0),
        ObstacleState("b", "cylinder", (0.0, 1600.0, 0.0), (0.0, 0.0, 0.0),
                      radius_m=400.0, height_m=2500.0),
        ObstacleState("threat", "cylinder", threat, np.array([10.0, -15.0, 0.0]),
                      radius_m=300.0, height_m=3000.0),
    )


def _snapshot(t_s: float, pos, vel) -> TeamSnapshot:
    tv = np.array([0.0, 10.0, 0.0])
    return TeamSnapshot(t_s=t_s, positions_m=pos, velocities_mps=vel,
                        target_position_m=np.array([3000.0, 800.0, 0.0]) + tv * t_s,
                        target_velocity_mps=tv, obstacles=_obstacles(t_s))


def _fly(params: PlannerParams, sett: AvoidanceSettings, vel0, n_sub: int, h: float):
    planner = Planner(params)
    pos, vel = START.copy(), vel0.copy()
    path = [pos.copy()]
    for s in range(n_sub):
        step = planner.step(_snapshot(s * h, pos, vel), h, sett)
        vel = step.velocity_mps
        pos = pos + vel * h
        path.append(pos.copy())
    return np.array(path)


def _candidates(seed: int, b: int):
    rng = np.random.default_rng(seed)
    rho, sigma = rng.uniform(0.2, 4.0, (2, b, 3, 3))
    return rho, sigma, rng.uniform(-3.0, 3.0, (b, 3, 3))


def test_the_rollout_follows_planner_step_with_the_option_on():
    """Obstacles at constant velocity (the prediction is exact): the rollout with the
    option follows Planner.step to rounding error, and differs from the run with it off
    (both apply it)."""
    k_sub, steps, dt = 7, 5, 1.0
    h = dt / k_sub
    vel0 = np.array([[50.0, 0.0, 0.0], [50.0, -10.0, 0.0], [50.0, 5.0, 0.0]])
    rho, sigma, theta = (x[0] for x in _candidates(0, 1))
    sett = AvoidanceSettings(rho, sigma, theta)
    expect = _fly(PARAMS, sett, vel0, steps * k_sub, h)
    off = _fly(replace(PARAMS, approach_floor=1.0), sett, vel0, steps * k_sub, h)
    snap0 = _snapshot(0.0, START, vel0)
    pred = constant_velocity_prediction(snap0, steps, dt)
    fld = build_field(snap0.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    ro = rr.rollout(PARAMS, START, vel0, pred, fld, rho[None], sigma[None], theta[None],
                    dt, k_sub)
    assert gamma(fld, expect.reshape(-1, 3)).min(axis=0)[:2].max() < 3.0   # between a, b
    np.testing.assert_allclose(np.moveaxis(ro.positions_m[0], 1, 0), expect,
                               rtol=0, atol=1e-6)
    assert np.abs(off - expect).max() > 1.0


@pytest.mark.parametrize("method", ["iifds", "ifds"])
def test_shared_geometry_is_the_reference_bit_for_bit_with_the_option(method):
    params = replace(PARAMS, method=method)
    vel0 = np.array([[50.0, 0.0, 0.0], [50.0, -10.0, 0.0], [50.0, 5.0, 0.0]])
    snap = _snapshot(0.0, START, vel0)
    pred = constant_velocity_prediction(snap, 4, 1.0)
    fld = build_field(snap.obstacles, params.expansion, params.buffer_m)
    rho, sigma, theta = _candidates(1, 12)
    out = []
    for shared in (False, True):
        rr._SHARED_GEOMETRY = shared
        try:
            out.append(rr.rollout(params, START, vel0, pred, fld, rho, sigma, theta, 1.0, 3))
        finally:
            rr._SHARED_GEOMETRY = True
    for name in ("positions_m", "speeds_cmd_mps", "gamma_real"):
        np.testing.assert_array_equal(getattr(out[1], name), getattr(out[0], name),
                                      err_msg=name)


# --- the floor per UAV (AvoidanceSettings.approach_floor, searched by the rolling
# search within RollingConfig.approach_floor_range)

def test_a_floor_per_row_is_each_row_with_its_own():
    rng = np.random.default_rng(3)
    gam = rng.uniform(1.0, 4.0, (6, 3))
    n, rel = _normals_and_flows(4, 3)
    floors = np.array([1.0, 0.1, 0.25, 0.5, 0.9, 1.0])
    got = approach_weights(gam, n, rel, floors)
    for b, f in enumerate(floors):
        np.testing.assert_array_equal(got[b], approach_weights(gam[b], n, rel, float(f)))
    with pytest.raises(ValueError, match="floor must lie in"):
        approach_weights(gam, n, rel, np.array([1.0, 0.0, 0.5, 0.5, 0.5, 0.5]))
    fld = _pair_field()
    pts = np.column_stack([rng.uniform(-600, 600, 6), rng.uniform(500, 1100, 6),
                           np.full(6, 1000.0)])
    u = rng.uniform(-60.0, 60.0, (6, 3))
    out = modulate(pts, u, fld, 1.5, 1.2, 0.3, approach_floor=floors)
    for b, f in enumerate(floors):
        np.testing.assert_array_equal(
            out[b], modulate(pts[b], u[b], fld, 1.5, 1.2, 0.3, approach_floor=float(f)))


def test_a_settings_floor_equal_to_the_scenarios_is_the_scenarios():
    vel0 = np.array([[50.0, 0.0, 0.0], [50.0, -10.0, 0.0], [50.0, 5.0, 0.0]])
    rho, sigma, theta = (x[0] for x in _candidates(2, 1))
    snap = _snapshot(0.0, START, vel0)
    a = Planner(PARAMS).step(snap, 0.5, AvoidanceSettings(rho, sigma, theta))
    b = Planner(PARAMS).step(snap, 0.5, AvoidanceSettings(
        rho, sigma, theta, approach_floor=np.full(3, PARAMS.approach_floor)))
    np.testing.assert_array_equal(a.velocity_mps, b.velocity_mps)
    c = Planner(replace(PARAMS, approach_floor=1.0)).step(snap, 0.5, AvoidanceSettings(
        rho, sigma, theta, approach_floor=np.ones(3)))
    d = Planner(PARAMS).step(snap, 0.5, AvoidanceSettings(
        rho, sigma, theta, approach_floor=np.ones(3)))
    np.testing.assert_array_equal(c.velocity_mps, d.velocity_mps)   # settings win
    assert np.abs(a.velocity_mps - d.velocity_mps).max() > 1e-3
    for bad in (np.array([1.0, 0.0, 0.5]), np.array([1.0, 1.2, 0.5]), np.ones(2)):
        with pytest.raises(ValueError, match="approach_floor"):
            AvoidanceSettings(rho, sigma, theta, approach_floor=bad)


@pytest.mark.parametrize("shared", [True, False])
def test_the_rollout_follows_planner_step_with_a_floor_per_uav(shared):
    """A different f per UAV (one at Table 1's, one at 0.1): the rollout, by its shared
    geometry and by the reference path, flies what Planner.step flies with those
    settings, and that differs from the scenario's single f."""
    k_sub, steps, dt = 7, 5, 1.0
    h = dt / k_sub
    vel0 = np.array([[50.0, 0.0, 0.0], [50.0, -10.0, 0.0], [50.0, 5.0, 0.0]])
    rho, sigma, theta = (x[0] for x in _candidates(0, 1))
    floors = np.array([1.0, 0.1, 0.5])
    expect = _fly(PARAMS, AvoidanceSettings(rho, sigma, theta, approach_floor=floors), vel0,
                  steps * k_sub, h)
    same = _fly(PARAMS, AvoidanceSettings(rho, sigma, theta), vel0, steps * k_sub, h)
    snap0 = _snapshot(0.0, START, vel0)
    pred = constant_velocity_prediction(snap0, steps, dt)
    fld = build_field(snap0.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    rr._SHARED_GEOMETRY = shared
    try:
        ro = rr.rollout(PARAMS, START, vel0, pred, fld, rho[None], sigma[None], theta[None],
                        dt, k_sub, approach_floor=floors[None])
    finally:
        rr._SHARED_GEOMETRY = True
    np.testing.assert_allclose(np.moveaxis(ro.positions_m[0], 1, 0), expect,
                               rtol=0, atol=1e-6)
    assert np.abs(same - expect).max() > 1.0


@pytest.mark.parametrize("mode", ["joint", "leader_first"])
def test_the_search_keeps_its_floor_in_range_and_never_worse_than_the_defaults(mode):
    """RollingConfig.approach_floor_range: the settings carry one f per UAV inside the
    range, and the chosen settings never cost more on the rollout than the defaults
    (Table 2's ρ, σ, θ with the scenario's f); the default config searches no f."""
    from companion.planner.rolling import RollingConfig, RollingOptimizer, rollout_cost
    vel0 = np.array([[50.0, 0.0, 0.0], [50.0, -10.0, 0.0], [50.0, 5.0, 0.0]])
    snap = _snapshot(0.0, START, vel0)
    pred = constant_velocity_prediction(snap, 5, 1.0)
    fld = build_field(snap.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    plain = RollingOptimizer(PARAMS, RollingConfig(horizon=5, population=16))
    plain.settings(snap, pred, 1.0)
    assert plain.last_info["searched"] and plain.extra.last_approach_floor is None
    cfg = RollingConfig(horizon=5, population=16, mode=mode, approach_floor_range=(0.1, 1.0))
    opt = RollingOptimizer(PARAMS, cfg)

    def cost(r, s, t, f):
        ro = rr.rollout(PARAMS, START, vel0, pred, fld, r[None], s[None], t[None], 1.0,
                        cfg.substeps, approach_floor=None if f is None else f[None])
        return float(rollout_cost(PARAMS, cfg, ro, pred, vel0, 1.0)[0])

    w = fld.size
    default = cost(np.full((3, w), PARAMS.rho), np.full((3, w), PARAMS.sigma),
                   np.full((3, w), PARAMS.theta_rad), None)
    seen = []
    for _ in range(4):
        r, s, t = opt.settings(snap, pred, 1.0)
        f = opt.extra.last_approach_floor
        assert f is not None and f.shape == (3,)
        assert np.all((f >= 0.1 - 1e-12) & (f <= 1.0 + 1e-12))
        assert cost(r, s, t, f) <= default + 1e-9
        seen.append(f)
    assert not np.allclose(np.array(seen), PARAMS.approach_floor)   # f is searched
    for bad in ((0.0, 1.0), (0.5, 0.2), (0.1, 1.5)):
        with pytest.raises(ValueError, match="approach_floor_range"):
            RollingConfig(approach_floor_range=bad)
