"""Rolling (receding-horizon) optimisation of section 5.2: tune ρ_w, σ_w, θ_w every ΔT.

Owns `RollingOptimizer` (the warm-started batched search) and `make_settings_fn` (the
`settings_fn(snapshot) -> AvoidanceSettings` hook of the simulation and the runtime);
re-exports `RollingConfig` and `MODES` (its settings: `companion.planner.rolling_config`),
`rollout` (the N-step LGVF + IIFDS + cooperation rollout of a batch of candidate
settings, eq. (3) at every sub-step: `companion.planner.rolling_rollout`) and
`rollout_cost` (J: `rolling_cost`).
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
  An obstacle that leaves the search relaxes to the defaults with τ = `release_s`
  (`companion.planner.rolling_release`), a jump there turned the flow by up to ω_max.
  On an obstacle no UAV can pass over or under (vertical-sided, spanning the altitude
  band) θ is searched among the level tangents only (`level_full_height`,
  `companion.planner.rolling_level`): a vertical tangent there only dives or climbs.
- Optional variables (off by default, docs/rolling.md "Speed scale and virtual
  spheres"): a per-UAV scale on the phase-law speed in `speed_scale_range`
  (AvoidanceSettings.speed_scale; J's w4 term still compares with the phase law, plus
  `w_speed_scale` · N · ((s − 1)/half range)²), a per-UAV floor f of the approach-
  weighted hand-over in `approach_floor_range` (log scale; AvoidanceSettings.
  approach_floor; measured in docs/rolling.md, "The floor searched per UAV"), and
  `tune_virtual`: ρ, σ, θ of each virtual sphere a follower can meet within the
  horizon (AvoidanceSettings.virtual).
- Hard constraints: the buffered model (√Γ < 1), eq. (3), spacing; the rollout's 5 %
  margin band above the model is soft (`margin_soft`).
- Same-side cohesion (`companion.planner.rolling_cohesion`): a pair that shares an
  obstacle in reach pays `w_cohesion` · N · excess/d_inf where its spacing extrapolated
  `cohesion_lookahead_s` (d_inf / 2 v0) past the rollout's end exceeds
  `cohesion_fraction` · d_inf — the split round an obstacle is decided long before the
  N-step spacing breaks. Options (off): `cohesion_abeam` (the pass separation),
  `share_theta` (a team-shared θ per obstacle).
- `mode = "joint"` (default) on J = Σ J_i; `"leader_first"` UAV by UAV.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.estimation.prediction import (
    Prediction,
    predict_world,
)
from companion.planner.obstacles import (
    ObstacleField,
    ObstacleState,
    build_field,
    gamma,
)
from companion.planner.params import PlannerParams
from companion.planner.rolling_cohesion import NO_IDX, cohesion_term, shared_theta
from companion.planner.rolling_config import MODES, RollingConfig
from companion.planner.rolling_cost import rollout_cost
from companion.planner.rolling_extra import PerUavVariables
from companion.planner.rolling_level import level_z, snap_level, spans_band
from companion.planner.rolling_probe import probe
from companion.planner.rolling_release import release
from companion.planner.rolling_rollout import Rollout, rollout

FloatArray = NDArray[np.float64]
__all__ = ["MODES", "RollingConfig", "Rollout", "RollingOptimizer", "make_settings_fn",
           "rolling_settings_fn", "rollout", "rollout_cost", "scenario_config"]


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
        # the last scaled (ρ, σ, θ) flown per (UAV, obstacle id) searched or being released
        self._held: dict[tuple[int, str], FloatArray] = {}
        # the per-UAV variables (speed scale, hand-over floor; off by default)
        self.extra = PerUavVariables(params, self.config)
        self._warm_virtual: dict[tuple[int, int], tuple[FloatArray, FloatArray]] = {}
        # AvoidanceSettings.virtual of the last `settings` call (None: the scenario's)
        self.last_virtual: FloatArray | None = None
        self.last_info: dict[str, Any] = {}
        lo_r, hi_r = params.rho_range
        lo_s, hi_s = params.sigma_range
        self._lo = np.array([math.log(lo_r), math.log(lo_s), params.theta_range_rad[0]])
        self._hi = np.array([math.log(hi_r), math.log(hi_s), params.theta_range_rad[1]])
        self._default_z = self._to_z(np.array([params.rho, params.sigma, params.theta_rad]))
        # θ spans the whole circle (Table 2): sampled θ wraps instead of piling up at ±π
        self._theta_wraps = params.theta_range_rad[1] - params.theta_range_rad[0] >= (
            2.0 * math.pi - 1e-9)
        self._level_z = level_z(*params.theta_range_rad)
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
                probing: bool = False, z_default: FloatArray | None = None,
                level_cols: NDArray[np.bool_] | None = None
                ) -> tuple[FloatArray, FloatArray, float, int]:
        """Cross-entropy search over the entries of z (U, W, 3) where mask (U, W); θ of
        the columns where level_cols (W,) only at the level tangents (`rolling_level`).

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
        level = (np.zeros(idx[0].size, dtype=bool) if level_cols is None
                 else level_cols[idx[1]])                                    # (D,)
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
            if level.any():                 # no way over or under: the level tangents
                cand[:, level, 2] = snap_level(cand[:, level, 2], self._level_z)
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
        # team-shared θ (share_theta): the earliest UAV (planning order) that searches an
        # obstacle owns its θ; every later UAV searching it flies the owner's θ
        ti, tk, t_own = shared_theta(tune) if cfg.share_theta else (NO_IDX,) * 3
        # pairs no longer searched relax to the defaults (rolling_release), not jump back
        col = {o.id: k for k, o in enumerate(obs)}
        searched = {(int(i), obs[k].id) for i, k in zip(*np.nonzero(tune), strict=True)}
        released = release(self._held, searched, set(col), self._default_z, dt_s,
                           cfg.release_s, self._theta_wraps)
        released = {key: zr for key, zr in released.items() if key[0] < u_n}
        for (i, oid), zr in released.items():
            z_full[i, col[oid]] = zr
        for i in range(u_n):
            mine = [v[0] for (j, _), v in self._warm.items() if j == i]
            for k, o in enumerate(obs):
                if not near[i, k]:
                    continue
                if not tune[i, k]:
                    continue   # near but not searched: follows the UAV's lead obstacle
                if (i, o.id) in self._warm:
                    z_full[i, k], std_full[i, k] = self._warm[(i, o.id)]
                elif (i, o.id) in self._held:   # searched again: from where it was released
                    z_full[i, k] = self._held[(i, o.id)]
                elif mine:   # a newcomer starts from what works on its neighbours
                    z_full[i, k] = np.mean(mine, axis=0)
                if cfg.share_theta and (i, o.id) not in self._warm:
                    # a new owner goes on with the θ the team flew on this obstacle
                    team = [v[0][2] for (j, oid), v in self._warm.items() if oid == o.id]
                    if team:
                        z_full[i, k, 2] = team[0]
        self.last_info = {"searched": bool(tune.any()), "in_range": int(near.sum()),
                          "tuned": int(tune.sum()), "evaluations": 0, "best_cost": math.nan}
        self.extra.unset()
        self.last_virtual = None
        if not tune.any():
            self._warm.clear()
            self.extra.forget()
            self._warm_virtual.clear()
            self._held = released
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
        tk_c = np.searchsorted(cols, tk)   # shared θ's columns (tuned obstacles are in cols)
        nc = cols.size
        z_def = np.broadcast_to(self._default_z, z0.shape)
        extra = self.extra
        if extra.active:
            # one more column per UAV, z[..., nc, :] (rolling_extra)
            zd, zs, ss = extra.columns(u_n)
            z_def = np.concatenate([z_def, zd], axis=1)
            z0 = np.concatenate([z0, zs], axis=1)
            std0 = np.concatenate([std0, ss], axis=1)
            mask = np.concatenate([mask, np.ones((u_n, 1), dtype=bool)], axis=1)
        vc0 = nc + int(extra.active)
        n_v = u_n - 1 if cfg.tune_virtual else 0
        if n_v > 0:
            # columns vc0 + j: ρ, σ, θ of UAV j's virtual sphere at UAV i (j < i), searched
            # where the pair can come within the virtual range over the horizon
            d_ij = np.linalg.norm(pos[:, None, :] - pos[None, :n_v, :], axis=-1)
            v_mask = (np.tri(u_n, n_v, -1, dtype=bool)
                      & (d_ij <= p.virtual_range_factor * p.d_safe_m
                         + 2.0 * p.v_max_mps * dt_s * steps))
            zv = np.broadcast_to(self._default_z, (u_n, n_v, 3)).copy()
            sv = np.full((u_n, n_v, 3), cfg.init_std)
            for (i, j), (zw, sw) in self._warm_virtual.items():
                zv[i, j], sv[i, j] = zw, sw
            z_def = np.concatenate([z_def, np.broadcast_to(self._default_z, zv.shape)], axis=1)
            z0 = np.concatenate([z0, zv], axis=1)
            std0 = np.concatenate([std0, sv], axis=1)
            mask = np.concatenate([mask, v_mask], axis=1)
            n_v = n_v if v_mask.any() else 0

        # same-side cohesion: pairs and the obstacles both members are near (rollout reach)
        coh = bool(cfg.w_cohesion) and u_n > 1
        t_look = (p.d_inf_m / (2.0 * p.v0_mps) if cfg.cohesion_lookahead_s is None
                  else cfg.cohesion_lookahead_s)
        if coh:
            near_r = dist[:, cols[rc]] <= p.v_max_mps * dt_s * steps + p.buffer_m
            iu, ju = np.triu_indices(u_n, 1)
            shared_pw = near_r[iu] & near_r[ju]                              # (P, W_r)
            coh = bool(shared_pw.any())
        if coh:
            cen_end = field_r.center_m + (sub_r.obstacle_m[-1] - sub_r.obstacle_m[0])
            field_end = field_r.moved(cen_end, sub_r.obstacle_vel_mps[-1])

        def virtual_of(zb: FloatArray) -> FloatArray | None:
            """(3, B, U, U − 1) from the virtual columns of zb (B, U, C, 3), or None."""
            if not n_v:
                return None
            return np.stack(self._from_z(zb[:, :, vc0:vc0 + n_v]))

        def evaluate(zb: FloatArray, n_uavs: int | None = None,
                     only: int | None = None) -> tuple[FloatArray, FloatArray]:
            zb = zb.copy()
            zb[:, ti, tk_c, 2] = zb[:, t_own, tk_c, 2]
            zb[:, fi, fk] = zb[:, fi, lead_c]
            scale = extra.scale_of(zb[:, :, nc]) if extra.active else None
            floor = extra.floor_of(zb[:, :, nc]) if extra.active else None
            virt = virtual_of(zb)
            zb = zb[:, :, :nc]
            r, s, t = self._from_z(zb[:, :n_uavs] if n_uavs else zb)
            ro = rollout(p, pos, vel, sub_r, field_r, r[..., rc], s[..., rc], t[..., rc],
                         dt_s, cfg.substeps, n_uavs, speed_scale=scale, virtual=virt,
                         approach_floor=floor)
            if n_probe:
                end = ro.positions_m[:, :, -2:]
                v_end = (end[:, :, 1] - end[:, :, 0]) * (cfg.substeps / dt_s)
                ro.probe_m, ro.gamma_probe = probe(p, end[:, :, 1], v_end, sub, field, r, s,
                                                   t, n_probe, cfg.probe_step_m / p.v0_mps)
            cost, viol = rollout_cost(p, cfg, ro, sub_r, vel, dt_s, only, split=True)
            if coh:
                c_u = cohesion_term(ro.positions_m, cfg.substeps / dt_s, shared_pw, u_n,
                                    field_end, cen_end, p.d_inf_m, cfg.cohesion_fraction,
                                    cfg.w_cohesion * steps, t_look, cfg.cohesion_abeam,
                                    cfg.cohesion_cap)
                cost = cost + (c_u[:, only] if only is not None else c_u.sum(axis=1))
            dev = extra.prior(scale, steps)
            if dev is not None:
                cost = cost + (dev[:, only] if only is not None
                               else dev[:, :n_uavs].sum(axis=1) if n_uavs else dev.sum(axis=1))
            return cost, viol

        z, std = z0, std0
        evals = 0
        # the obstacles no UAV can pass over or under: θ level only (the extra columns,
        # speed scale and virtual spheres, never)
        level = np.zeros(z0.shape[1], dtype=bool)
        if cfg.level_full_height and self._level_z.size:
            lim = p.limits
            level[:nc] = [spans_band(obs[int(c)], lim.h_min_m, lim.h_max_m) for c in cols]
        if cfg.mode == "joint":
            z, std, best, evals = self._search(z, std, mask, evaluate, n_probe > 0, z_def,
                                               level)
        else:
            best = 0.0
            for i in range(u_n):
                if not mask[i].any():
                    continue
                m_i = np.zeros_like(mask)
                m_i[i] = mask[i]
                def stage(zb: FloatArray, i: int = i) -> tuple[FloatArray, FloatArray]:
                    return evaluate(zb, i + 1, i)

                z, std, b_i, n = self._search(z, std, m_i, stage, n_probe > 0, z_def,
                                              level)
                best += b_i
                evals += n
        z = z.copy()
        if n_v:
            self._warm_virtual = {(i, j): (z[i, vc0 + j].copy(), std[i, vc0 + j].copy())
                                  for i, j in zip(*np.nonzero(v_mask), strict=True)}
            vals = np.stack(self._from_z(z[:, vc0:vc0 + n_v]))               # (3, U, U − 1)
            dflt = np.array([p.rho, p.sigma, p.theta_rad])[:, None, None]
            self.last_virtual = np.where(v_mask[None], vals, dflt)
        else:
            self._warm_virtual = {}
        if extra.active:
            extra.keep(z[:, nc], std[:, nc])
        z, std = z[:, :nc], std[:, :nc]       # the real obstacles' columns
        z[ti, tk_c, 2] = z[t_own, tk_c, 2]
        z[fi, fk] = z[fi, lead_c]
        z_full[:, cols], std_full[:, cols] = z, std
        self.last_info.update(evaluations=evals, best_cost=best)
        self._warm = {(i, o.id): (z_full[i, k].copy(), std_full[i, k].copy())
                      for i in range(u_n) for k, o in enumerate(obs) if tune[i, k]}
        self._held = released | {key: v[0] for key, v in self._warm.items()}
        return self._from_z(z_full)

def scenario_config(sc: Any, horizon: int | None = None, **fields: Any) -> RollingConfig:
    """`RollingConfig` of the scenario's `[rolling]` keys (horizon, release_s), `horizon`
    and `fields` overriding them."""
    return RollingConfig(horizon=int(horizon if horizon is not None else sc.rolling.horizon),
                         release_s=float(sc.rolling.release_s), **fields)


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
    cfg = config or scenario_config(sc, n)
    if cfg.horizon != n:
        cfg = replace(cfg, horizon=n)
    opt = RollingOptimizer(prm, cfg)
    known = {o.id: o.motion for o in sc.obstacles if getattr(o, "known_motion", True)}
    dt = float(sc.dt_s)

    def settings_fn(snap: Any) -> Any:
        tp = target_predictor(float(snap.t_s), n, dt) if target_predictor else None
        pred = predict_world(snap, n, dt, known, tp)
        rho, sigma, theta = opt.settings(snap, pred, dt)
        return AvoidanceSettings(rho, sigma, theta, opt.extra.last_speed_scale,
                                 opt.last_virtual, opt.extra.last_approach_floor)

    settings_fn.optimizer = opt  # type: ignore[attr-defined]
    return settings_fn


def rolling_settings_fn(sc: Any, horizon: int | None = None) -> Callable[[Any], Any] | None:
    """The settings hook a run should use: `make_settings_fn` when `rolling.enabled`,
    else None (the planner then flies the scenario's fixed ρ, σ, θ)."""
    if not getattr(sc.rolling, "enabled", True):
        return None
    return make_settings_fn(sc, horizon=horizon)
