"""Rolling optimisation: the batched rollout is the planner's dynamics; the search is
never worse than its warm start or the defaults; skipped without obstacles; seeded."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from companion.estimation.prediction import constant_velocity_prediction
from companion.metrics import run_metrics
from companion.planner.obstacles import ObstacleState, build_field
from companion.planner.params import PlannerParams
from companion.planner.planner import AvoidanceSettings, Planner, TeamSnapshot
from companion.planner.rolling import (
    RollingConfig,
    RollingOptimizer,
    rollout,
    rollout_cost,
)
from companion.runfiles import write_run
from companion.scenario import load_scenario
from companion.sim import simulate

PARAMS = PlannerParams(buffer_m=60.0)
START = np.array([[0.0, 0.0, 1200.0], [0.0, 250.0, 1000.0], [0.0, 500.0, 800.0]])


def obstacles(t_s: float = 0.0) -> tuple[ObstacleState, ...]:
    threat = np.array([1500.0, 900.0, 0.0]) + np.array([15.0, -15.0, 0.0]) * t_s
    return (
        ObstacleState("threat", "cylinder", threat, np.array([15.0, -15.0, 0.0]),
                      radius_m=500.0, height_m=3000.0),
        ObstacleState("sphere", "sphere", np.array([900.0, -300.0, 1000.0]), np.zeros(3),
                      radius_m=300.0),
    )


def snapshot(t_s: float, pos, vel, target_vel=(0.0, 20.0, 0.0)) -> TeamSnapshot:
    tv = np.asarray(target_vel)
    return TeamSnapshot(t_s=t_s, positions_m=pos, velocities_mps=vel,
                        target_position_m=np.array([3000.0, 0.0, 0.0]) + tv * t_s,
                        target_velocity_mps=tv, obstacles=obstacles(t_s))


def test_batched_rollout_reproduces_the_planner_step_by_step():
    """Target and threat at constant velocity: the prediction is exact, so a rollout with
    the simulation's sub-steps must follow Planner.step to rounding error."""
    planner = Planner(PARAMS)
    k_sub, steps, dt = 7, 4, 1.0
    h = dt / k_sub
    vel0 = np.array([[50.0, 0.0, 0.0], [30.0, -40.0, 0.0], [50.0, 0.0, 0.0]])  # 2 closes on 1
    # 2 starts 168 m from 1 and its sphere deflects it at times
    # (a deflecting sphere, cooperation.deflects); 3 apart
    start = START + np.array([[0.0, 0.0, 0.0], [0.0, -90.0, 150.0], [0.0, 900.0, 0.0]])
    snap0 = snapshot(0.0, start, vel0)
    rng = np.random.default_rng(0)
    rho = rng.uniform(0.2, 4.0, (3, 2))
    sigma = rng.uniform(0.2, 4.0, (3, 2))
    theta = rng.uniform(-3.0, 3.0, (3, 2))
    settings = AvoidanceSettings(rho, sigma, theta)
    pos, vel = start.copy(), vel0.copy()
    expect = [pos.copy()]
    virtual_seen = 0
    for s in range(steps * k_sub):
        step = planner.step(snapshot(s * h, pos, vel), h, settings)
        virtual_seen += int(np.count_nonzero(step.info["virtual_active"]))
        vel = step.velocity_mps
        pos = pos + vel * h
        expect.append(pos.copy())
    pred = constant_velocity_prediction(snap0, steps, dt)
    field = build_field(snap0.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    ro = rollout(PARAMS, start, vel0, pred, field, rho[None], sigma[None], theta[None],
                 dt, k_sub)
    assert 0 < virtual_seen < 2 * steps * k_sub   # both branches of the virtual rule ran
    got = np.moveaxis(ro.positions_m[0], 1, 0)          # (S+1, U, 3)
    np.testing.assert_allclose(got, np.array(expect), rtol=0, atol=1e-6)


def test_batch_rows_are_independent_candidates():
    vel0 = np.array([[50.0, 0.0, 0.0]] * 3)
    snap0 = snapshot(0.0, START, vel0)
    pred = constant_velocity_prediction(snap0, 3, 1.0)
    field = build_field(snap0.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    rng = np.random.default_rng(1)
    rho, sigma = rng.uniform(0.1, 5.0, (2, 5, 3, 2))
    theta = rng.uniform(-3.0, 3.0, (5, 3, 2))
    batch = rollout(PARAMS, START, vel0, pred, field, rho, sigma, theta, 1.0, 2)
    for b in (0, 3):
        one = rollout(PARAMS, START, vel0, pred, field, rho[b:b + 1], sigma[b:b + 1],
                      theta[b:b + 1], 1.0, 2)
        np.testing.assert_allclose(batch.positions_m[b], one.positions_m[0], atol=1e-9)
    assert not np.allclose(batch.positions_m[0], batch.positions_m[3])


def close_snapshot() -> TeamSnapshot:
    """UAVs flying straight at the threat 600 m ahead: the search has work to do."""
    pos = np.array([[900.0, 900.0, 1200.0], [900.0, 1150.0, 1000.0], [900.0, 1400.0, 800.0]])
    return snapshot(0.0, pos, np.array([[50.0, 0.0, 0.0]] * 3))


@pytest.mark.parametrize("mode", ["joint", "leader_first"])
def test_search_is_never_worse_than_warm_start_or_defaults(mode):
    cfg = RollingConfig(horizon=5, mode=mode, population=16)
    opt = RollingOptimizer(PARAMS, cfg)
    snap = close_snapshot()
    pred = constant_velocity_prediction(snap, 5, 1.0)
    field = build_field(snap.obstacles, PARAMS.expansion, PARAMS.buffer_m)

    def cost(rho, sigma, theta):
        ro = rollout(PARAMS, snap.positions_m, snap.velocities_mps, pred, field,
                     rho[None], sigma[None], theta[None], 1.0, cfg.substeps)
        return float(rollout_cost(PARAMS, cfg, ro, pred, snap.velocities_mps, 1.0)[0])

    default = cost(np.full((3, 2), PARAMS.rho), np.full((3, 2), PARAMS.sigma),
                   np.full((3, 2), PARAMS.theta_rad))
    prev = None
    for _ in range(3):
        r, s, t = opt.settings(snap, pred, 1.0)
        assert opt.last_info["searched"]
        assert r.shape == s.shape == t.shape == (3, 2)
        lo, hi = PARAMS.rho_range
        assert np.all((r >= lo - 1e-12) & (r <= hi + 1e-12))
        got = cost(r, s, t)
        assert got <= default + 1e-9
        if prev is not None:
            assert got <= prev + 1e-9   # the warm start is candidate 0
        prev = got


def test_margin_band_is_soft_and_the_buffered_model_hard():
    """√Γ in [1, 1.05) (the rollout's margin above the planner's buffered model) costs,
    but is no violation; √Γ < 1 is one."""
    snap = close_snapshot()
    pred = constant_velocity_prediction(snap, 3, 1.0)
    field = build_field(snap.obstacles, PARAMS.expansion, PARAMS.buffer_m)
    ones = np.ones((3, 3, field.size))
    ro = rollout(PARAMS, snap.positions_m, snap.velocities_mps, pred, field, ones, ones,
                 0.0 * ones, 1.0, 2)
    ro.gamma_real = np.full_like(ro.gamma_real, 4.0)         # far from everything
    ro.gamma_real[1, 0, 2, 0] = 1.02 ** 2                    # in the band
    ro.gamma_real[2, 0, 2, 0] = 0.98 ** 2                    # inside the model
    cfg = RollingConfig(horizon=3)
    j, viol = rollout_cost(PARAMS, cfg, ro, pred, snap.velocities_mps, 1.0, split=True)
    assert viol[0] == viol[1] < viol[2]
    assert j[0] < j[1] < j[0] + cfg.penalty <= j[2]
    hard = rollout_cost(PARAMS, RollingConfig(horizon=3, margin_soft=0.0), ro, pred,
                        snap.velocities_mps, 1.0, split=True)[1]
    assert hard[1] > hard[0]                                 # the old rule: band is hard


def test_no_obstacle_in_range_skips_the_search():
    far = (ObstacleState("far", "sphere", np.array([40e3, 40e3, 1000.0]), np.zeros(3),
                         radius_m=300.0),)
    snap = TeamSnapshot(t_s=0.0, positions_m=START, velocities_mps=np.array([[50.0, 0, 0]] * 3),
                        target_position_m=np.array([3000.0, 0, 0]),
                        target_velocity_mps=np.zeros(3), obstacles=far)
    opt = RollingOptimizer(PARAMS, RollingConfig(horizon=5))
    r, s, t = opt.settings(snap, constant_velocity_prediction(snap, 5, 1.0), 1.0)
    assert not opt.last_info["searched"] and opt.last_info["evaluations"] == 0
    np.testing.assert_array_equal(r, np.full((3, 1), PARAMS.rho))
    np.testing.assert_array_equal(s, np.full((3, 1), PARAMS.sigma))
    np.testing.assert_allclose(t, np.full((3, 1), PARAMS.theta_rad))


def test_same_seed_same_settings():
    snap = close_snapshot()
    pred = constant_velocity_prediction(snap, 3, 1.0)
    runs = []
    for _ in range(2):
        opt = RollingOptimizer(PARAMS, RollingConfig(horizon=3, seed=5))
        runs.append([opt.settings(snap, pred, 1.0) for _ in range(2)])
    for a, b in zip(runs[0], runs[1], strict=True):
        for x, y in zip(a, b, strict=True):
            np.testing.assert_array_equal(x, y)


# ---------------------------------------------------------------- whole scenario (6.4)
ROOT = Path(__file__).resolve().parents[2]
SC64 = ROOT / "configs" / "scenarios" / "paper-6.4.toml"


def fly(sc, n: int):
    """The `companion sim --horizon n` path: simulate's default rolling hook (seed 0)."""
    assert sc.rolling.enabled
    return simulate(sc, horizon=n)


SEEDS = (0, 1, 2, 3)


def fly_seed(sc, n: int, seed: int):
    """`fly` with the rolling search seeded `seed` (RollingConfig.seed), the target
    predicted on its known motion as `companion sim` does."""
    from companion.estimation import known_motion_path
    from companion.planner.rolling import make_settings_fn, scenario_config

    assert sc.target.known
    fn = make_settings_fn(sc, horizon=n, config=scenario_config(sc, n, seed=seed),
                          target_predictor=lambda t, k, dt: known_motion_path(
                              sc.target.motion, t, k, dt))
    return simulate(sc, horizon=n, settings_fn=fn)


def orbit_loops(run, uav: str, after_s: float) -> float:
    """Turns of `uav` round the (true) target after `after_s`: the unwrapped change of its
    bearing from the target, in revolutions."""
    tr, tg = run.uavs[uav], run.target
    t = np.asarray(tr.t_s, dtype=float)
    tgt = np.stack([np.interp(t, tg.t_s, np.asarray(tg.true_m)[:, k]) for k in (0, 1)], axis=1)
    rel = np.asarray(tr.position_m)[:, :2] - tgt
    bearing = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))[t >= after_s]
    return float(abs(bearing[-1] - bearing[0]) / (2.0 * np.pi))


@pytest.fixture(scope="module")
def runs_64_loops():
    """6.4 at N = 1, 3, 5 for search seeds 0..3 (12 runs of 400 s, ≈ 1–2 min): per
    (seed, N) the run's metrics and uav2's turns round the target after t = 100 s.

    Single runs move by several degrees of GS with the seed (docs/rolling.md): the
    claims below hold for every seed where they are robust (eq. (3), no contact) and on
    the share or the mean over the seeds where they are statistical (feasibility, GS)."""
    sc = load_scenario(SC64)
    out = {}
    for s in SEEDS:
        for n in (1, 3, 5):
            run = fly_seed(sc, n, s)
            out[(s, n)] = (run_metrics(run), orbit_loops(run, "uav2", 100.0))
    return out


@pytest.fixture(scope="module")
def runs_64(runs_64_loops):
    return {k: v[0] for k, v in runs_64_loops.items()}


@pytest.mark.slow
@pytest.mark.parametrize("n", [3, 5])
def test_64_rolling_is_feasible_over_the_seeds(runs_64, n):
    """eq. (3) at every sample for every seed, no UAV ever at the true surface, and the
    whole team feasible (clearance ≥ buffer from every true surface, spacing) in at
    least 3 of the 4 seeds."""
    for s in SEEDS:
        m = runs_64[(s, n)]
        eq3 = [v for u in m["uav"].values() for v in u["violations"]
               if not v["what"].startswith("clearance")]
        assert not eq3, (s, eq3)
        assert min(u["min_clearance_m"] for u in m["uav"].values()) > 0.0, s
    assert sum(runs_64[(s, n)]["feasible"] for s in SEEDS) >= len(SEEDS) - 1, [
        [u["violations"] for u in runs_64[(s, n)]["uav"].values()]
        + runs_64[(s, n)]["spacing_violations"] for s in SEEDS]


def _mean_over_seeds(runs, n, key):
    return float(np.mean([runs[(s, n)]["uav"]["uav2"][key] for s in SEEDS]))


@pytest.mark.slow
def test_64_one_step_is_rougher_and_mean_gs_falls_with_n(runs_64):
    """uav2's GS mean over the seeds is highest at N = 1. Over search seeds 0–31
    (docs/rolling.md, Results) GS is 31.3 / 29.4 / 29.4 / 27.0° at N = 1 / 3 / 5 / 7,
    paired GS(1) − GS(3) +1.9 ± 0.9°, GS(1) − GS(5) +2.0 ± 0.9°, GS(1) − GS(7)
    +4.3 ± 1.0°; N = 3 and 5 do not differ (+0.1 ± 0.9°), so no order between them and
    no margin is asserted (seeds 0–3 alone gave N = 5 a lucky 25.3°)."""
    gs = {n: _mean_over_seeds(runs_64, n, "global_smoothness_deg") for n in (1, 3, 5)}
    assert gs[1] > gs[3] and gs[1] > gs[5], gs


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason="LS is the mean turn per ΔT over the 400 s run; "
                   "a longer horizon puts uav2 on the standoff orbit (≈ 4.9° per ΔT) sooner, "
                   "which adds turning: LS does not fall with N (issue 3; docs/rolling.md "
                   "'LS and the horizon')")
def test_64_mean_ls_falls_with_n(runs_64):
    ls = {n: _mean_over_seeds(runs_64, n, "local_smoothness_deg") for n in (1, 3, 5)}
    assert ls[1] > ls[3] > ls[5], ls


@pytest.mark.slow
def test_64_longer_horizon_reaches_the_standoff_orbit_sooner(runs_64_loops):
    """The reason LS does not fall (docs/rolling.md "LS and the horizon"): over the seeds,
    uav2 circles the target more often after t = 100 s the longer the horizon."""
    loops = {n: float(np.mean([runs_64_loops[(s, n)][1] for s in SEEDS])) for n in (1, 3, 5)}
    assert loops[1] < loops[3] < loops[5], loops


@pytest.mark.slow
def test_same_scenario_and_seed_give_identical_trajectory_csv(tmp_path):
    sc = load_scenario(SC64, overrides={"scenario.duration_s": "80"})
    for k in (0, 1):
        write_run(fly(sc, 3), tmp_path / f"r{k}")
    # every column but planning_ms (a wall-clock measurement, by the run-output spec)
    a, b = ([ln.rsplit(",", 1)[0] for ln in (tmp_path / f"r{k}" / "trajectory.csv")
             .read_text().splitlines()] for k in (0, 1))
    assert a[0].endswith("turn_rate_dps") and len(a) > 200
    assert a == b


# ---------------------------------------------------------------- cost-to-go probe (6.2)
TRAP = ROOT / "configs" / "scenarios" / "paper-6.2-trap.toml"


def trap_snapshot(along_m: float) -> tuple[PlannerParams, TeamSnapshot]:
    sc = load_scenario(TRAP)
    obs = tuple(ObstacleState(o.id, "sphere", np.asarray(o.motion.position_m(0.0)),
                              np.zeros(3), radius_m=o.radius_m) for o in sc.obstacles)
    pos = np.array([[along_m / np.sqrt(2), along_m / np.sqrt(2), 500.0]])
    snap = TeamSnapshot(t_s=0.0, positions_m=pos, velocities_mps=np.array([[35.4, 35.4, 0.0]]),
                        target_position_m=np.array([4000.0, 4000.0, 500.0]),
                        target_velocity_mps=np.zeros(3), obstacles=obs)
    return PlannerParams.from_scenario(sc), snap


def test_probe_sees_the_trap_the_short_rollout_cannot():
    """1.5 km in front of the cup, θ = 0 and θ = π/2 look alike over N = 5 steps; the
    probe's cost-to-go tells them apart (θ = 0 runs into the back wall)."""
    prm, snap = trap_snapshot(1500.0)
    cfg = RollingConfig(horizon=5)
    pred = constant_velocity_prediction(snap, 5, 1.0)
    field = build_field(snap.obstacles, prm.expansion, prm.buffer_m)
    w = field.size
    theta = np.array([0.0, np.pi / 2])[:, None, None] * np.ones((2, 1, w))
    ones = np.ones((2, 1, w))
    n_probe = int(np.ceil(cfg.probe_length_m / cfg.probe_step_m))
    short = rollout(prm, snap.positions_m, snap.velocities_mps, pred, field, ones, ones,
                    theta, 1.0, cfg.substeps)
    j_short = rollout_cost(prm, cfg, short, pred, snap.velocities_mps, 1.0)
    assert abs(j_short[0] - j_short[1]) < 1.0          # no visible difference in N steps
    probed = rollout(prm, snap.positions_m, snap.velocities_mps, pred, field, ones, ones,
                     theta, 1.0, cfg.substeps, probe_steps=n_probe,
                     probe_dt_s=cfg.probe_step_m / prm.v0_mps)
    inside = (probed.gamma_probe < 1.0).sum(axis=(1, 2, 3))   # probe points in the model
    assert inside[0] >= 3 * max(inside[1], 1), inside   # θ = 0 runs along into the wall
    assert probed.probe_m[1, 0, -1, 2] > 1000.0         # θ = π/2 climbs over it
    j = rollout_cost(prm, cfg, probed, pred, snap.velocities_mps, 1.0)
    assert j[1] + 10.0 < j[0]


def test_search_on_the_trap_approach_turns_theta_upwards():
    prm, snap = trap_snapshot(1500.0)
    opt = RollingOptimizer(prm, RollingConfig(horizon=5, seed=3))
    pred = constant_velocity_prediction(snap, 5, 1.0)
    for _ in range(3):
        _, _, theta = opt.settings(snap, pred, 1.0)
    near = theta[0][np.abs(theta[0]) > 0]   # the obstacles in reach (tuned or following)
    assert near.size and np.all(np.sin(near) > 0.5), theta   # θ ∈ (π/6, 5π/6): climb
