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
from companion.planner.iifds import modulate
from companion.planner.lgvf import goal_velocity, lgvf_velocity, moving_target_velocity
from companion.planner.obstacles import ObstacleField, gamma
from companion.planner.params import PlannerParams

FloatArray = NDArray[np.float64]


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
    for k in range(steps):
        rel = pos - tgt
        if p.guidance == "goal":
            u = goal_velocity(rel, spd)
        else:
            u = lgvf_velocity(rel, spd, p.standoff_radius_m, p.height_m, p.height_gain,
                              np.arctan2(vel[..., 1], vel[..., 0]))
            if t_speed > 0.0:
                u = moving_target_velocity(u, tvel, spd)
        fld = real.moved(traj[k] - dt_s * ovel, ovel)
        vel = saturate(modulate(pos, u, fld, rho, sigma, theta, p.method, p.moving_decay),
                       p.v_max_mps)
        vxy = np.hypot(vel[..., 0], vel[..., 1])   # no steeper than eq. (3)'s γ limits
        vel[..., 2] = np.clip(vel[..., 2], tan_lo * vxy, tan_hi * vxy)
        pos = pos + vel * dt_s
        pts[:, :, k + 1] = pos
    return pts, gamma(real.moved(traj, np.broadcast_to(ovel, traj.shape)), pts[:, :, 1:])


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
