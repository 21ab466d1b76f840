"""Cost-to-go probe of the rolling optimisation (companion.planner.rolling).

Owns `probe` (a cheap continuation of each candidate's own guided, IIFDS-modulated
streamline for a few kilometres beyond the N-step rollout) and `probe_cost` (what the
probe costs: entries into the buffered obstacle model or out of the height band, and the
shortfall of progress toward where the guidance leads). The N-step horizon (≈ 250 m)
cannot see the back wall of a kilometre-wide concave trap in time to climb out of it at
γ ≤ 30°; the probe can (docs/rolling.md).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.estimation.prediction import Prediction
from companion.planner.cooperation import saturate
from companion.planner.iifds import (
    METHODS,
    _check_positive,
    _terms_pre,
    apply_eq20,
    modulate,
    moving_velocity,
    weights,
)
from companion.planner.lgvf import goal_velocity, lgvf_velocity, moving_target_velocity
from companion.planner.obstacle_gamma import _gamma_normal_at
from companion.planner.obstacles import ObstacleField, gamma
from companion.planner.params import PlannerParams

FloatArray = NDArray[np.float64]

#: False: the probe modulates through `iifds.modulate` on a moved field (the reference
#: path; `benchmarks/bench_rolling.py --check` and tests/planner/test_rollout_speed.py
#: compare the inlined path with it bit for bit)
_INLINE_MODULATE = True


def probe(params: PlannerParams, pos_m: FloatArray, vel_mps: FloatArray, pred: Prediction,
          real: ObstacleField, rho: FloatArray, sigma: FloatArray, theta: FloatArray,
          steps: int, dt_s: float) -> tuple[FloatArray, FloatArray]:
    """The cost-to-go probe: from pos_m (B, U, 3), `steps` explicit-Euler steps of dt_s on
    each UAV's own streamline (guidance to the last predicted target, IIFDS-modulated by
    the real obstacles moving on from their last predicted place at their last predicted
    velocity, with the candidate's ρ, σ, θ,
    saturated to v_max, γ clipped to its limits; no other part of eq. (3), no
    cooperation). It sees what the N-step rollout
    cannot: whether this candidate's flow leads past the obstacles ahead or into them
    (pushed through an overlap, or stalled in a concave pocket).
    Returns (points (B, U, steps+1, 3), Γ (B, U, steps, W))."""
    p = params
    b, u_n = pos_m.shape[:2]
    w_real = real.size
    pts = np.empty((b, u_n, steps + 1, 3))
    pts[:, :, 0] = pos_m
    if steps == 0 or w_real == 0:
        return pts[:, :, :1], np.zeros((b, u_n, 0, w_real))
    cen = real.center_m + (pred.obstacle_m[-1] - pred.obstacle_m[0])
    ovel = pred.obstacle_vel_mps[-1]
    traj = cen + dt_s * np.arange(1, steps + 1)[:, None, None] * ovel            # (L, W, 3)
    tgt, tvel = pred.target_m[-1], pred.target_vel_mps[-1]
    t_speed = math.hypot(tvel[0], tvel[1])
    spd = np.full((b, u_n), p.v0_mps)
    tan_lo, tan_hi = math.tan(p.limits.gamma_min_rad), math.tan(p.limits.gamma_max_rad)
    pos, vel = pos_m, vel_mps
    # modulate's checks and −1/ρ, −1/σ, cos θ, sin θ once per probe, not per step
    if p.method not in METHODS:
        raise ValueError(f"modulate: method must be one of {METHODS}, got {p.method!r}")
    if not p.moving_decay > 0.0:
        raise ValueError(f"modulate: moving_decay (λ_m) must be > 0, got {p.moving_decay!r}")
    r_chk = _check_positive("rho", rho)
    s_chk = _check_positive("sigma", sigma) if p.method == "iifds" else None
    t_arr = np.asarray(theta, dtype=np.float64)
    pre = (-1.0 / r_chk, -1.0 if s_chk is None else -1.0 / s_chk, np.cos(t_arr), np.sin(t_arr))
    for k in range(steps):
        rel = pos - tgt
        if p.guidance == "goal":
            u = goal_velocity(rel, spd)
        else:
            u = lgvf_velocity(rel, spd, p.standoff_radius_m, p.height_m, p.height_gain,
                              np.arctan2(vel[..., 1], vel[..., 0]))
            if t_speed > 0.0:
                u = moving_target_velocity(u, tvel, spd)
        if _INLINE_MODULATE:
            ub = _modulate_real(real, traj[k] - dt_s * ovel, ovel, pos, u, pre, p.method,
                                p.moving_decay)
        else:
            ub = modulate(pos, u, real.moved(traj[k] - dt_s * ovel, ovel), rho, sigma, theta,
                          p.method, p.moving_decay)
        vel = saturate(ub, p.v_max_mps)
        vxy = np.hypot(vel[..., 0], vel[..., 1])   # no steeper than eq. (3)'s γ limits
        vel[..., 2] = np.clip(vel[..., 2], tan_lo * vxy, tan_hi * vxy)
        pos = pos + vel * dt_s
        pts[:, :, k + 1] = pos
    return pts, gamma(real.moved(traj, np.broadcast_to(ovel, traj.shape)), pts[:, :, 1:])


def _modulate_real(real: ObstacleField, center_m: FloatArray, vel_mps: FloatArray,
                   pos_m: FloatArray, u: FloatArray, pre: tuple, method: str,
                   moving_decay: float) -> FloatArray:
    """iifds.modulate(pos_m, u, real.moved(center_m, vel_mps), ρ, σ, θ, method,
    moving_decay) (no limits) with −1/ρ, −1/σ, cos θ, sin θ given: the same operations."""
    moving = np.abs(vel_mps).sum(axis=-1) > 0.0
    return eq20_pre(real, center_m, vel_mps, pos_m, u, pre, method, moving_decay, moving)[0]


def eq20_pre(field: ObstacleField, center_m: FloatArray, vel_mps: FloatArray,
             pos_m: FloatArray, u: FloatArray, pre: tuple, method: str, moving_decay: float,
             moving: NDArray[np.bool_] | None
             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Eq. (20) of `iifds.modulate` (no limits) on `field` moved to center_m / vel_mps,
    with −1/ρ, −1/σ, cos θ, sin θ given (`pre`) and the lean rule's moving mask (None:
    off): (ū, Γ, n̂, ω̃), the same operations as `modulate`. Shared by the probe and the
    rollout's virtual stage."""
    gam, n_hat = _gamma_normal_at(field, center_m, pos_m)
    omega = weights(gam)
    v: FloatArray | float
    if vel_mps.any():
        v = moving_velocity(gam, omega, vel_mps, moving_decay)[1]
        rel = u - v
    else:
        v, rel = 0.0, u
    cap, m, _ = _terms_pre(gam, n_hat, u, *pre, method, rel, moving)
    return apply_eq20(rel, v, omega, n_hat, cap, m), gam, n_hat, omega


def _distance_to_go(p: PlannerParams, rel: FloatArray) -> FloatArray:
    """Distance (m) from rel = P − P_target (..., 3) to where the guidance leads: the goal
    point (`guidance = "goal"`) or the standoff circle at height H."""
    if p.guidance == "goal":
        return np.linalg.norm(rel, axis=-1)
    return np.hypot(np.hypot(rel[..., 0], rel[..., 1]) - p.standoff_radius_m,
                    np.abs(rel[..., 2]) - p.height_m)


def probe_cost(p: PlannerParams, probe_m: FloatArray, gamma_probe: FloatArray,
               target_m: FloatArray, length_m: float, penalty: float, w_progress: float
               ) -> FloatArray:
    """Cost-to-go (B, U) from a probe (B, U, L+1, 3) with Γ (B, U, L, W), toward the
    target at target_m (3,): penalty × its entries into the buffered
    obstacle model or out of [h_min, h_max] (depth in √Γ or in buffers, + 1 per point
    outside) + w_progress × (shortfall)²,
    shortfall = 1 − (distance to go gained along the probe) / (what straight flight at v0
    would gain, at most the distance left): 0 when the flow leads on, ≈ 1 when it stalls
    against a wall, > 1 when it turns back."""
    inside = np.maximum(1.0 - np.sqrt(np.minimum(gamma_probe, 4.0)), 0.0)
    pen = 10.0 * inside.sum(axis=(-1, -2)) + (inside > 0).sum(axis=(-1, -2))
    z = probe_m[:, :, 1:, 2]   # below h_min or above h_max: as deep as the buffer
    out = np.maximum(np.maximum(p.limits.h_min_m - z, z - p.limits.h_max_m), 0.0)
    pen = pen + (10.0 * out / max(p.buffer_m, 1.0) + (out > 0)).sum(axis=-1)
    d = _distance_to_go(p, probe_m[:, :, [0, -1]] - target_m)
    best = np.maximum(np.minimum(length_m, d[..., 0]), 1.0)
    short = np.maximum(1.0 - (d[..., 0] - d[..., 1]) / best, 0.0)
    return penalty * pen + w_progress * short ** 2
