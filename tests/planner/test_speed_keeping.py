"""The speed-keeping modulation (PlannerParams.speed_keep_band, iifds.keep_speed): the
real obstacles' field keeps the commanded horizontal speed within the band everywhere,
stays tangent on static and moving surfaces, is finite, and the rolling search's rollout
still follows Planner.step with it on."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.estimation.prediction import constant_velocity_prediction
from companion.planner.iifds import keep_speed, modulate, turn_cap_mps
from companion.planner.obstacles import ObstacleState, build_field, gamma, gamma_normal
from companion.planner.params import PlannerParams
from companion.planner.planner import AvoidanceSettings, Planner, TeamSnapshot
from companion.planner.rolling import rollout

SETTINGS = settings(max_examples=40, deadline=None)
LIM = PlannerParams().limits


def _field(seed: int, moving: bool):
    """A generated field of 3–6 spheres and cylinders (some moving when `moving`) in a
    4 km square, and 400 points outside every model with flows of 30–70 m/s."""
    rng = np.random.default_rng(seed)
    obs = []
    for j in range(int(rng.integers(3, 7))):
        c = np.array([*rng.uniform(-2000.0, 2000.0, 2), rng.uniform(600.0, 1400.0)])
        vel = (np.array([*rng.uniform(-20.0, 20.0, 2), 0.0]) if moving and j % 2 == 0
               else np.zeros(3))
        if rng.random() < 0.5:
            obs.append(ObstacleState(f"s{j}", "sphere", c, vel,
                                     radius_m=float(rng.uniform(150.0, 500.0))))
        else:
            obs.append(ObstacleState(f"c{j}", "cylinder", c * [1, 1, 0], vel,
                                     radius_m=float(rng.uniform(150.0, 500.0)),
                                     height_m=float(rng.uniform(800.0, 2500.0))))
    fld = build_field(tuple(obs), 1.12, 60.0)
    pts = np.column_stack([rng.uniform(-2500.0, 2500.0, (3000, 2)),
                           rng.uniform(300.0, 1800.0, 3000)])
    pts = pts[(gamma(fld, pts) >= 1.0).all(axis=-1)][:400]
    psi = rng.uniform(-math.pi, math.pi, len(pts))
    spd = rng.uniform(30.0, 70.0, len(pts))
    u = np.column_stack([spd * np.cos(psi), spd * np.sin(psi),
                         rng.uniform(-10.0, 10.0, len(pts))])
    theta = rng.uniform(-math.pi, math.pi, (len(pts), fld.size))
    return fld, pts, u, theta


@SETTINGS
@given(st.integers(0, 10_000), st.sampled_from([0.0, 0.1, 0.3]), st.booleans())
def test_the_speed_is_kept_within_the_band_everywhere_in_a_generated_field(seed, band,
                                                                          moving):
    fld, p, u, theta = _field(seed, moving)
    plain = modulate(p, u, fld, 1.0, 1.0, theta, limits=LIM)
    kept = modulate(p, u, fld, 1.0, 1.0, theta, limits=LIM, speed_band=band)
    assert np.isfinite(kept).all()
    s_ref = np.hypot(u[:, 0], u[:, 1])
    s_out = np.hypot(kept[:, 0], kept[:, 1])
    # where keep_speed may decline: ū − v (nearly) vertical, or the obstacles' velocity
    # term already as fast as the wanted speed (at most 20·√2 < 30 m/s here: never)
    gam, _ = gamma_normal(fld, p)
    skip = np.hypot(*(plain - _v_term(fld, gam))[:, :2].T) < 1e-3
    assert np.count_nonzero(skip) <= 0.05 * len(p)
    ok = ~skip
    tol = 1e-9 * s_ref[ok]
    assert (s_out[ok] >= (1.0 - band) * s_ref[ok] - tol).all()
    assert (s_out[ok] <= (1.0 + band) * s_ref[ok] + tol).all()
    # eq. (20) alone does slow the flow there (the option is not a no-op on this field)
    s_plain = np.hypot(plain[:, 0], plain[:, 1])
    assert (s_plain < (1.0 - band) * s_ref - 1.0).any()


def _v_term(fld, gam):
    """iifds.modulate's velocity term v = Σ ω̃ exp(−(Γ − 1)/λ_m) v_w (λ_m = 10)."""
    from companion.planner.iifds import weights

    om = weights(gam) * np.exp((1.0 - np.maximum(gam, 1.0)) / 10.0)
    return (om[..., None] * fld.velocity_mps).sum(axis=-2)


def _surface_point(fld, idx: int, rng) -> np.ndarray:
    """A point on the surface (Γ = 1) of obstacle idx of fld, found by bisection along a
    horizontal ray from its centre (60 halvings: bounded)."""
    psi = rng.uniform(-math.pi, math.pi)
    d = np.array([math.cos(psi), math.sin(psi), 0.0])
    c = fld.center_m[idx] + np.array([0.0, 0.0, 0.3 * fld.axes_m[idx, 2]
                                      if fld.axes_m[idx, 2] < 1e5 else 800.0])
    lo, hi = 0.0, 10.0 * fld.axes_m[idx, :2].max()
    one = fld.select(np.array([idx]))
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if gamma(one, c + mid * d)[0] < 1.0 else (lo, mid)
    return c + hi * d


@SETTINGS
@given(st.floats(-math.pi, math.pi), st.floats(30.0, 70.0), st.floats(-10.0, 10.0),
       st.floats(-20.0, 20.0), st.floats(-20.0, 20.0), st.floats(-math.pi, math.pi),
       st.sampled_from(["sphere", "cylinder"]), st.sampled_from([0.0, 0.2]))
def test_tangency_on_static_and_moving_surfaces_is_kept(psi, speed, vz, vx_w, vy_w, theta,
                                                        kind, band):
    """On the surface, n̂·(ū − v_w) = 0 (eq. 20's no-penetration) holds with the option on,
    for a static and a moving obstacle (rescaling ū itself would break it there)."""
    for vel in (np.zeros(3), np.array([vx_w, vy_w, 0.0])):
        ob = ObstacleState("o", kind, (0.0, 0.0, 1000.0 if kind == "sphere" else 0.0), vel,
                           radius_m=400.0, height_m=2500.0)
        fld = build_field((ob,), 1.12, 60.0)
        p = _surface_point(fld, 0, np.random.default_rng(int(abs(psi) * 1e6)))
        u = np.array([speed * math.cos(psi), speed * math.sin(psi), vz])
        out = modulate(p, u, fld, 1.0, 1.0, theta, limits=LIM, speed_band=band)
        _, n = gamma_normal(fld, p)
        assert np.isfinite(out).all()
        assert abs(n[0] @ (out - vel)) <= 1e-6 * (speed + 30.0)


def test_keep_speed_is_finite_on_degenerate_input_and_checks_the_band():
    ubar = np.array([[0.0, 0.0, 40.0], [0.0, 0.0, 0.0], [1e-300, 0.0, 0.0], [3.0, 4.0, 0.0]])
    u = np.array([[0.0, 0.0, 50.0], [50.0, 0.0, 0.0], [50.0, 0.0, 0.0], [30.0, 40.0, 0.0]])
    v = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [60.0, 0.0, 0.0]])
    out = keep_speed(ubar, v, u)
    assert np.isfinite(out).all()
    assert np.array_equal(out[:3], ubar[:3])   # no horizontal part to scale: unchanged
    assert np.array_equal(out[3], ubar[3])     # v (60) faster than wanted (50): unchanged
    slow = keep_speed(np.array([3.0, 4.0, 1.0]), 0.0, np.array([30.0, 40.0, 0.0]))
    np.testing.assert_allclose(slow, [30.0, 40.0, 10.0])   # scaled along itself
    for bad in (-0.1, math.inf, math.nan):
        with pytest.raises(ValueError, match="band"):
            keep_speed(ubar, v, u, bad)
        with pytest.raises(ValueError, match="speed_keep_band"):
            PlannerParams(speed_keep_band=bad)
    assert PlannerParams().speed_keep_band is None      # off by default


PARAMS = PlannerParams(buffer_m=60.0, speed_keep_band=0.0)
# uav2 168 m from uav1, uav1's sphere deflecting it at times
START = np.array([[0.0, 0.0, 1200.0], [0.0, 160.0, 1150.0], [0.0, 1400.0, 800.0]])


def _obstacles(t_s: float) -> tuple[ObstacleState, ...]:
    threat = np.array([1500.0, 900.0, 0.0]) + np.array([15.0, -15.0, 0.0]) * t_s
    return (
        ObstacleState("threat", "cylinder", threat, np.array([15.0, -15.0, 0.0]),
                      radius_m=500.0, height_m=3000.0),
        ObstacleState("sphere", "sphere", np.array([900.0, -300.0, 1000.0]), np.zeros(3),
                      radius_m=300.0),
    )


def _snapshot(t_s: float, pos, vel) -> TeamSnapshot:
    tv = np.array([0.0, 20.0, 0.0])
    return TeamSnapshot(t_s=t_s, positions_m=pos, velocities_mps=vel,
                        target_position_m=np.array([3000.0, 0.0, 0.0]) + tv * t_s,
                        target_velocity_mps=tv, obstacles=_obstacles(t_s))


def _fly(params: PlannerParams, settings_: AvoidanceSettings, vel0, n_sub: int, h: float):
    planner = Planner(params)
    pos, vel = START.copy(), vel0.copy()
    path, virtual_seen, desired = [pos.copy()], 0, []
    for s in range(n_sub):
        step = planner.step(_snapshot(s * h, pos, vel), h, settings_)
        virtual_seen += int(np.count_nonzero(step.info["virtual_active"]))
        desired.append(step.desired_mps)
        vel = step.velocity_mps
        pos = pos + vel * h
        path.append(pos.copy())
    return np.array(path), virtual_seen, np.array(desired)


@pytest.mark.parametrize("turn_cap", [False, True])
def test_the_rollout_follows_planner_step_with_the_option_on(turn_cap):
    """Target and threat at constant velocity (the prediction is exact): the batched
    rollout with speed keeping on (with or without the turn cap) follows Planner.step
    to rounding error, and differs from the run with the option off (it is applied in
    both)."""
    params = replace(PARAMS, speed_keep_turn_cap=turn_cap)
    k_sub, steps, dt = 7, 4, 1.0
    h = dt / k_sub
    vel0 = np.array([[50.0, 0.0, 0.0], [30.0, -40.0, 0.0], [50.0, 0.0, 0.0]])
    rng = np.random.default_rng(0)
    rho, sigma = rng.uniform(0.2, 4.0, (3, 2)), rng.uniform(0.2, 4.0, (3, 2))
    theta = rng.uniform(-3.0, 3.0, (3, 2))
    sett = AvoidanceSettings(rho, sigma, theta)
    expect, virtual_seen, _ = _fly(params, sett, vel0, steps * k_sub, h)
    off, _, _ = _fly(replace(params, speed_keep_band=None), sett, vel0, steps * k_sub, h)
    snap0 = _snapshot(0.0, START, vel0)
    pred = constant_velocity_prediction(snap0, steps, dt)
    fld = build_field(snap0.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    ro = rollout(params, START, vel0, pred, fld, rho[None], sigma[None], theta[None],
                 dt, k_sub)
    assert 0 < virtual_seen < 2 * steps * k_sub     # both branches of the virtual rule ran
    got = np.moveaxis(ro.positions_m[0], 1, 0)
    np.testing.assert_allclose(got, expect, rtol=0, atol=1e-6)
    assert np.abs(off - expect).max() > 1.0


def test_planner_desired_speed_is_the_commanded_speed_near_an_obstacle():
    """A lone UAV flying at a sphere (Γ ≈ 2.7, beyond `flyable`'s reach): eq. (20) slows
    its field by > 10 m/s; with the option on (band 0) the desired horizontal speed is
    the commanded one (goal guidance: v0) and its direction eq. (20)'s."""
    ob = (ObstacleState("s", "sphere", np.array([600.0, 0.0, 1000.0]), np.zeros(3),
                        radius_m=300.0),)
    snap = TeamSnapshot(t_s=0.0, positions_m=np.array([[0.0, 5.0, 1000.0]]),
                        velocities_mps=np.array([[50.0, 0.0, 0.0]]),
                        target_position_m=np.array([3000.0, 0.0, 1000.0]),
                        target_velocity_mps=np.zeros(3), obstacles=ob)
    base = PlannerParams(n_uavs=1, buffer_m=60.0, height_m=0.0, guidance="goal")
    off = Planner(base).step(snap, 0.1)
    on = Planner(replace(base, speed_keep_band=0.0)).step(snap, 0.1)
    s_cmd = on.info["speeds_mps"][0]
    assert np.hypot(*off.desired_mps[0, :2]) < s_cmd - 10.0
    assert np.hypot(*on.desired_mps[0, :2]) == pytest.approx(s_cmd, rel=1e-9)
    np.testing.assert_allclose(on.desired_mps[0] / np.linalg.norm(on.desired_mps[0]),
                               off.desired_mps[0] / np.linalg.norm(off.desired_mps[0]),
                               atol=1e-12)


@SETTINGS
@given(st.floats(5.0, 400.0), st.floats(-math.pi, math.pi), st.floats(0.01, math.pi / 2),
       st.floats(30.0, 70.0))
def test_turn_cap_is_the_speed_that_still_turns_parallel_before_the_wall(d, az, alpha,
                                                                          speed):
    """Beside a cylinder's side at distance d, heading into it at α to the surface: the
    cap is ω d / (1 − cos α) (ω d head-on), +inf when the heading does not point
    inward; and keep_speed never exceeds max(cap, eq. 20's speed) with it."""
    fld = build_field((ObstacleState("c", "cylinder", (0.0, 0.0, 0.0), (0.0, 0.0, 0.0),
                                     radius_m=300.0, height_m=2000.0),), 1.12, 60.0)
    r = fld.axes_m[0, 0] + d
    out_dir = np.array([math.cos(az), math.sin(az), 0.0])
    p = r * out_dir + np.array([0.0, 0.0, 1000.0])      # at the model's mid-height
    g, n = gamma_normal(fld, p)
    tang = np.array([-out_dir[1], out_dir[0], 0.0])
    omega = math.radians(30.0)
    for a, expect in ((alpha, None), (-alpha, math.inf)):
        heading = speed * (math.cos(a) * tang - math.sin(a) * out_dir)
        cap = turn_cap_mps(p, fld.center_m, g, n, fld.exponents, heading, omega)
        if expect is None:
            one_m_cos = 1.0 - math.cos(alpha)
            want = omega * d / one_m_cos if one_m_cos > 1e-12 else math.inf
            if math.isfinite(want):
                assert cap == pytest.approx(want, rel=1e-6)
            else:
                assert cap > 1e6 * d
        else:
            assert cap == math.inf
    ubar = np.array([3.0, 4.0, 0.0])
    kept = keep_speed(ubar, 0.0, np.array([30.0, 40.0, 0.0]), 0.0, np.array(20.0))
    np.testing.assert_allclose(np.hypot(*kept[:2]), 20.0)
    assert np.array_equal(keep_speed(ubar, 0.0, np.array([30.0, 40.0, 0.0]), 0.0,
                                     np.array(2.0)), ubar)   # cap below ū's own: unchanged


@pytest.mark.slow
def test_the_scenario_key_reaches_the_simulation():
    """`avoidance.speed_keep = true` (docs/scenario-extensions.md) in a headless 6.4 run
    of 60 s (the field crossing): off, eq. (20) slows uav2 beside an obstacle until eq. (3)
    lifts it to v_min; on, no UAV's horizontal speed comes near v_min (the phase law
    commands ≥ 50 m/s there), and eq. (3) still holds."""
    from pathlib import Path

    from companion import metrics as M
    from companion.scenario import load_scenario
    from companion.sim import simulate

    path = Path(__file__).parents[2] / "configs" / "scenarios" / "paper-6.4.toml"
    lows = {}
    for on in (False, True):
        sc = load_scenario(path, {"scenario.duration_s": "60",   # the paper's planner:
                                  "avoidance.escape_guard": "false",  # the guard's give-
                                  "avoidance.speed_keep": str(on).lower()})  # ways slow too
        run = simulate(sc)
        lows[on] = min(float(np.hypot(tr.velocity_mps[2:, 0], tr.velocity_mps[2:, 1]).min())
                       for tr in run.uavs.values())
        eq3 = [v for u in M.run_metrics(run)["uav"].values() for v in u["violations"]
               if not v["what"].startswith("clearance")]
        assert not eq3, (on, eq3)
    v_min = sc.limits.v_min_mps
    assert lows[False] < v_min + 0.5 and lows[True] > v_min + 10.0, lows
