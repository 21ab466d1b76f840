"""The rolling search's cost J (docs/rolling.md, NOTES.md "Combination and rolling
optimisation"): `rollout_cost` of a batch of rollouts — the Lyapunov, turn, climb and
speed terms, the optional soft walls inside eq. (3)'s limits, the soft margin band,
the hard constraints (buffered model, eq. 3, spacing) and the probe's cost-to-go.
Pure: no clock, no I/O.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from companion.estimation.prediction import Prediction
from companion.planner.limits import wrap_angle
from companion.planner.params import PlannerParams
from companion.planner.rolling_probe import probe_cost
from companion.planner.rolling_rollout import FloatArray, Rollout

if TYPE_CHECKING:
    from companion.planner.rolling_config import RollingConfig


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
