"""The batched N-step rollout of the rolling search (section 5.2): the planner's
dynamics with a leading batch axis B of candidate settings.

Owns `Rollout` (its result) and `rollout`: leader first, each follower with cluster
keeping (eq. 25) on the planned ū_j, j < i, the earlier UAVs as virtual spheres (their
ρ, σ, θ optionally per candidate), the phase speeds (optionally scaled per UAV),
saturation to v_max, `limit_velocity` (eq. 3) at every sub-step — the same numbers as
`Planner.step` (tests/planner/test_rolling.py, test_speed_scale.py). Pure: no clock, no I/O.

Speed (docs/rolling.md, Speed): what depends only on positions is computed once per
sub-step for every UAV and pair (`_RealGeometry`: the real obstacles' Γ, n̂, ω̃, v and
eq. (20) terms; `_Team`: d_ij, f, w_ij, u_ij, the virtual-range tests), what depends only
on the candidates once per rollout (−1/ρ, −1/σ, cos θ, sin θ), and each UAV's own flow
then goes through the remaining element-wise steps of `iifds.modulate` — the same
operations on the same numbers, so the rollout is bit-identical to the reference path
(`_SHARED_GEOMETRY = False`: `modulate` on a built field per UAV;
tests/planner/test_rollout_speed.py).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.estimation.prediction import Prediction
from companion.planner import kernels_team as _kt
from companion.planner.cooperation import (
    VIRTUAL_PARK_M,
    cluster_weights,
    deflects,
    saturate,
    switch,
)
from companion.planner.handover import Floor, approach_weights, check_floor, floor_off
from companion.planner.iifds import (
    METHODS,
    NEAR_GAMMA,
    _check_positive,
    _escape,
    _keep_clear,
    _lean_flip,
    _terms_pre,
    apply_eq20,
    flyable,
    modulate,
    moving_velocity,
    weights,
)
from companion.planner.lgvf import goal_velocity
from companion.planner.limits import FlightLimits, _limit_finite, limit_velocity
from companion.planner.obstacle_gamma import _gamma_normal_at
from companion.planner.obstacles import (
    ObstacleField,
    gamma,
    virtual_spheres,
)
from companion.planner.params import PlannerParams
from companion.planner.rolling_probe import eq20_pre, probe

FloatArray = NDArray[np.float64]

_PARK_UP = np.array([0.0, 0.0, VIRTUAL_PARK_M])   # as iifds.modulate's guard_only parking

#: False: every UAV's modulation through `iifds.modulate` on a built field (the reference
#: path; tests/planner/test_rollout_speed.py checks the shared-geometry path against it)
_SHARED_GEOMETRY = True
_NO_SCALE = np.zeros((1, 0))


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


class _Team:
    """`cooperation.cluster_velocity` and `cooperation.virtual_centers` of every follower
    of one rollout sub-step, their position-only parts (P_i − P_j, d_ij, f(d_ij), w_ij,
    u_ij, the range tests) computed once for all pairs (B, U, U) with the same
    element-wise operations (the same numbers)."""

    def __init__(self, p: PlannerParams, pos_m: FloatArray, range_m: float) -> None:
        diff = pos_m[:, :, None, :] - pos_m[:, None, :, :]       # (B, U, U, 3) P_i − P_j
        d2 = (diff * diff).sum(axis=-1)
        d = np.sqrt(d2)
        f = switch(d, p.d_attract_m, p.delta_d_m)
        self.u_ij = diff * (-p.v0_mps / np.maximum(d, 1e-9))[..., None]      # eq. (23)
        self.diff, self.pos, self.v_max, self.d2 = diff, pos_m, p.v_max_mps, d2
        self.radius2, self.omega = p.virtual_radius_m ** 2, p.limits.omega_max_rad_s
        self.near = d2 < range_m ** 2
        self.inside = d2 < p.virtual_radius_m ** 2
        self.parked = pos_m + np.array([0.0, 0.0, VIRTUAL_PARK_M])
        self.f = f

    def follower(self, i: int, u_b: FloatArray, ubar: FloatArray
                 ) -> tuple[FloatArray, FloatArray, NDArray[np.bool_], NDArray[np.bool_]]:
        """(u_i (B, 3) of eq. (25) saturated to v_max, the virtual centres (B, i, 3),
        active (B, i), guard_only (B, i): active spheres the straight relative motion does
        nor is near, `cooperation.deflects`) for follower i ≥ 1 on the planned ū_j, j < i."""
        f = self.f[:, i, :i]
        wf = f if i == 1 else cluster_weights(f) * f   # one earlier UAV: w = 1, 1·f = f
        u_a = (wf[..., None] * (self.u_ij[:, i, :i] + ubar[:, :i])).sum(axis=-2)
        rest = 1.0 - np.minimum(np.maximum(wf.sum(axis=-1), 0.0), 1.0)
        u_i = saturate(u_a + rest[..., None] * u_b, self.v_max)
        rel_v = u_i[..., None, :] - ubar[:, :i]
        c = (rel_v * self.diff[:, i, :i]).sum(axis=-1)
        active = (c < 0.0) & self.near[:, i, :i] | self.inside[:, i, :i]
        virt = np.where(active[..., None], self.pos[:, :i], self.parked[:, i:i + 1])
        guard_only = active & ~deflects(self.d2[:, i, :i], c, (rel_v * rel_v).sum(axis=-1),
                                        self.radius2, self.omega)
        return u_i, virt, active, guard_only


class _RealGeometry:
    """The real obstacles' part of `iifds.modulate` at every UAV of one rollout sub-step.

    Γ, n̂, ω̃, the moving-obstacle velocity v and the eq. (20) terms m (both signs of t̂1,
    for the lean rule) depend only on the UAVs' positions, not on the flow being
    modulated, so they are computed once for all U UAVs of the sub-step, (B, U, W), with
    the same element-wise operations as `modulate` on one UAV's (B, W) slice (the same
    numbers); `modulate(i, u, heading)` then finishes UAV i's second stage on its own
    flow. ok is False where some normal is vertical (t̂1 then comes from u): the caller
    uses `modulate` itself.
    """

    def __init__(self, real: ObstacleField, center_m: FloatArray, vel_mps: FloatArray,
                 pos_m: FloatArray, pre: tuple, method: str, moving_decay: float,
                 approach_floor: Floor = 1.0) -> None:
        gam, n_hat = _gamma_normal_at(real, center_m, pos_m)       # (B, U, W), (.., 3)
        self.gam, self.n_hat = gam, n_hat
        # the approach-weighted hand-over (handover.py): ω̃ and v depend on the flow, so
        # `modulate` computes them per UAV
        # approach_floor: a float or (B, U), one f per candidate and UAV
        self.floor, self.vel = np.asarray(approach_floor, dtype=np.float64), vel_mps
        self.off = floor_off(approach_floor)
        self.any_vel = bool(vel_mps.any())
        if self.off:
            self.omega = weights(gam)
        self.lam = moving_decay
        if self.any_vel and self.off:
            self.v = moving_velocity(gam, self.omega, vel_mps, moving_decay)[1]
        self.moving = np.abs(vel_mps).sum(axis=-1) > 0.0                       # (W,)
        # `flyable` acts only where the dominant obstacle's Γ < NEAR_GAMMA (per UAV)
        self.near: list[bool] = (gam.min(axis=-1) < NEAR_GAMMA).any(axis=0).tolist()
        self.lean = self.any_vel and bool(self.moving.any()) and method == "iifds"
        # iifds._terms_pre (t̂1 = (cx, cy, 0) from n̂ alone: u is not read), and with t̂1
        # reversed everywhere for the lean rule (the flow picks per obstacle)
        nir, nis, c, s = pre
        self.cap, m, deg = _terms_pre(gam, n_hat, n_hat[..., 0, :], nir, nis, c, s, method)
        self.ok = deg is None
        self.m_flip = None
        if self.ok and self.lean:
            self.m_flip = _terms_pre(gam, n_hat, n_hat[..., 0, :], nir, nis, c, s, method,
                                     flip=np.ones(gam.shape, dtype=bool))[1]
        self.m = m

    def modulate(self, i: int, u: FloatArray, heading_mps: FloatArray,
                 limits: FlightLimits) -> FloatArray:
        """`iifds.modulate` of flow u (B, 3) by the real obstacles at UAV i, with limits
        (`flyable`, heading_mps (B, 3) the UAV's velocity now)."""
        gam, n_hat = self.gam[:, i], self.n_hat[:, i]
        if self.off:
            omega = self.omega[:, i]
            if self.any_vel:
                v = self.v[:, i]
        else:
            f = self.floor[:, i] if self.floor.ndim else self.floor
            omega = approach_weights(gam, n_hat, u[:, None, :] - self.vel, f)
            if self.any_vel:
                v = moving_velocity(gam, omega, self.vel, self.lam)[1]
        if self.any_vel:
            rel = u - v
        else:
            v, rel = 0.0, u                                   # type: ignore[assignment]
        m = self.m[:, i]
        if self.lean:
            flip = _lean_flip(n_hat, rel, self.moving)
            if flip.any():
                m = np.where(flip[..., None], self.m_flip[:, i], m)   # type: ignore[index]
        out = apply_eq20(rel, v, omega, n_hat, self.cap[:, i], m)
        if not self.near[i]:
            return out
        return flyable(out, v, gam, n_hat, (limits.gamma_min_rad, limits.gamma_max_rad),
                       heading_mps, v_min_mps=limits.v_min_mps)


@functools.lru_cache(maxsize=64)
def _spheres(k: int, radius_m: float) -> ObstacleField:
    """k virtual spheres of radius_m at the origin (a template: `moved` or
    `_gamma_normal_at` give the centres), memoised (its arrays are read-only)."""
    return virtual_spheres(np.zeros((k, 3)), np.zeros((k, 3)), radius_m,
                           [f"uav{j}" for j in range(k)])


def _virtual_stage(tmpl: ObstacleField, centers_m: FloatArray, vel_mps: FloatArray,
                   pos_m: FloatArray, u: FloatArray, pre: tuple, method: str,
                   moving_decay: float, escape_mps: float,
                   guard_only: NDArray[np.bool_] | None = None
                   ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """`iifds.modulate`'s first stage at one follower: flow u (B, 3) at pos_m (B, 3)
    modulated by the k virtual spheres of `tmpl` at centers_m (B, k, 3) moving with
    vel_mps (B, k, 3), with −1/ρ, −1/σ, cos θ, sin θ given (`pre`, per rollout), the
    lee-side rule and `_escape` (limits given) — the same operations as `modulate`.
    Returns (that flow (B, 3), Γ (B, k), n̂ (B, k, 3), ω̃ Γ^{−1/ρ} (B, k)): the last three
    are what the spacing guard (`virtual_rules._keep_clear`) reads. guard_only (B, k)
    given: those spheres are parked above pos_m for the modulation (as `modulate`'s
    guard_only) and read at centers_m by the guard only."""
    guard_at = None
    if guard_only is not None and guard_only.any():
        guard_at = centers_m
        centers_m = np.where(guard_only[..., None], pos_m[..., None, :] + _PARK_UP, centers_m)
    out, gam, n_hat, omega = eq20_pre(tmpl, centers_m, vel_mps, pos_m, u, pre, method,
                                      moving_decay, None)
    out = _escape(out, gam, n_hat, omega, vel_mps, escape_mps)
    if guard_at is not None:
        gam, n_hat = _gamma_normal_at(tmpl, guard_at, pos_m)
        omega = weights(gam)
    coef = omega * np.power(np.maximum(gam, 1.0), pre[0])
    return out, gam, n_hat, coef


def rollout(params: PlannerParams, positions_m: FloatArray, velocities_mps: FloatArray,
            pred: Prediction, real: ObstacleField, rho: FloatArray, sigma: FloatArray,
            theta: FloatArray, dt_s: float, substeps: int, n_uavs: int | None = None,
            probe_steps: int = 0, probe_dt_s: float = 2.0,
            speed_scale: FloatArray | None = None,
            virtual: FloatArray | None = None,
            approach_floor: FloatArray | None = None) -> Rollout:
    """Fly the first `n_uavs` UAVs N = len(pred) − 1 steps for B candidate settings.

    positions/velocities (U, 3) now; rho/sigma/theta (B, U, W) per UAV, per real obstacle.
    probe_steps > 0: then follow each UAV's own guided, modulated streamline from the
    plan's end (`probe`) as the cost-to-go's evidence. speed_scale (B, U) or None: the
    LGVF speed is clip(s · v_i) as in `Planner` (AvoidanceSettings.speed_scale).
    virtual (3, B, U, U − 1) or None: ρ, σ, θ of the virtual spheres
    (AvoidanceSettings.virtual; None: the scenario's). approach_floor (B, U) or None:
    each candidate's f of the hand-over per UAV (AvoidanceSettings.approach_floor; None:
    PlannerParams.approach_floor).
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
    floor = (np.full((b, u_n), p.approach_floor) if approach_floor is None
             else check_floor(approach_floor[:, :u_n], "rollout"))
    gam_out = np.zeros((b, u_n, n_sub, w_real))
    gains = np.asarray(p.phase_gains[: max(u_n - 1, 0)], dtype=np.float64)
    n_team = positions_m.shape[0]
    phi_d = 2.0 * np.pi / n_team
    v_range = p.virtual_range_factor * p.d_safe_m
    tmpl: dict[int, ObstacleField] = {}   # real + k virtual spheres (general path)
    if virtual is None:
        d_rho = np.full((b, u_n, u_n - 1), p.rho) if u_n > 1 else None
        d_sig = np.full((b, u_n, u_n - 1), p.sigma) if u_n > 1 else None
        d_th = np.full((b, u_n, u_n - 1), p.theta_rad) if u_n > 1 else None
    else:
        d_rho, d_sig, d_th = virtual[:, :, :u_n, :u_n - 1]
    # per rollout, not per sub-step: the real obstacles' −1/ρ, −1/σ, cos θ, sin θ of every
    # UAV (B, U, W), the virtual spheres' ρ, σ, θ of follower i and their field templates
    pre_real = None
    # the speed-keeping option (off by default) is not in the shared path: the reference
    # path, through `modulate(speed_band=…)`, flies it
    if w_real and u_n and _SHARED_GEOMETRY and p.speed_keep_band is None:
        if p.method not in METHODS:
            raise ValueError(f"modulate: method must be one of {METHODS}, got {p.method!r}")
        if not p.moving_decay > 0.0:
            raise ValueError(f"modulate: moving_decay (λ_m) must be > 0, got "
                             f"{p.moving_decay!r}")
        r_all = _check_positive("rho", rho[:, :u_n])
        s_all = _check_positive("sigma", sigma[:, :u_n]) if p.method == "iifds" else None
        t_all = np.asarray(theta[:, :u_n], dtype=np.float64)
        pre_real = (-1.0 / r_all, -1.0 if s_all is None else -1.0 / s_all,
                    np.cos(t_all), np.sin(t_all))
    v_pre: list[tuple | None] = [None]
    for i in range(1, u_n if pre_real is not None else 0):
        vr = _check_positive("rho", d_rho[:, i, :i])                          # type: ignore[index]
        vs = _check_positive("sigma", d_sig[:, i, :i]) if p.method == "iifds" else None  # type: ignore[index]
        vt = np.asarray(d_th[:, i, :i], dtype=np.float64)                    # type: ignore[index]
        v_pre.append((-1.0 / vr, -1.0 if vs is None else -1.0 / vs, np.cos(vt), np.sin(vt)))
    escape_mps = p.limits.v_max_mps - p.limits.v_min_mps
    finite = bool(np.isfinite(pos).all() and np.isfinite(vel).all())
    vtmpl = [_spheres(i, p.virtual_radius_m) for i in range(u_n)]
    for s in range(n_sub):
        j, frac = divmod(s, k_sub)
        a = frac / k_sub
        tgt = (1 - a) * pred.target_m[j] + a * pred.target_m[j + 1]
        tvel = pred.target_vel_mps[j]
        ocen = (1 - a) * pred.obstacle_m[j] + a * pred.obstacle_m[j + 1]     # (W, 3)
        ovel = pred.obstacle_vel_mps[j]
        # eqs. (12)–(15), (7), (9)/(10) for every candidate (kernels_team.guidance, as
        # Planner._guidance): the phase law for the first U of the team, the speed scale,
        # v_max where eq. (10) has no positive root (at or below the target's speed)
        goal = p.guidance == "goal"
        ub = np.empty((b, u_n, 3))
        spd = np.empty((b, u_n))
        law = np.empty((b, u_n))
        _kt.guidance(pos, tgt, vel, 0.0 if goal else float(tvel[0]),
                    0.0 if goal else float(tvel[1]), gains,
                    _NO_SCALE if scale is None or goal else scale, p.v0_mps,
                    p.standoff_radius_m, p.v_min_mps, p.v_max_mps, p.height_gain, p.height_m,
                    phi_d, ub, np.empty((b, max(u_n - 1, 0))), spd, law, np.empty((b, u_n)),
                    np.empty((b, u_n), dtype=bool))
        if goal:
            spd = np.full((b, u_n), p.v0_mps)
            ub = goal_velocity(pos - tgt, spd)
        ubar = np.zeros((b, u_n, 3))
        center_real = real.center_m + (ocen - pred.obstacle_m[0])            # (W, 3)
        geo = (_RealGeometry(real, center_real, ovel, pos, pre_real, p.method, p.moving_decay,
                             floor) if pre_real is not None else None)
        if geo is not None and not geo.ok:
            geo = None     # a vertical normal somewhere: t̂1 from u, the general path
        team = _Team(p, pos, v_range) if u_n > 1 else None
        for i in range(u_n):
            virt = pos[:, :i]
            k = i
            g_only = None
            if not i:
                u_i = saturate(ub[:, 0], p.v_max_mps)         # cluster_velocity(0, …)
            else:   # the planner's rule: inactive spheres are parked out of reach
                u_i, virt, act, g_only = team.follower(i, ub[:, i], ubar)  # type: ignore[union-attr]
                if not act.any():  # all parked, in every row: the virtual pass is the
                    k = 0          # identity (to ~1e-38 m/s), so the real field alone
            if geo is not None:
                # the two stages of `modulate` (virtual spheres, then the real obstacles)
                # with the real obstacles' geometry shared by every UAV of this sub-step
                if not k:
                    ubar[:, i] = saturate(geo.modulate(i, u_i, vel[:, i], p.limits),
                                          p.v_max_mps)
                    continue
                first, g_v, n_v, coef_v = _virtual_stage(
                    vtmpl[k], virt, ubar[:, :k], pos[:, i], u_i, v_pre[i], p.method,
                    p.moving_decay, escape_mps, g_only)
                out = geo.modulate(i, first, vel[:, i], p.limits)
                # the spacing guard, as `modulate` applies it after its two stages
                out = _keep_clear(out, first, n_v, coef_v, geo.gam[:, i], geo.n_hat[:, i])
                ubar[:, i] = saturate(out, p.v_max_mps)
                continue
            cen = np.concatenate([np.broadcast_to(center_real, (b, w_real, 3)), virt[:, :k]],
                                 axis=1)
            vv = np.concatenate([np.broadcast_to(ovel, (b, w_real, 3)), ubar[:, :k]], axis=1)
            if k not in tmpl:
                tmpl[k] = real.concat(_spheres(k, p.virtual_radius_m))
            fld = tmpl[k].moved(cen, vv)             # (B, W+k, 3) batched
            if k:
                r_i = np.concatenate([rho[:, i], d_rho[:, i, :i]], axis=1)   # type: ignore[index]
                s_i = np.concatenate([sigma[:, i], d_sig[:, i, :i]], axis=1)  # type: ignore[index]
                t_i = np.concatenate([theta[:, i], d_th[:, i, :i]], axis=1)  # type: ignore[index]
            else:
                r_i, s_i, t_i = rho[:, i], sigma[:, i], theta[:, i]
            ubar[:, i] = saturate(modulate(pos[:, i], u_i, fld, r_i, s_i, t_i,  # type: ignore[arg-type]
                                           p.method, p.moving_decay, p.limits, vel[:, i],
                                           p.speed_keep_band, p.speed_keep_turn_cap,
                                           g_only if k else None, floor[:, i]),
                                  p.v_max_mps)
        if finite and np.isfinite(ubar).all():   # limit_velocity's NaN/inf fallbacks
            # are then no-ops (the state stays finite once it starts finite)
            vel = _limit_finite(vel, ubar, h, p.limits, pos[..., 2])
        else:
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
