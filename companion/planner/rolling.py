"""Rolling (receding-horizon) optimisation of section 5.2: tune ρ_w, σ_w, θ_w every ΔT.

Owns `RollingConfig`, `rollout` (the N-step LGVF + IIFDS + cooperation rollout of a
batch of candidate parameter sets, eq. (3) at every sub-step), `rollout_cost` (J),
`RollingOptimizer` (the warm-started batched search) and `make_settings_fn` (the
`settings_fn(snapshot) -> AvoidanceSettings` hook of the simulation and the runtime).
World prediction: `companion.estimation.prediction`; the cost-to-go probe:
`companion.planner.rolling_probe`.

The rollout is the planner with a leading batch axis B on the planner's own functions:
leader first, each follower with cluster keeping (eq. 25) on the planned ū_j, j < i, the
earlier UAVs as virtual spheres, saturation to v_max, `limit_velocity` (eq. 3).

Decisions (docs/rolling.md):
- J_i = Σ_j [w1 ln(1 + V_d/R⁴) + w2 (Δψ/(ω_max ΔT))² + w3 ((Δγ)² + γ²)/γ_max²
  + w4 ((v − v_i)/v_i)²] + penalty · (clearance, spacing, eq. (3) violations)
  (+ the probe's cost-to-go with `guidance = "goal"`). ln: far from the target V_d/R⁴
  swamps every smoothness term; γ²: no steep dive at constant γ for free.
- Variables: per UAV its `max_obstacles_per_uav` nearest obstacles in reach, (ln ρ,
  ln σ, θ) scaled to [0, 1]; other obstacles in reach follow the UAV's nearest one
  (`follow_lead`). One batch of `population` candidates per ΔT: 0 the warm start, 1 the
  defaults (never worse than either), while probing a coarse θ grid, the rest Gaussian
  with a spread carried between steps; each Gaussian candidate moves one UAV's entries
  (`blockwise`), so its cost change is that UAV's doing. No obstacle in reach: no search.
- Hard constraints: the buffered model (√Γ < 1), eq. (3), spacing; the rollout's 5 %
  margin band above the model is soft (`margin_soft`).
- `mode = "joint"` (default) on J = Σ J_i; `"leader_first"` UAV by UAV.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.estimation.prediction import (
    Prediction,
    predict_world,
)
from companion.planner.cooperation import cluster_velocity, saturate, virtual_centers
from companion.planner.iifds import modulate
from companion.planner.lgvf import goal_velocity, lgvf_velocity, moving_target_velocity
from companion.planner.limits import limit_velocity, wrap_angle
from companion.planner.obstacles import (
    ObstacleField,
    ObstacleState,
    build_field,
    gamma,
    virtual_spheres,
)
from companion.planner.params import PlannerParams
from companion.planner.phase import phase_angles, phase_speeds
from companion.planner.rolling_probe import probe, probe_cost

FloatArray = NDArray[np.float64]
MODES = ("leader_first", "joint")


@dataclass(frozen=True)
class RollingConfig:
    """Search and cost settings (weights w1..w4 of J, penalty for violations)."""

    horizon: int = 5
    population: int = 48
    iterations: int = 1
    elite: int = 8
    substeps: int = 2
    mode: str = "joint"
    w_lyapunov: float = 1.0
    w_turn: float = 1.0
    w_gamma: float = 1.0
    w_gamma_abs: float = 1.0
    w_speed: float = 0.2
    w_near_limits: float = 0.0
    turn_soft: float = 0.65
    speed_soft_mps: float = 3.5
    penalty: float = 1e3
    gamma_margin: float = 1.05
    margin_soft: float = 100.0
    spacing_margin_m: float = 0.0
    max_obstacles_per_uav: int = 2
    probe_length_m: float = 2500.0
    probe_step_m: float = 200.0
    probe_with_lgvf: bool = False
    w_probe_progress: float = 10.0
    probe_penalty: float = 10.0
    theta_grid: int = 8
    hold_margin: float = 0.0
    follow_lead: bool = True
    init_std: float = 0.25
    min_std: float = 0.03
    blockwise: bool = True
    speed_scale_range: tuple[float, float] = (1.0, 1.0)
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"RollingConfig.horizon must be an integer ≥ 1, got {self.horizon}")
        if self.mode not in MODES:
            raise ValueError(f"RollingConfig.mode must be one of {MODES}, got {self.mode!r}")
        if self.population < 2 or self.iterations < 1 or not 1 <= self.elite <= self.population:
            raise ValueError("RollingConfig: need population ≥ 2, iterations ≥ 1, "
                             "1 ≤ elite ≤ population")
        if self.substeps < 1:
            raise ValueError(f"RollingConfig.substeps must be ≥ 1, got {self.substeps}")
        if self.probe_length_m < 0 or not self.probe_step_m > 0 or self.theta_grid < 0:
            raise ValueError("RollingConfig: need probe_length_m ≥ 0, probe_step_m > 0, "
                             "theta_grid ≥ 0")
        lo_v, hi_v = self.speed_scale_range
        if not 0.0 < lo_v <= 1.0 <= hi_v:
            raise ValueError(f"RollingConfig.speed_scale_range must be (lo, hi) with "
                             f"0 < lo ≤ 1 ≤ hi, got {self.speed_scale_range!r}")
        if self.hold_margin < 0:
            raise ValueError(f"RollingConfig.hold_margin must be ≥ 0, got {self.hold_margin}")


@dataclass
class Rollout:
    """Result of `rollout` for B candidates, U UAVs, S = N·substeps sub-steps.

    positions_m (B, U, S+1, 3) (index 0 = now), speeds_cmd_mps (B, U, S) the
    commanded speeds, speeds_law_mps the phase law v_i (None: no speed scale, equal to
    speeds_cmd_mps), gamma_real (B, U, S, W) Γ of the real obstacles' model at each sub-step;
    probe_m (B, U, L+1, 3) the cost-to-go probe from the plan's end (index 0 = the end)
    and gamma_probe (B, U, L, W) Γ along it (L = 0: no probe).
    """

    positions_m: FloatArray
    speeds_cmd_mps: FloatArray
    gamma_real: FloatArray
    probe_m: FloatArray
    gamma_probe: FloatArray
    speeds_law_mps: FloatArray | None = None


def _phase_speeds(p: PlannerParams, phi: FloatArray, gains: FloatArray,
                  n_team: int) -> FloatArray:
    """Eqs. (14)/(15) for the first U ≤ n_team UAVs of a team of n_team (φ_D = 2π/n_team).

    The chain only looks backwards, so the first U speeds equal `phase_speeds` of the
    whole team; this form lets leader-first stages roll out a prefix of the team.
    """
    if phi.shape[-1] == n_team:
        return phase_speeds(phi, gains, p.v0_mps, p.standoff_radius_m, p.v_min_mps,
                            p.v_max_mps)
    e = np.mod(np.diff(phi, axis=-1) - 2.0 * np.pi / n_team + np.pi, 2.0 * np.pi) - np.pi
    drop = np.cumsum(gains * e, axis=-1)
    rates = p.v0_mps / p.standoff_radius_m - np.concatenate(
        [np.zeros(phi.shape[:-1] + (1,)), drop], axis=-1)
    return np.clip(p.standoff_radius_m * rates, p.v_min_mps, p.v_max_mps)


def rollout(params: PlannerParams, positions_m: FloatArray, velocities_mps: FloatArray,
            pred: Prediction, real: ObstacleField, rho: FloatArray, sigma: FloatArray,
            theta: FloatArray, dt_s: float, substeps: int, n_uavs: int | None = None,
            probe_steps: int = 0, probe_dt_s: float = 2.0,
            speed_scale: FloatArray | None = None) -> Rollout:
    """Fly the first `n_uavs` UAVs N = len(pred) − 1 steps for B candidate settings.

    positions/velocities (U, 3) now; rho/sigma/theta (B, U, W) per UAV, per real obstacle.
    probe_steps > 0: then follow each UAV's own guided, modulated streamline from the
    plan's end (`probe`) as the cost-to-go's evidence. speed_scale (B, U) or None: the
    LGVF speed is clip(s · v_i) as in `Planner` (AvoidanceSettings.speed_scale).
    """
    p = params
    u_n = positions_m.shape[0] if n_uavs is None else n_uavs
    b = rho.shape[0]
    steps = pred.target_m.shape[0] - 1
    k_sub = int(substeps)
    h = dt_s / k_sub
    n_sub = steps * k_sub
    pos = np.broadcast_to(positions_m[:u_n], (b, u_n, 3)).copy()
    vel = np.broadcast_to(velocities_mps[:u_n], (b, u_n, 3)).copy()
    path = np.empty((b, u_n, n_sub + 1, 3))
    path[:, :, 0] = pos
    speeds_out = np.empty((b, u_n, n_sub))
    scale = None if speed_scale is None else speed_scale[:, :u_n]
    law_out = None if scale is None else np.empty((b, u_n, n_sub))
    w_real = real.size
    gam_out = np.zeros((b, u_n, n_sub, w_real))
    gains = np.asarray(p.phase_gains[: max(u_n - 1, 0)], dtype=np.float64)
    n_team = positions_m.shape[0]
    v_range = p.virtual_range_factor * p.d_safe_m
    tmpl = [real.concat(virtual_spheres(np.zeros((i, 3)), np.zeros((i, 3)), p.d_safe_m,
                                        [f"uav{j}" for j in range(i)])) for i in range(u_n)]
    d_rho = np.full((b, u_n - 1), p.rho) if u_n > 1 else None
    d_sig = np.full((b, u_n - 1), p.sigma) if u_n > 1 else None
    d_th = np.full((b, u_n - 1), p.theta_rad) if u_n > 1 else None
    for s in range(n_sub):
        j, frac = divmod(s, k_sub)
        a = frac / k_sub
        tgt = (1 - a) * pred.target_m[j] + a * pred.target_m[j + 1]
        tvel = pred.target_vel_mps[j]
        ocen = (1 - a) * pred.obstacle_m[j] + a * pred.obstacle_m[j + 1]     # (W, 3)
        ovel = pred.obstacle_vel_mps[j]
        rel = pos - tgt
        spd = _phase_speeds(p, phase_angles(rel), gains, n_team)
        law = spd
        if scale is not None and p.guidance != "goal":
            spd = np.clip(spd * scale, p.v_min_mps, p.v_max_mps)
        if p.guidance == "goal":
            spd = np.full((b, u_n), p.v0_mps)
            ub = goal_velocity(rel, spd)
        else:
            # as Planner._guidance: no positive root of eq. (10) at or below the target's
            # speed → command v_max
            t_speed = math.hypot(tvel[0], tvel[1])
            if t_speed > 0.0:
                spd = np.where(spd <= t_speed, p.v_max_mps, spd)
                law = np.where(law <= t_speed, p.v_max_mps, law)
            heading = np.arctan2(vel[..., 1], vel[..., 0])
            ub = lgvf_velocity(rel, spd, p.standoff_radius_m, p.height_m, p.height_gain,
                               heading)
            if t_speed > 0.0:
                ub = moving_target_velocity(ub, tvel, spd)
        ubar = np.zeros((b, u_n, 3))
        center_real = real.center_m + (ocen - pred.obstacle_m[0])            # (W, 3)
        for i in range(u_n):
            u_i = cluster_velocity(i, pos, ubar, ub[:, i], p.d_inf_m, p.delta_d_m,
                                   p.v0_mps, p.v_max_mps)
            virt = pos[:, :i]
            if i:   # the planner's rule: inactive spheres are parked out of reach
                virt, _ = virtual_centers(pos[:, i], u_i, pos[:, :i], ubar[:, :i], v_range)
            cen = np.concatenate([np.broadcast_to(center_real, (b, w_real, 3)), virt], axis=1)
            vv = np.concatenate([np.broadcast_to(ovel, (b, w_real, 3)), ubar[:, :i]], axis=1)
            fld = tmpl[i].moved(cen, vv)             # (B, W+i, 3) batched
            if i:
                r_i = np.concatenate([rho[:, i], d_rho[:, :i]], axis=1)      # type: ignore[index]
                s_i = np.concatenate([sigma[:, i], d_sig[:, :i]], axis=1)    # type: ignore[index]
                t_i = np.concatenate([theta[:, i], d_th[:, :i]], axis=1)     # type: ignore[index]
            else:
                r_i, s_i, t_i = rho[:, 0], sigma[:, 0], theta[:, 0]
            ubar[:, i] = saturate(modulate(pos[:, i], u_i, fld, r_i, s_i, t_i,  # type: ignore[arg-type]
                                           p.method, p.moving_decay), p.v_max_mps)
        vel = limit_velocity(vel, ubar, h, p.limits, pos[..., 2])
        pos = pos + vel * h
        path[:, :, s + 1] = pos
        speeds_out[:, :, s] = spd
        if law_out is not None:
            law_out[:, :, s] = spd if p.guidance == "goal" else law
    if w_real:  # clearance at the end of every sub-step, obstacles moved on: one call
        f = np.arange(1, n_sub + 1, dtype=np.float64) / k_sub               # (S,) in ΔT
        j2 = np.minimum(np.floor(f).astype(int), steps - 1)
        a2 = (f - j2)[:, None, None]
        c2 = (1 - a2) * pred.obstacle_m[j2] + a2 * pred.obstacle_m[j2 + 1]  # (S, W, 3)
        cen = real.center_m + (c2 - pred.obstacle_m[0])
        gam_out = gamma(real.moved(cen, np.broadcast_to(real.velocity_mps, cen.shape)),
                        path[:, :, 1:])                                      # (B, U, S, W)
    probe_m, gam_probe = probe(p, pos, vel, pred, real, rho, sigma, theta,
                               probe_steps, probe_dt_s)
    return Rollout(path, speeds_out, gam_out, probe_m, gam_probe, law_out)


def rollout_cost(params: PlannerParams, cfg: RollingConfig, ro: Rollout, pred: Prediction,
                 velocities_mps: FloatArray, dt_s: float, only: int | None = None,
                 split: bool = False) -> Any:
    """J per candidate (B,): Σ over UAVs (or UAV `only`) of J_i, plus penalties, plus
    the cost-to-go of the probe when the rollout has one (`probe_cost`). split: return
    (J, violations (B,)) — the hard-constraint part before its penalty factor."""
    p = params
    k = cfg.substeps
    samp = ro.positions_m[:, :, ::k]                                         # (B, U, N+1, 3)
    n_c = samp.shape[2] - 1
    b, u_n = samp.shape[:2]
    v0 = np.asarray(velocities_mps[:u_n], dtype=np.float64)
    prev = samp[:, :, :1] - v0[None, :, None, :] * dt_s
    pts = np.concatenate([prev, samp], axis=2)                               # (B, U, N+2, 3)
    seg = np.diff(pts, axis=2)                                               # (B, U, N+1, 3)
    dxy = np.hypot(seg[..., 0], seg[..., 1])
    psi = np.arctan2(seg[..., 1], seg[..., 0])
    gam = np.arctan2(seg[..., 2], dxy)
    dpsi = wrap_angle(np.diff(psi, axis=2))                                  # (B, U, N)
    dgam = np.diff(gam, axis=2)
    speed = dxy[..., 1:] / dt_s
    # w4 compares with the phase law v_i, not the scaled command: the scale is not free
    v_law = ro.speeds_cmd_mps if ro.speeds_law_mps is None else ro.speeds_law_mps
    v_cmd = np.maximum(v_law[:, :, ::k][:, :, :n_c], 1e-3)
    rel = samp[:, :, 1:] - pred.target_m[None, None, 1:n_c + 1]
    r2 = rel[..., 0] ** 2 + rel[..., 1] ** 2
    big_r2 = p.standoff_radius_m ** 2
    vd = 0.5 * (r2 - big_r2) ** 2 + 0.5 * (rel[..., 2] ** 2 - p.height_m ** 2) ** 2
    om = p.omega_max_rad_s * dt_s
    g_max = max(abs(p.limits.gamma_min_rad), abs(p.limits.gamma_max_rad))
    if p.guidance == "goal":   # sink flow to a point: the distance to it replaces V_d
        vd = (r2 + rel[..., 2] ** 2) ** 2
    j_i = (cfg.w_lyapunov * np.log1p(vd / big_r2 ** 2).sum(axis=-1)
           + (cfg.w_turn * (dpsi / om) ** 2
           + cfg.w_gamma * ((dgam / g_max) ** 2 + cfg.w_gamma_abs * (gam[..., 1:] / g_max) ** 2)
           + cfg.w_speed * ((speed - v_cmd) / v_cmd) ** 2).sum(axis=-1))     # (B, U)
    lim = p.limits
    if cfg.w_near_limits:   # soft walls inside eq. (3)'s turn-rate and speed limits
        turn_x = np.maximum(np.abs(dpsi) / om - cfg.turn_soft, 0.0) / (1.0 - cfg.turn_soft)
        lo, hi = lim.v_min_mps + cfg.speed_soft_mps, lim.v_max_mps - cfg.speed_soft_mps
        v_x = np.maximum(np.maximum(lo - speed, speed - hi), 0.0) / cfg.speed_soft_mps
        j_i = j_i + cfg.w_near_limits * (turn_x ** 2 + v_x ** 2).sum(axis=-1)
    viol = (np.maximum(np.abs(dpsi) - om, 0.0) / om
            + np.maximum(np.maximum(gam[..., 1:] - lim.gamma_max_rad,
                                    lim.gamma_min_rad - gam[..., 1:]), 0.0) / g_max
            + np.maximum(np.maximum(speed - lim.v_max_mps, lim.v_min_mps - speed), 0.0)
            / lim.v_max_mps).sum(axis=-1)
    if ro.gamma_real.shape[-1]:
        # Γ < 1 inside the planner's buffered model: sqrt(Γ) ~ distance ratio
        # the rollout is coarser than the flown path: keep a margin (√Γ ~ distance ratio)
        root = np.sqrt(np.minimum(ro.gamma_real, 4.0))
        if cfg.margin_soft:   # only the model itself is hard; the margin band is soft
            band = np.clip(cfg.gamma_margin - root, 0.0, cfg.gamma_margin - 1.0)
            j_i = j_i + cfg.margin_soft * (10.0 * band.sum(axis=(-1, -2))
                                           + (band > 0).sum(axis=(-1, -2)))
            inside = np.maximum(1.0 - root, 0.0)
        else:
            inside = np.maximum(cfg.gamma_margin - root, 0.0)
        viol = viol + 10.0 * inside.sum(axis=(-1, -2)) + (inside > 0).sum(axis=(-1, -2))
    if u_n > 1:
        dij = np.linalg.norm(samp[:, :, None, 1:] - samp[:, None, :, 1:], axis=-1)
        iu, ju = np.triu_indices(u_n, 1)
        dd = dij[:, iu, ju]                                                  # (B, P, N)
        pair = (np.maximum(p.d_safe_m + cfg.spacing_margin_m - dd, 0.0) / p.d_safe_m
                + np.maximum(dd - p.d_inf_m, 0.0) / p.d_inf_m).sum(axis=-1)
        per_uav = pair @ (ju[:, None] == np.arange(u_n)[None, :])            # blame the follower
        viol = viol + per_uav
    if ro.gamma_probe.shape[-2] and ro.gamma_probe.shape[-1]:
        j_i = j_i + probe_cost(p, ro.probe_m, ro.gamma_probe, pred.target_m[-1],
                               cfg.probe_length_m, cfg.probe_penalty, cfg.w_probe_progress)
    total = j_i + cfg.penalty * viol
    if only is not None:
        total, viol = total[:, only], viol[:, only]
    else:
        total, viol = total.sum(axis=1), viol.sum(axis=1)
    return (total, viol) if split else total


def _relevance(pos: FloatArray, field: ObstacleField, pred: Prediction, reach_m: float,
               top_k: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_], NDArray[np.intp],
                                    FloatArray]:
    """(near, tune, lead, dist): near, tune (U, W): obstacle w is within `reach_m` of UAV i
    (approximate distance to its model surface, (√Γ − 1)·min axis, at any predicted
    time), it is one of the `top_k` nearest such obstacles of UAV i (the ones whose ρ, σ,
    θ are searched); lead[i] is UAV i's nearest obstacle; dist (U, W) that distance."""
    u_n, w = pos.shape[0], field.size
    if w == 0:
        empty = np.zeros((u_n, 0), dtype=bool)
        return empty, empty, np.zeros(u_n, dtype=np.intp), np.zeros((u_n, 0))
    centers = field.center_m + (pred.obstacle_m - pred.obstacle_m[:1])      # (N+1, W, 3)
    g = gamma(field.moved(centers, np.broadcast_to(field.velocity_mps, centers.shape)),
              pos[:, None, :])                                               # (U, N+1, W)
    dist = np.min((np.sqrt(g) - 1.0), axis=1) * np.min(field.axes_m, axis=-1)
    near = dist <= reach_m
    rank = np.argsort(np.argsort(dist, axis=1, kind="stable"), axis=1, kind="stable")
    return near, near & (rank < top_k), np.argmin(dist, axis=1), dist


class RollingOptimizer:
    """The receding-horizon search; call `settings(snap, pred, dt_s)` once per ΔT."""

    def __init__(self, params: PlannerParams, config: RollingConfig | None = None) -> None:
        self.params = params
        self.config = config or RollingConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._warm: dict[tuple[int, str], tuple[FloatArray, FloatArray]] = {}
        self._warm_speed: dict[int, tuple[FloatArray, FloatArray]] = {}
        # AvoidanceSettings.speed_scale of the last `settings` call (None: the phase law)
        self.last_speed_scale: FloatArray | None = None
        lo_v, hi_v = self.config.speed_scale_range
        self._tune_speed = hi_v > lo_v and params.guidance != "goal"
        self._speed_z0 = (1.0 - lo_v) / (hi_v - lo_v) if self._tune_speed else 0.0
        self.last_info: dict[str, Any] = {}
        lo_r, hi_r = params.rho_range
        lo_s, hi_s = params.sigma_range
        self._lo = np.array([math.log(lo_r), math.log(lo_s), params.theta_range_rad[0]])
        self._hi = np.array([math.log(hi_r), math.log(hi_s), params.theta_range_rad[1]])
        self._default_z = self._to_z(np.array([params.rho, params.sigma, params.theta_rad]))
        # θ spans the whole circle (Table 2): sampled θ wraps instead of piling up at ±π
        self._theta_wraps = params.theta_range_rad[1] - params.theta_range_rad[0] >= (
            2.0 * math.pi - 1e-9)
        g = self.config.theta_grid
        self._theta_grid = (np.arange(g) / g if self._theta_wraps
                            else np.linspace(0.0, 1.0, g))  # z of the coarse θ grid

    def _to_z(self, x: FloatArray) -> FloatArray:
        y = np.array([math.log(x[0]), math.log(x[1]), x[2]])
        return np.clip((y - self._lo) / (self._hi - self._lo), 0.0, 1.0)

    def _from_z(self, z: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        y = self._lo + np.clip(z, 0.0, 1.0) * (self._hi - self._lo)
        return np.exp(y[..., 0]), np.exp(y[..., 1]), y[..., 2]

    def _search(self, z0: FloatArray, std0: FloatArray, mask: NDArray[np.bool_],
                evaluate: Callable[[FloatArray], tuple[FloatArray, FloatArray]],
                probing: bool = False, z_default: FloatArray | None = None
                ) -> tuple[FloatArray, FloatArray, float, int]:
        """Cross-entropy search over the entries of z (U, W, 3) where mask (U, W).

        Candidate 0 is z0 (the warm start), candidate 1 the scenario defaults (z_default
        (U, W, 3), else `_default_z` everywhere), the rest
        Gaussian around the running mean; returns (best z, next std, best J, #evals).
        """
        cfg = self.config
        idx = np.nonzero(mask)
        mean = z0[idx]                                                       # (D, 3)
        std = std0[idx]
        best_z, best_j, n_eval = mean.copy(), math.inf, 0
        owner = idx[0]                                                       # (D,) UAV
        blocks = np.unique(owner)
        # blockwise: sampled candidate k moves only UAV blocks[k % U]'s entries, so its
        # cost difference is that UAV's (and its followers') doing, not another's noise
        moved = (owner[None, :] == blocks[np.arange(cfg.population) % blocks.size][:, None]
                 if cfg.blockwise else np.ones((cfg.population, owner.size), dtype=bool))
        for it in range(cfg.iterations):
            cand = mean[None] + std[None] * self._rng.standard_normal(
                (cfg.population,) + mean.shape)
            cand = np.where(moved[..., None], cand, mean[None])
            if probing and self._theta_wraps:   # free to go round to the other side
                cand[..., 2] = np.mod(cand[..., 2], 1.0)
            cand[0] = best_z
            n_fix = 1
            if it == 0:   # the defaults, then (probing) the warm start on a coarse θ grid
                fixed = [np.broadcast_to(self._default_z, mean.shape) if z_default is None
                         else z_default[idx]]
                for zt in (self._theta_grid if probing else ()):
                    c = best_z.copy()
                    c[:, 2] = zt
                    fixed.append(c)
                fixed = fixed[: cfg.population - 1]
                cand[1:1 + len(fixed)] = fixed
                n_fix += len(fixed)
            cand = np.clip(cand, 0.0, 1.0)
            zb = np.broadcast_to(z0, (cfg.population,) + z0.shape).copy()
            zb[(slice(None),) + idx] = cand
            cost, viol = evaluate(zb)
            n_eval += cfg.population
            rank = cost.copy()
            if it == 0 and viol[0] <= 0.0:   # hysteresis: a feasible held choice is kept
                rank[0] -= cfg.hold_margin * cfg.horizon  # unless beaten by hold_margin/step
            order = np.argsort(rank, kind="stable")
            if cost[order[0]] < best_j or it == 0:
                best_j, best_z = float(cost[order[0]]), cand[order[0]].copy()
            top = order[: cfg.elite]
            elite = cand[top]
            mean = elite.mean(axis=0)
            new_std = elite.std(axis=0)
            if cfg.blockwise:   # an entry's spread from the elite members that moved it
                m = moved[top][..., None]                                    # (E, D, 1)
                cnt = m.sum(axis=0)
                mu = np.where(m, elite, 0.0).sum(axis=0) / np.maximum(cnt, 1)
                var = np.where(m, (elite - mu) ** 2, 0.0).sum(axis=0) / np.maximum(cnt, 1)
                new_std = np.where(cnt >= 2, np.sqrt(var), std)
            std = np.clip(new_std, cfg.min_std, cfg.init_std)
        out_z, out_s = z0.copy(), std0.copy()
        out_z[idx], out_s[idx] = best_z, std
        return out_z, out_s, best_j, n_eval

    def settings(self, snap: Any, pred: Prediction, dt_s: float) -> tuple[FloatArray, ...]:
        """(rho, sigma, theta) each (U, W) for the snapshot's real obstacles."""
        p, cfg = self.params, self.config
        pos = np.asarray(snap.positions_m, dtype=np.float64)
        vel = np.asarray(snap.velocities_mps, dtype=np.float64)
        obs: Sequence[ObstacleState] = tuple(snap.obstacles)
        u_n, w = pos.shape[0], len(obs)
        full = build_field(obs, p.expansion, p.buffer_m)
        steps = pred.target_m.shape[0] - 1
        # the probe (cost-to-go) runs toward a destination (guidance = "goal"); with the
        # LGVF orbit only when asked (it breached 6.3's buffer and spacing: docs/rolling.md)
        probe_m = cfg.probe_length_m if (p.guidance == "goal" or cfg.probe_with_lgvf) else 0.0
        n_probe = math.ceil(probe_m / cfg.probe_step_m - 1e-9)
        reach = p.v_max_mps * dt_s * steps + probe_m + p.buffer_m
        near, tune, lead, dist = _relevance(pos, full, pred, reach,
                                            cfg.max_obstacles_per_uav)
        z_full = np.broadcast_to(self._default_z, (u_n, w, 3)).copy()
        std_full = np.full((u_n, w, 3), cfg.init_std)
        for i in range(u_n):
            mine = [v[0] for (j, _), v in self._warm.items() if j == i]
            for k, o in enumerate(obs):
                if not near[i, k]:
                    continue
                if not tune[i, k]:
                    continue   # near but not searched: follows the UAV's lead obstacle
                if (i, o.id) in self._warm:
                    z_full[i, k], std_full[i, k] = self._warm[(i, o.id)]
                elif mine:   # a newcomer starts from what works on its neighbours
                    z_full[i, k] = np.mean(mine, axis=0)
        self.last_info = {"searched": bool(tune.any()), "in_range": int(near.sum()),
                          "tuned": int(tune.sum()), "evaluations": 0, "best_cost": math.nan}
        self.last_speed_scale = None
        if not tune.any():
            self._warm.clear()
            self._warm_speed.clear()
            return self._from_z(z_full)
        # the probe sees the obstacles within its reach of some UAV, the N-step rollout
        # those within the rollout's own reach (the others' influence there is nil)
        cols = np.nonzero(near.any(axis=0))[0]
        rc = np.nonzero((dist[:, cols] <= p.v_max_mps * dt_s * steps + p.buffer_m)
                        .any(axis=0))[0]

        def world(idx: NDArray[np.intp]) -> tuple[ObstacleField, Prediction]:
            return (build_field([obs[int(c)] for c in idx], p.expansion, p.buffer_m),
                    Prediction(pred.target_m, pred.target_vel_mps, pred.obstacle_m[:, idx],
                               pred.obstacle_vel_mps[:, idx]))

        field, sub = world(cols)
        field_r, sub_r = world(cols[rc])
        z0, std0, mask = z_full[:, cols], std_full[:, cols], tune[:, cols]
        # obstacles in reach but not searched take the values of the UAV's nearest one:
        # overlapping obstacles then bend the flow the same way (one concave blob acts
        # as one obstacle), instead of the defaults pushing into it
        fi, fk = np.nonzero(near[:, cols] & ~mask & cfg.follow_lead)
        lead_c = np.searchsorted(cols, lead)[fi]
        nc = cols.size
        z_def = np.broadcast_to(self._default_z, z0.shape)
        if self._tune_speed:
            # one more column per UAV: its speed scale in z[..., nc, 0] (1, 2 unused)
            zs = np.full((u_n, 1, 3), 0.5)
            zs[:, 0, 0] = self._speed_z0
            ss = np.full((u_n, 1, 3), cfg.init_std)
            for i, (zw, sw) in self._warm_speed.items():
                zs[i, 0], ss[i, 0] = zw, sw
            z_def = np.concatenate([z_def, np.full((u_n, 1, 3), self._speed_z0)],
                                   axis=1)
            z0 = np.concatenate([z0, zs], axis=1)
            std0 = np.concatenate([std0, ss], axis=1)
            mask = np.concatenate([mask, np.ones((u_n, 1), dtype=bool)], axis=1)
        lo_v, hi_v = cfg.speed_scale_range

        def evaluate(zb: FloatArray, n_uavs: int | None = None,
                     only: int | None = None) -> tuple[FloatArray, FloatArray]:
            zb = zb.copy()
            zb[:, fi, fk] = zb[:, fi, lead_c]
            scale = (lo_v + np.clip(zb[:, :, nc, 0], 0.0, 1.0) * (hi_v - lo_v)
                     if self._tune_speed else None)
            zb = zb[:, :, :nc]
            r, s, t = self._from_z(zb[:, :n_uavs] if n_uavs else zb)
            ro = rollout(p, pos, vel, sub_r, field_r, r[..., rc], s[..., rc], t[..., rc],
                         dt_s, cfg.substeps, n_uavs, speed_scale=scale)
            if n_probe:
                end = ro.positions_m[:, :, -2:]
                v_end = (end[:, :, 1] - end[:, :, 0]) * (cfg.substeps / dt_s)
                ro.probe_m, ro.gamma_probe = probe(p, end[:, :, 1], v_end, sub, field, r, s,
                                                   t, n_probe, cfg.probe_step_m / p.v0_mps)
            return rollout_cost(p, cfg, ro, sub_r, vel, dt_s, only, split=True)

        z, std = z0, std0
        evals = 0
        if cfg.mode == "joint":
            z, std, best, evals = self._search(z, std, mask, evaluate, n_probe > 0, z_def)
        else:
            best = 0.0
            for i in range(u_n):
                if not mask[i].any():
                    continue
                m_i = np.zeros_like(mask)
                m_i[i] = mask[i]
                def stage(zb: FloatArray, i: int = i) -> tuple[FloatArray, FloatArray]:
                    return evaluate(zb, i + 1, i)

                z, std, b_i, n = self._search(z, std, m_i, stage, n_probe > 0, z_def)
                best += b_i
                evals += n
        z = z.copy()
        if self._tune_speed:
            self._warm_speed = {i: (z[i, nc].copy(), std[i, nc].copy()) for i in range(u_n)}
            self.last_speed_scale = lo_v + np.clip(z[:, nc, 0], 0.0, 1.0) * (hi_v - lo_v)
            z, std = z[:, :nc], std[:, :nc]
        z[fi, fk] = z[fi, lead_c]
        z_full[:, cols], std_full[:, cols] = z, std
        self.last_info.update(evaluations=evals, best_cost=best)
        self._warm = {(i, o.id): (z_full[i, k].copy(), std_full[i, k].copy())
                      for i in range(u_n) for k, o in enumerate(obs) if tune[i, k]}
        return self._from_z(z_full)

def make_settings_fn(sc: Any, *, horizon: int | None = None,
                     config: RollingConfig | None = None,
                     params: PlannerParams | None = None,
                     target_predictor: Callable[[float, int, float], FloatArray] | None = None,
                     ) -> Callable[[Any], Any]:
    """`settings_fn(snapshot) -> AvoidanceSettings` for `companion.sim.simulate`.

    Obstacles with `known_motion = true` are predicted on their scenario motion, the
    others (and the target, unless `target_predictor(t_s, steps, dt_s) -> (steps, 6)`
    is given) at constant velocity from the snapshot. The optimiser is reachable as
    `settings_fn.optimizer` (its `last_info` says whether it searched).
    """
    from companion.planner.planner import AvoidanceSettings

    prm = params or PlannerParams.from_scenario(sc)
    n = int(horizon if horizon is not None else sc.rolling.horizon)
    cfg = config or RollingConfig(horizon=n)
    if cfg.horizon != n:
        cfg = replace(cfg, horizon=n)
    opt = RollingOptimizer(prm, cfg)
    known = {o.id: o.motion for o in sc.obstacles if getattr(o, "known_motion", True)}
    dt = float(sc.dt_s)

    def settings_fn(snap: Any) -> Any:
        tp = target_predictor(float(snap.t_s), n, dt) if target_predictor else None
        pred = predict_world(snap, n, dt, known, tp)
        rho, sigma, theta = opt.settings(snap, pred, dt)
        return AvoidanceSettings(rho, sigma, theta, opt.last_speed_scale)

    settings_fn.optimizer = opt  # type: ignore[attr-defined]
    return settings_fn


def rolling_settings_fn(sc: Any, horizon: int | None = None) -> Callable[[Any], Any] | None:
    """The settings hook a run should use: `make_settings_fn` when `rolling.enabled`,
    else None (the planner then flies the scenario's fixed ρ, σ, θ)."""
    if not getattr(sc.rolling, "enabled", True):
        return None
    return make_settings_fn(sc, horizon=horizon)
