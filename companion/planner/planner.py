"""The planner object: one step of LGVF + phase + cooperation + IIFDS for the whole team.

Owns `Planner`; its inputs and outputs `TeamSnapshot`, `AvoidanceSettings` and
`PlanStep` live in `companion.planner.snapshot` and are re-exported here; the obstacle
report of `PlanStep.info` is built on demand by `companion.planner.plan_info`. The same
object runs in the headless simulation and in a live run.

`desired_velocities` (section 5.1, Fig. 9), UAVs in leader → follower order:
1. phase speeds v_i (eqs. 12–15) from the UAVs' phases about the target;
2. u_b = LGVF (7) at speed v_i, corrected for the target's horizontal velocity (9)/(10);
   a UAV whose v_i is not above the target's speed (no root) is commanded v_max instead,
   and a target faster than v_max is chased along its velocity (docs/planner.md);
   tracking.guidance = "goal" replaces both by the sink fluid of Table 1 at v0;
3. follower i blends in the extra-attraction fluid of the earlier UAVs (21)–(25);
4. IIFDS (16)–(20) over the real obstacles (expanded by λ_d and the buffer) plus the
   earlier UAVs as spheres moving with their ū_j (section 4.2.1), of radius
   params.virtual_radius_m (d_safe plus a margin) — **[decision]** only those UAV i is
   closing on ((u_i − ū_j)·(P_i − P_j) < 0) and that are nearer than
   virtual_range_factor · d_safe (default 5), or that it is inside: IFDS damps the
   separating relative motion as much as the approaching one and its influence decays
   only as (d_safe/d)^{2/ρ}, which otherwise holds the phase spacing ~10° off 2π/3 and
   can lock a follower just ahead of the leader; of those, only the spheres that the
   straight relative motion comes near within a half turn (cooperation.deflects) modulate
   the flow — the others are read by the spacing guard alone (docs/planner.md, "Deflect
   only a motion that comes near"); inside a sphere the flow is made to leave it
   (virtual_rules._escape); with the scenario's settings (settings None) a sphere is
   passed over or under, θ = ±π/2 by height (cooperation.pass_sides);
   the real obstacles' result goes through iifds.flyable (docs/planner.md, "Flyable
   tangent and spacing margins"), then the spacing guard (virtual_rules._keep_clear):
   closing on an active sphere that the real obstacles' stage added is removed as
   eq. (20)'s normal term would (docs/planner.md, "Spacing guard");
5. ‖ū_i‖ ≤ v_max; a non-finite result (never expected) falls back to the unmodulated
   flow and is counted in info["nonfinite"].
UAVs that no earlier UAV can affect (f(d_ij) exactly 0 and every earlier UAV beyond the
virtual range) are planned together in one batch; Γ, n̂ and the eq. (20) terms of every
obstacle and virtual sphere at every UAV come from one call per step (docs/planner.md,
Speed): the same numbers, fewer calls (on the standoff circle the team is one batch).
`step` then bends each ū_i into a flyable command with the eq. (3) filter against the
UAV's current velocity.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner import kernels_team as _kt
from companion.planner.cooperation import PASS_THETA_RAD, deflects, pass_sides, saturate, switch
from companion.planner.escape_guard import guard_commands
from companion.planner.escape_lagged import VehicleResponse
from companion.planner.handover import approach_weights, floor_off
from companion.planner.iifds import (
    NEAR_GAMMA,
    _escape,
    _keep_clear,
    _lean_flip,
    _terms_pre,
    apply_eq20,
    flyable,
    keep_speed,
    moving_velocity,
    turn_cap_mps,
    weights,
)
from companion.planner.lgvf import goal_velocity
from companion.planner.limits import _limit_finite
from companion.planner.obstacle_gamma import _gamma_normal_at
from companion.planner.obstacles import (
    ObstacleField,
    ObstacleState,
    _build_with_spheres,
)
from companion.planner.params import PlannerParams
from companion.planner.plan_info import ABSENT_GAMMA, obstacle_info
from companion.planner.snapshot import AvoidanceSettings, LazyInfo, PlanStep, TeamSnapshot

__all__ = ["AvoidanceSettings", "PlanStep", "Planner", "TeamSnapshot"]

FloatArray = NDArray[np.float64]



def _saturate1(v: FloatArray, v_max_mps: float) -> FloatArray:
    """cooperation.saturate for one (3,) vector (scalar arithmetic, the same numbers)."""
    x, y, z = v.tolist()
    f = v_max_mps / max(math.sqrt(x * x + y * y + z * z), 1e-12)
    return v * f if f < 1.0 else v


class Planner:
    """The paper's planner for a team of `params.n_uavs` UAVs.

    Stateless between steps except for memos that depend only on the (frozen) params and
    on the identity of the (frozen) ObstacleStates — the last obstacle field, its
    templates with virtual spheres, the default ρ/σ/θ rows — so one object may serve any
    caller (the simulation, the live runtime, the rolling optimiser).
    """

    def __init__(self, params: PlannerParams) -> None:
        self._params = params
        _kt._load()   # compile / load the kernels now, not inside the first (timed) step
        self._gains = np.array(params.phase_gains, dtype=np.float64)     # k_i of eq. (14)
        self._no_scale = np.zeros((1, 0))
        self._no_moving = np.zeros((1, 0), dtype=bool)
        self._no_flip = np.zeros(0, dtype=bool)
        self._no_t1 = np.zeros((0, 2))
        self._virtual_ids = tuple(f"uav[{j}]" for j in range(params.n_uavs))
        self._rows_cache: dict[int, FloatArray] = {}
        self._virtual_range_m = params.virtual_range_factor * params.d_safe_m
        self._field_cache: tuple[tuple[ObstacleState, ...], ObstacleField,
                                 ObstacleField] | None = None
        self._arange = np.arange(params.n_uavs)
        self._phi_d = 2.0 * np.pi / params.n_uavs
        nu = params.n_uavs
        self._lower = np.tri(nu, nu, -1, dtype=bool)                  # j < i
        self._pre_cache: dict[int, tuple[FloatArray, FloatArray, FloatArray, FloatArray]] = {}
        self._gamma_limits = (params.limits.gamma_min_rad, params.limits.gamma_max_rad)
        self._radius2 = params.virtual_radius_m ** 2          # inside a virtual sphere
        self._escape_mps = params.v_max_mps - params.v_min_mps    # virtual_rules._escape

    @property
    def params(self) -> PlannerParams:
        return self._params

    def desired_velocities(self, snap: TeamSnapshot,
                           settings: AvoidanceSettings | None = None) -> FloatArray:
        """The guidance field ū (N, 3) on this snapshot, NOT yet limited by eq. (3)."""
        return self._plan(snap, settings, want_info=False)[0]

    def step(self, snap: TeamSnapshot, dt_s: float,
             settings: AvoidanceSettings | None = None,
             guard_obstacles: tuple[ObstacleState, ...] | None = None,
             in_flight: Sequence[FloatArray | None] | None = None,
             guard_response: VehicleResponse | None = None) -> PlanStep:
        """desired_velocities, then `limit_velocity` against each UAV's velocity now.

        info: "phase_errors_rad" (N−1,), "speeds_mps" (N,) commanded horizontal speeds,
        "alpha" (N,) eq. (10) (1 for a static target, 0 where no root),
        "target_no_root" (N,) bool, "obstacle_ids" (W + N − 1,) the real obstacles' ids
        then "uav[0]" … "uav[N−2]", "avoided" (N, W + N − 1) bool what each UAV avoided,
        "gamma" / "weights" (N, W + N − 1) Γ and ω̃ at each UAV (weight 0 where not
        avoided), "dominant" per UAV the id of the heaviest weight (None if nothing was
        avoided), "virtual_active" (N, N − 1), "batched" (N,) the UAVs no earlier UAV
        could affect (planned in one batch), "nonfinite" count of fallbacks; with the
        escape guard, "escape_guard" (N,) the UAVs it turned from their command (the
        obstacles left it no escape) and "guard_gave_way" (N,) those it turned to give
        way to a team-mate (`guard_commands`, spacing_m = d_safe, far_m = d_inf).
        guard_obstacles: the true shapes the escape guard judges (default snap.obstacles;
        differs when the guidance sees merged models: merge_overlaps, closures.py).
        in_flight: per UAV, the commands sent and not yet in effect, for the guard's
        vehicle model (`escape_guard.guard_commands`; live runs, `SentLog.rows`);
        guard_response: this step's vehicle model instead of params.guard_response (the
        live runtime's, with the latency it measured, `escape_lagged.live_latency_s`).
        """
        desired, info = self._plan(snap, settings, want_info=True)
        if not (dt_s > 0 and math.isfinite(dt_s)):
            raise ValueError(f"Planner.step: dt_s must be a finite number > 0, got {dt_s!r}")
        # limit_velocity without its NaN/inf fallbacks: the snapshot is validated and the
        # guidance field is finite (a non-finite modulation falls back to the flow)
        pp = self.params
        flyable = _limit_finite(snap.velocities_mps, desired, dt_s, pp.limits,
                                snap.positions_m[:, 2])
        judged = snap.obstacles if guard_obstacles is None else guard_obstacles
        if pp.escape_guard and judged:
            asked = flyable
            flyable, guarded = guard_commands(snap.positions_m, snap.velocities_mps, flyable,
                                              dt_s, judged, pp.limits, pp.buffer_m,
                                              response=guard_response or pp.guard_response,
                                              in_flight=in_flight,
                                              spacing_m=pp.d_safe_m if pp.guard_spacing
                                              else None,
                                              far_m=pp.d_inf_m if pp.guard_spacing
                                              else None, frozen_movers=pp.guard_movers)
            info["escape_guard"] = guarded
            info["guard_gave_way"] = ~guarded & np.any(flyable != asked, axis=1)
        return PlanStep(flyable, desired, info)

    # -- internals ---------------------------------------------------------------

    def _guidance(self, snap: TeamSnapshot, speed_scale: FloatArray | None = None
                  ) -> tuple[FloatArray, dict[str, Any]]:
        """u_b of every UAV (N, 3): LGVF at the phase speeds (times speed_scale, clipped
        again), moving-target corrected."""
        pp = self.params
        n = snap.positions_m.shape[0]
        if pp.guidance == "goal":
            speeds = np.full(n, pp.v0_mps)
            return goal_velocity(snap.positions_m - snap.target_position_m, speeds), {
                "phase_errors_rad": np.zeros(max(n - 1, 0)), "speeds_mps": speeds,
                "alpha": np.zeros(n), "target_no_root": np.zeros(n, dtype=bool)}
        # eqs. (12)–(15), (7), (9)/(10) fused in `kernels_team.guidance`: phase.phase_speeds,
        # lgvf.lgvf_velocity and lgvf.moving_target_correction per UAV
        u = np.empty((1, n, 3))
        err = np.empty((1, max(n - 1, 0)))
        speeds = np.empty((1, n))
        alpha = np.empty((1, n))
        no_root = np.empty((1, n), dtype=bool)
        scale = self._no_scale if speed_scale is None else np.ascontiguousarray(
            speed_scale, dtype=np.float64).reshape(1, n)
        tv = snap.target_velocity_mps
        _kt.guidance(snap.positions_m[None], snap.target_position_m, snap.velocities_mps[None],
                    float(tv[0]), float(tv[1]), self._gains, scale, pp.v0_mps,
                    pp.standoff_radius_m, pp.v_min_mps, pp.v_max_mps, pp.height_gain,
                    pp.height_m, self._phi_d, u, err, speeds, np.empty((1, n)), alpha,
                    no_root)
        u, err, speeds, alpha, no_root = u[0], err[0], speeds[0], alpha[0], no_root[0]
        return u, {"phase_errors_rad": err, "speeds_mps": speeds,
                   "alpha": alpha, "target_no_root": no_root}

    def _settings_rows(self, settings: AvoidanceSettings | None, n: int, w: int
                       ) -> FloatArray:
        """(ρ, σ, θ) as one (3, N, W + N − 1) array: the settings for the W real
        obstacles, then the virtual spheres' (settings.virtual, else the scenario's;
        settings None: θ = PASS_THETA_RAD, its sign set per step, cooperation.pass_sides)."""
        pp = self.params
        cols = w + max(n - 1, 0)
        default = np.array([pp.rho, pp.sigma, pp.theta_rad])[:, None, None]
        if settings is None:
            cached = self._rows_cache.get(w)
            if cached is None:
                cached = np.broadcast_to(default, (3, n, cols)).copy()
                cached[2, :, w:] = PASS_THETA_RAD          # the pass rule, see _plan
                cached.flags.writeable = False
                self._rows_cache[w] = cached
            return cached
        if settings.rho.shape != (n, w):
            raise ValueError(f"AvoidanceSettings: expected shape (N, W) = ({n}, {w}) for "
                             f"{n} UAVs and {w} obstacles, got {settings.rho.shape}")
        rows = np.broadcast_to(default, (3, n, cols)).copy()
        rows[0, :, :w] = settings.rho
        rows[1, :, :w] = settings.sigma
        rows[2, :, :w] = settings.theta_rad
        if settings.virtual is not None:
            rows[:, :, w:] = settings.virtual
        return rows

    def _plan(self, snap: TeamSnapshot, settings: AvoidanceSettings | None,
              want_info: bool) -> tuple[FloatArray, dict[str, Any]]:
        pp = self.params
        n = snap.n_uavs
        if n != pp.n_uavs:
            raise ValueError(f"TeamSnapshot has {n} UAVs, the planner was built for "
                             f"{pp.n_uavs}")
        p = snap.positions_m
        v_max, v_min = pp.v_max_mps, pp.v_min_mps
        u_b, info = self._guidance(snap, None if settings is None else settings.speed_scale)
        real, full = self._real_field(snap.obstacles)
        w = real.size
        k = w + n - 1                                    # real + virtual spheres
        pre = self._settings_pre(settings, n, w)         # −1/ρ, −1/σ, cos θ, sin θ (N, K)
        # f of the approach-weighted hand-over per UAV (handover.py; 1: Table 1's weights)
        floor = (np.full(n, pp.approach_floor) if settings is None
                 or settings.approach_floor is None else settings.approach_floor)
        floor_on = not floor_off(floor)
        if settings is None and n > 1:   # pass a virtual sphere over or under its UAV
            sin_t = pre[3].copy()
            sin_t[:, w:] *= pass_sides(p[:, 2])
            pre = (pre[0], pre[1], pre[2], sin_t)
        ubar = np.empty((n, 3))
        active = np.zeros((n, n - 1), dtype=bool)
        nonfinite = 0
        # UAVs that no earlier UAV can affect — f(d_ij) is exactly 0 (u_i = u_b,i to the
        # bit) and every earlier UAV is beyond the virtual range — are planned together
        # in one batch; the others in order, on the ū_j planned before them.
        if n > 1:
            diff = p[:, None, :] - p[None, :, :]                       # (N, N, 3) P_i − P_j
            dist2 = (diff * diff).sum(axis=-1)
            dist = np.sqrt(dist2)                                      # (N, N)
            f_sw = switch(dist, pp.d_attract_m, pp.delta_d_m)
            far = (f_sw == 0.0) & (dist >= self._virtual_range_m)
            alone = (far & self._lower).sum(axis=1) == self._arange
        else:
            dist = np.zeros((1, 1))
            alone = np.ones(1, dtype=bool)
        u0 = saturate(u_b, v_max)        # u of the batched UAVs (and t̂1's fallback)
        moving = flip_b = None   # the lean rule (iifds._lean_flip), moving real obstacles
        deg = None
        if k:
            # one geometry for every UAV: Γ, n̂ of the real obstacles and of spheres of
            # radius d_safe at P_0 … P_{N−2} (used only where active, j < i)
            cen = np.concatenate([real.center_m, p[:n - 1]])
            gam, n_hat = _gamma_normal_at(full, cen, p)  # (N, K), (N, K, 3)
            # the batch of rows in one kernel (kernels_team.plan_rows): decay, ω̃, v, the lean
            # rule, the eq. (20) terms of every column and the real obstacles' ū of u0
            decay = np.empty((n, w))
            om_real = np.empty((n, w))
            if w and floor_on:                                               # handover.py
                om_real = approach_weights(gam[:, :w], n_hat[:, :w],
                                           u0[:, None, :] - real.velocity_mps, floor)
            v_real = np.empty((n, 3))
            rel = np.empty((n, 3))
            flip = np.empty((n, k), dtype=bool)
            cap = np.empty((n, k))
            m = np.empty((n, k, 3))
            t1 = np.empty((n, k, 2))
            deg_k = np.empty((n, k), dtype=bool)
            out = np.empty((n, 3))
            lean = False
            if w and pp.method == "iifds" and real.velocity_mps.any():
                moving = np.asarray(real.velocity_mps.any(axis=-1))
                lean = True
            if _kt.plan_rows(gam, n_hat, w, u0, real.velocity_mps[None],
                            self._no_moving if moving is None else moving[None], lean,
                            pp.moving_decay, floor_on, *pre,
                            pp.method == "iifds", decay, om_real, v_real, rel, flip, cap, m,
                            t1, deg_k, out):
                deg = deg_k
            if lean:
                flip_b = flip[:, :w]
                t1_b = t1[:, :w]       # the t̂1 part of m, for the followers
        all_alone = bool(alone.all())
        if w:
            # every row at once (no gathers; the rows planned in order are overwritten)
            n_b = n_hat[:, :w]
            near_rows = (gam[:, :w] < NEAR_GAMMA).any(axis=1)      # iifds.flyable's gate
            if near_rows.any():
                out = flyable(out, v_real, gam[:, :w], n_b, self._gamma_limits,
                              snap.velocities_mps, v_min_mps=v_min)
            if pp.speed_keep_band is not None:     # as iifds.modulate(speed_band=…)
                s_cap = turn_cap_mps(p, real.center_m, gam[:, :w], n_b, real.exponents,
                                     snap.velocities_mps, pp.limits.omega_max_rad_s
                                     ) if pp.speed_keep_turn_cap else None
                out = keep_speed(out, v_real, u0, pp.speed_keep_band, s_cap)
            # saturate to v_max; a batched row not finite falls back to u0
            nonfinite += _kt.plan_tail(out, v_max, u0, alone, ubar)
        else:
            ubar[:] = u0
        if not all_alone:
            near_list = near_rows.tolist() if w else []
            near = dist2 < self._virtual_range_m ** 2
            near_any = (near & self._lower).any(axis=1).tolist()
            u_ij = diff * (-pp.v0_mps / np.maximum(dist, 1e-9))[..., None]   # eq. (23)
            wf, rest = self._cluster_weights(f_sw)
            for i in [j for j, a in enumerate(alone.tolist()) if not a]:
                # eq. (25), as cooperation.cluster_velocity
                u_i = _saturate1(wf[i, :i] @ (u_ij[i, :i] + ubar[:i]) + rest[i] * u_b[i],
                                 v_max)
                u_init = u_i
                if near_any[i]:     # an earlier UAV within the virtual range: closing?
                    rel_v = u_i - ubar[:i]
                    c_v = (rel_v * diff[i, :i]).sum(axis=-1)
                    inside = dist2[i, :i] < self._radius2
                    guard = (c_v < 0.0) & near[i, :i] | inside   # closing, or inside
                    act = guard & deflects(dist2[i, :i], c_v, (rel_v * rel_v).sum(axis=-1),
                                           self._radius2, pp.limits.omega_max_rad_s)
                    any_act = bool(guard.any())
                else:
                    any_act = False
                if not k:
                    ubar[i] = u_i
                    continue
                if any_act:
                    # stage 1 (iifds.modulate, field.virtual): the active spheres among
                    # themselves; the real obstacles then modulate the result (stage 2)
                    active[i, :i] = act
                    vs = slice(w, w + i)
                    om_v = np.where(act, weights(np.where(act, gam[i, vs], ABSENT_GAMMA)),
                                    0.0)
                    om_g = np.where(guard, weights(np.where(guard, gam[i, vs],
                                                            ABSENT_GAMMA)), 0.0)
                    v1 = moving_velocity(gam[i, vs], om_v, ubar[:i], pp.moving_decay)[1]
                    n_v, cap_v, m_v = n_hat[i, vs], cap[i, vs], m[i, vs]
                    if deg is not None and deg[i, vs][act].any():   # t̂1 from u_i
                        cap_v, m_v, _ = _terms_pre(gam[i, vs], n_v, u_i, pre[0][i, vs],
                                                   pre[1][i, vs], pre[2][i, vs],
                                                   pre[3][i, vs], pp.method)
                    u_i = apply_eq20(u_i - v1, v1, om_v, n_v, cap_v, m_v)
                    u_i = _escape(u_i, gam[i, vs], n_v, om_v, ubar[:i], self._escape_mps)
                    keep = (u_i, n_v, om_g * (n_v * m_v).sum(axis=-1))   # virtual_rules._keep_clear
                if not w:
                    out_i = _saturate1(u_i, v_max)
                else:
                    om = om_real[i]
                    v = v_real[i]
                    if floor_on:    # the weights see this UAV's own flow
                        om = approach_weights(gam[i, :w], n_hat[i, :w],
                                              u_i - real.velocity_mps, floor[i])
                        v = moving_velocity(gam[i, :w], om, real.velocity_mps,
                                            pp.moving_decay)[1]
                    n_i, cap_i, m_i = n_hat[i, :w], cap[i, :w], m[i, :w]
                    if deg is not None and deg[i, :w].any():          # t̂1 from u_i
                        rel = u_i - v
                        flip_i = None if moving is None else _lean_flip(n_i, rel, moving)
                        cap_i, m_i, _ = _terms_pre(gam[i, :w], n_i, u_i, pre[0][i, :w],
                                                   pre[1][i, :w], pre[2][i, :w],
                                                   pre[3][i, :w], pp.method, flip=flip_i)
                        out_i = apply_eq20(rel, v, om, n_i, cap_i, m_i)
                    else:
                        # the lean rule on this follower's own u_i − v: t̂1 reversed where
                        # it differs from the batch row's (kernels_team.follower_real)
                        out_i = np.empty(3)
                        if moving is None:
                            _kt.follower_real(u_i, v, om, n_i, cap_i, m_i, self._no_t1,
                                             self._no_flip, self._no_flip, False, out_i)
                        else:
                            _kt.follower_real(u_i, v, om, n_i, cap_i, m_i,
                                             t1_b[i], flip_b[i],  # type: ignore[index]
                                             moving, True, out_i)
                    if near_list[i]:
                        out_i = flyable(out_i, v, gam[i, :w], n_i, self._gamma_limits,
                                        snap.velocities_mps[i], v_min_mps=v_min)
                    if pp.speed_keep_band is not None:
                        cap_i = turn_cap_mps(
                            p[i], real.center_m, gam[i, :w], n_i, real.exponents,
                            snap.velocities_mps[i], pp.limits.omega_max_rad_s
                        ) if pp.speed_keep_turn_cap else None
                        out_i = keep_speed(out_i, v, u_i, pp.speed_keep_band, cap_i)
                    if any_act:
                        out_i = _keep_clear(out_i, *keep, gam[i, :w], n_i)
                    out_i = _saturate1(out_i, v_max)
                if not all(map(math.isfinite, out_i.tolist())):
                    nonfinite += 1
                    out_i = u_init
                ubar[i] = out_i
        if want_info:
            info["nonfinite"] = nonfinite
            info["batched"] = alone
            g_real, o_real = (gam[:, :w], om_real) if w else (None, None)
            info = LazyInfo(info, lambda d: obstacle_info(
                d, real, self._virtual_ids, self.params.virtual_radius_m, p, dist, active,
                g_real, o_real))
        return ubar, info

    def _cluster_weights(self, f: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Eq. (22) for every follower at once, as cooperation.cluster_weights over the
        earlier UAVs j < i: (w_ij f_ij (N, N), 0 for j ≥ i; 1 − clip(Σ_j w_ij f_ij))."""
        n = f.shape[0]
        wf = np.empty((n, n))
        rest = np.empty(n)
        _kt.cluster_weights(f, wf, rest)
        return wf, rest

    def _settings_pre(self, settings: AvoidanceSettings | None, n: int, w: int
                      ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """(−1/ρ, −1/σ, cos θ, sin θ), each (N, W + N − 1), from `_settings_rows`;
        memoised for the scenario's values (settings None)."""
        if settings is None:
            cached = self._pre_cache.get(w)
            if cached is not None:
                return cached
        rho, sigma, theta = self._settings_rows(settings, n, w)
        pre = (-1.0 / rho, -1.0 / sigma, np.cos(theta), np.sin(theta))
        if settings is None:
            self._pre_cache[w] = pre
        return pre

    def _real_field(self, obstacles: tuple[ObstacleState, ...]
                    ) -> tuple[ObstacleField, ObstacleField]:
        """(build_field of the obstacles, that field's models followed by the N − 1
        virtual spheres of radius d_safe, centres given per step), memoised on the
        identity of the obstacle states (a static world hands the same states every
        step); the models themselves are memoised on the obstacles' dimensions."""
        cached = self._field_cache
        if cached is not None and len(cached[0]) == len(obstacles) and all(
                a is b for a, b in zip(cached[0], obstacles, strict=True)):
            return cached[1], cached[2]
        pp = self.params
        real, full = _build_with_spheres(obstacles, pp.expansion, pp.buffer_m, pp.virtual_radius_m,
                                         self._virtual_ids[:pp.n_uavs - 1])
        self._field_cache = (obstacles, real, full)
        return real, full
