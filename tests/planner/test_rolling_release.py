"""Releasing an obstacle from the rolling search: its searched ρ, σ, θ relax to the
defaults at exp(−ΔT/τ) per ΔT (θ on the short arc) instead of jumping back, and a pair
searched again starts from where it was released (`rolling_release`, RollingConfig.release_s,
scenario key `rolling.release_s`)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from companion.errors import CompanionError
from companion.estimation.prediction import constant_velocity_prediction
from companion.planner.obstacles import ObstacleState, build_field
from companion.planner.params import PlannerParams
from companion.planner.planner import TeamSnapshot
from companion.planner.rolling import (
    RollingConfig,
    RollingOptimizer,
    make_settings_fn,
    rollout,
    rollout_cost,
)
from companion.planner.rolling_release import SETTLED, release
from companion.scenario import load_scenario

PARAMS = PlannerParams(buffer_m=60.0)
SPHERE = ObstacleState("sphere", "sphere", np.array([900.0, 0.0, 1000.0]), np.zeros(3),
                       radius_m=300.0)


def snap_at(x_m: float, t_s: float = 0.0) -> TeamSnapshot:
    """One UAV at (x_m, −450, 1000) flying +x past the sphere (centre x = 900 m)."""
    return TeamSnapshot(t_s=t_s, positions_m=np.array([[x_m, -450.0, 1000.0]]),
                        velocities_mps=np.array([[50.0, 0.0, 0.0]]),
                        target_position_m=np.array([5000.0, 0.0, 0.0]),
                        target_velocity_mps=np.zeros(3), obstacles=(SPHERE,))


def settings(opt: RollingOptimizer, snap: TeamSnapshot) -> np.ndarray:
    r, s, t = opt.settings(snap, constant_velocity_prediction(snap, opt.config.horizon, 1.0),
                           1.0)
    return np.stack([r[0, 0], s[0, 0], t[0, 0]])


def scaled(opt: RollingOptimizer, x: np.ndarray) -> np.ndarray:
    return opt._to_z(x)


def test_release_moves_each_pair_toward_the_defaults_by_the_decay_factor():
    z_def = np.array([0.5, 0.5, 0.5])
    held = {(0, "a"): np.array([0.9, 0.1, 0.7]), (1, "a"): np.array([0.2, 0.2, 0.2]),
            (0, "gone"): np.array([0.9, 0.9, 0.9])}
    out = release(held, searched={(1, "a")}, present={"a"}, z_default=z_def, dt_s=1.0,
                  release_s=5.0, theta_wraps=False)
    assert set(out) == {(0, "a")}            # searched pairs and absent obstacles: not released
    k = math.exp(-1.0 / 5.0)
    np.testing.assert_allclose(out[(0, "a")], z_def + (held[(0, "a")] - z_def) * k)
    assert release(held, set(), {"a", "gone"}, z_def, 1.0, 0.0, False) == {}   # τ = 0: defaults


def test_release_turns_theta_on_the_short_arc_when_theta_wraps():
    z_def = np.array([0.5, 0.5, 0.95])       # θ just below +π
    held = {(0, "a"): np.array([0.5, 0.5, 0.05])}      # θ just above −π: 0.1 of a turn away
    got = release(held, set(), {"a"}, z_def, 1.0, 5.0, theta_wraps=True)[(0, "a")]
    k = math.exp(-1.0 / 5.0)
    assert got[2] == pytest.approx(0.05 - 0.1 * (1.0 - k))    # toward ±π (then through it)
    lin = release(held, set(), {"a"}, z_def, 1.0, 5.0, theta_wraps=False)[(0, "a")]
    assert lin[2] == pytest.approx(0.95 - 0.9 * k)


def test_a_settled_pair_is_dropped():
    z_def = np.array([0.5, 0.5, 0.5])
    held = {(0, "a"): z_def + SETTLED / 2}
    assert release(held, set(), {"a"}, z_def, 1.0, 5.0, False) == {}


@pytest.mark.parametrize("release_s", [0.0, 5.0])
def test_leaving_the_search_hands_the_values_back_gradually(release_s):
    """Beside the sphere the search moves its values off the defaults; once the UAV is
    out of reach they relax at exp(−ΔT/τ) per ΔT (τ = 0: the defaults at once, the
    old rule) and reach the defaults in the end."""
    opt = RollingOptimizer(PARAMS, RollingConfig(horizon=3, release_s=release_s, seed=2))
    near = settings(opt, snap_at(500.0))
    assert opt.last_info["searched"]
    z_near, z_def = scaled(opt, near), opt._default_z
    assert np.max(np.abs(z_near - z_def)) > 0.05          # the search moved them
    far = settings(opt, snap_at(30e3))                     # the sphere out of every reach
    assert not opt.last_info["searched"]
    if release_s == 0.0:
        np.testing.assert_allclose(far, [PARAMS.rho, PARAMS.sigma, PARAMS.theta_rad])
        return
    d = z_near - z_def
    if opt._theta_wraps:
        d[2] = (d[2] + 0.5) % 1.0 - 0.5
    want = z_def + d * math.exp(-1.0 / release_s)
    want[2] %= 1.0
    np.testing.assert_allclose(scaled(opt, far), want, atol=1e-12)
    for _ in range(60):                                     # 12 τ
        far = settings(opt, snap_at(30e3))
    np.testing.assert_allclose(far, [PARAMS.rho, PARAMS.sigma, PARAMS.theta_rad])
    assert opt._held == {}


def test_a_pair_searched_again_starts_from_its_released_values():
    """Candidate 0 of the search is the warm start: back in reach after a release, the
    result is never worse than flying on with the released values."""
    cfg = RollingConfig(horizon=3, release_s=5.0, seed=4, population=16)
    opt = RollingOptimizer(PARAMS, cfg)
    settings(opt, snap_at(500.0))
    settings(opt, snap_at(30e3))
    held = opt._from_z(opt._held[(0, "sphere")])
    back = snap_at(500.0)
    pred = constant_velocity_prediction(back, 3, 1.0)
    field = build_field(back.obstacles, PARAMS.expansion, PARAMS.buffer_m)

    def cost(x):
        ro = rollout(PARAMS, back.positions_m, back.velocities_mps, pred, field,
                     np.full((1, 1, 1), x[0]), np.full((1, 1, 1), x[1]),
                     np.full((1, 1, 1), x[2]), 1.0, cfg.substeps)
        return float(rollout_cost(PARAMS, cfg, ro, pred, back.velocities_mps, 1.0)[0])

    got = settings(opt, back)
    assert opt.last_info["searched"]
    assert cost(got) <= cost(np.array(held, dtype=float)) + 1e-9


def test_config_rejects_a_negative_release_time():
    with pytest.raises(ValueError, match="release_s"):
        RollingConfig(release_s=-1.0)


ROOT = Path(__file__).resolve().parents[2]


def test_scenario_key_reaches_the_search(tmp_path):
    sc = load_scenario(ROOT / "configs" / "scenarios" / "paper-6.4.toml",
                       overrides={"rolling.release_s": "12.5"})
    assert sc.rolling.release_s == 12.5
    assert make_settings_fn(sc).optimizer.config.release_s == 12.5
    assert load_scenario(ROOT / "configs" / "scenarios" / "paper-6.4.toml").rolling.release_s == 5.0
    with pytest.raises(CompanionError, match=r"rolling\.release_s"):
        load_scenario(ROOT / "configs" / "scenarios" / "paper-6.4.toml",
                      overrides={"rolling.release_s": "-2"})
