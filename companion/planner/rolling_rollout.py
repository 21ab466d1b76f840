"""The batched N-step rollout of the rolling search (section 5.2): the planner's
dynamics with a leading batch axis B of candidate settings.

Owns `Rollout` (its result) and `rollout`: leader first, each follower with cluster
keeping (eq. 25) on the planned ū_j, j < i, the earlier UAVs as virtual spheres (their
ρ, σ, θ optionally per candidate), the phase speeds (optionally scaled per UAV),
saturation to v_max, `limit_velocity` (eq. 3) at every sub-step — the same numbers as
`Planner.step` (tests/planner/test_rolling.py, test_speed_scale.py). Pure: no clock, no I/O.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from companion.estimation.prediction import Prediction
from companion.planner.cooperation import cluster_velocity, saturate, virtual_centers
from companion.planner.iifds import modulate
from companion.planner.lgvf import goal_velocity, lgvf_velocity, moving_target_velocity
from companion.planner.limits import limit_velocity
from companion.planner.obstacles import ObstacleField, gamma, virtual_spheres
from companion.planner.params import PlannerParams
from companion.planner.phase import phase_angles, phase_speeds
from companion.planner.rolling_probe import probe

FloatArray = NDArray[np.float64]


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
            speed_scale: FloatArray | None = None,
            virtual: FloatArray | None = None) -> Rollout:
    """Fly the first `n_uavs` UAVs N = len(pred) − 1 steps for B candidate settings.

    positions/velocities (U, 3) now; rho/sigma/theta (B, U, W) per UAV, per real obstacle.
    probe_steps > 0: then follow each UAV's own guided, modulated streamline from the
    plan's end (`probe`) as the cost-to-go's evidence. speed_scale (B, U) or None: the
    LGVF speed is clip(s · v_i) as in `Planner` (AvoidanceSettings.speed_scale).
    virtual (3, B, U, U − 1) or None: ρ, σ, θ of the virtual spheres
    (AvoidanceSettings.virtual; None: the scenario's).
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
    tmpl = [real.concat(virtual_spheres(np.zeros((i, 3)), np.zeros((i, 3)), p.virtual_radius_m,
                                        [f"uav{j}" for j in range(i)])) for i in range(u_n)]
    if virtual is None:
        d_rho = np.full((b, u_n, u_n - 1), p.rho) if u_n > 1 else None
        d_sig = np.full((b, u_n, u_n - 1), p.sigma) if u_n > 1 else None
        d_th = np.full((b, u_n, u_n - 1), p.theta_rad) if u_n > 1 else None
    else:
        d_rho, d_sig, d_th = virtual[:, :, :u_n, :u_n - 1]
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
            u_i = cluster_velocity(i, pos, ubar, ub[:, i], p.d_attract_m, p.delta_d_m,
                                   p.v0_mps, p.v_max_mps)
            virt = pos[:, :i]
            k = i
            if i:   # the planner's rule: inactive spheres are parked out of reach
                virt, act = virtual_centers(pos[:, i], u_i, pos[:, :i], ubar[:, :i], v_range,
                                            p.virtual_radius_m)
                if not act.any():  # all parked, in every row: the virtual pass is the
                    k = 0          # identity (to ~1e-38 m/s), so the real field alone
            cen = np.concatenate([np.broadcast_to(center_real, (b, w_real, 3)), virt[:, :k]],
                                 axis=1)
            vv = np.concatenate([np.broadcast_to(ovel, (b, w_real, 3)), ubar[:, :k]], axis=1)
            fld = tmpl[k].moved(cen, vv)             # (B, W+k, 3) batched
            if k:
                r_i = np.concatenate([rho[:, i], d_rho[:, i, :i]], axis=1)   # type: ignore[index]
                s_i = np.concatenate([sigma[:, i], d_sig[:, i, :i]], axis=1)  # type: ignore[index]
                t_i = np.concatenate([theta[:, i], d_th[:, i, :i]], axis=1)  # type: ignore[index]
            else:
                r_i, s_i, t_i = rho[:, i], sigma[:, i], theta[:, i]
            ubar[:, i] = saturate(modulate(pos[:, i], u_i, fld, r_i, s_i, t_i,  # type: ignore[arg-type]
                                           p.method, p.moving_decay, p.limits, vel[:, i],
                                           p.speed_keep_band, p.speed_keep_turn_cap),
                                  p.v_max_mps)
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
