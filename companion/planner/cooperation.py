"""Cluster keeping between leader and followers (section 4.2.2, eqs. 21–25).

Owns the switch f(d) (21), the weights w_ij (22), the attraction u_ij (23), the
extra-attraction fluid u_a (24) and the initial fluid u = u_a + (1 − Σ w f) u_b (25) of
follower i, built on the already planned velocities ū_j of the UAVs j < i. Collision
avoidance between UAVs (section 4.2.1) is not here: the planner hands the earlier UAVs
to IIFDS as virtual spheres.

`virtual_centers` places the earlier UAVs' virtual spheres (section 4.2.1) for IIFDS:
**[decision]** UAV j < i is a virtual obstacle of follower i only while i is closing on
it, (u_i − ū_j)·(P_i − P_j) < 0, and nearer than a range (the planner's
virtual_range_factor · d_safe), or while i is inside the sphere (then IIFDS makes it
leave, virtual_rules._escape). IFDS damps separating relative motion as much as
approaching motion, and a sphere's influence decays only as (d_safe/d)^{2/ρ}: without
this rule a follower can lock just ahead of the leader and the phase spacing settles
~10° off 2π/n (docs/planner.md). An inactive sphere is parked VIRTUAL_PARK_M away,
where Γ ≈ 1e196 makes its weight and modulation vanish to rounding, so the field keeps
one shape across a batch (the rolling optimiser's rollout uses the same function).
**[decision]** Of the active spheres, only those that `deflects` (the straight relative
motion comes near the sphere, Γ < NEAR_GAMMA, within a half turn at ω_max) bend the flow
by eq. (20); the others are read by the spacing guard alone (`iifds.modulate`'s
guard_only): a follower passing wide of an earlier UAV was otherwise bent outward for
minutes and locked behind it (docs/planner.md, "Deflect only a motion that comes near").
**[decision]** `pass_sides`: with the scenario's settings (no search), a virtual sphere is
passed over or under, θ = ±π/2 in eq. (16) by the sign of the follower's height above the
earlier UAV: eq. (20)'s push with θ = 0 is horizontal, on the standoff circle radial, and
a follower overtaking an earlier UAV was held 50–120 m off the circle for the whole pass
(docs/planner.md, "Back on the circle at every team size").

Decisions: Δd defaults to 0.1 d_inf (NOTES); in (22) 1 − f is clamped ≥ 0 and a 0/0
term (two UAVs both beyond d_inf) counts ½; the weights are the paper's, not
normalised, and Σ w f is clipped to [0, 1]; ‖u_ij + ū_j‖ can reach 2 v0, so the result is
saturated to v_max when one is given. Functions take a leading batch axis.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner import kernels_team as _kt
from companion.planner.virtual_rules import NEAR_GAMMA

FloatArray = NDArray[np.float64]

#: Offset (m, straight up) at which an inactive virtual sphere is parked.
VIRTUAL_PARK_M = 1e100

#: θ of eq. (16) for the virtual spheres under the pass rule (`pass_sides` gives its sign)
PASS_THETA_RAD = math.pi / 2


def switch(d_m: ArrayLike, d_inf_m: float, delta_d_m: float) -> FloatArray:
    """Eq. (21): f = ½[1 + tanh((d − d_inf + Δd/2)/(Δd/8))], in [0, 1]."""
    if not delta_d_m > 0:
        raise ValueError(f"switch: delta_d_m must be > 0, got {delta_d_m!r}")
    d = np.asarray(d_m, dtype=np.float64)
    return 0.5 * (1.0 + np.tanh((d - d_inf_m + 0.5 * delta_d_m) / (delta_d_m / 8.0)))


def cluster_weights(f: ArrayLike) -> FloatArray:
    """Eq. (22): w_ij over the K = i − 1 earlier UAVs, f (..., K) → (..., K).

    w = 1 for K = 1; otherwise w_j = Π_{k≠j} g_k / (g_k + g_j) with g = 1 − f ≥ 0.
    """
    ff = np.asarray(f, dtype=np.float64)
    k = ff.shape[-1]
    if k <= 1:
        return np.ones_like(ff)
    out = np.empty(ff.shape)
    if ff.size:                                  # the loop: kernels_team.cluster_w
        _kt.cluster_w(ff.reshape(-1, k), out.reshape(-1, k))
    return out


def cluster_velocity(i: int, positions_m: ArrayLike, planned_mps: ArrayLike,
                     u_b: ArrayLike, d_inf: float, delta_d: float, v0: float,
                     v_max_mps: float | None = None) -> FloatArray:
    """Eq. (25) for UAV i (0-based; 0 is the leader, which gets u_b unchanged).

    positions_m (..., N, 3); planned_mps (..., N, 3) the ū_j (rows j < i are used);
    u_b (..., 3) UAV i's own guidance field; d_inf, delta_d in m; v0 in m/s (eq. 23).
    Returns (..., 3), saturated to ‖·‖ ≤ v_max_mps when given.
    """
    p = np.asarray(positions_m, dtype=np.float64)
    ub = np.asarray(u_b, dtype=np.float64)
    if not 0 <= i < p.shape[-2]:
        raise ValueError(f"cluster_velocity: UAV index {i} out of range for "
                         f"{p.shape[-2]} UAVs")
    if i == 0:
        out = ub
    else:
        ubar = np.asarray(planned_mps, dtype=np.float64)[..., :i, :]
        diff = p[..., i:i + 1, :] - p[..., :i, :]          # (..., K, 3) P_i − P_j
        d = np.sqrt((diff * diff).sum(axis=-1))            # (..., K)
        f = switch(d, d_inf, delta_d)
        w = cluster_weights(f)
        wf = w * f
        u_ij = diff * (-v0 / np.maximum(d, 1e-9))[..., None]
        u_a = (wf[..., None] * (u_ij + ubar)).sum(axis=-2)
        rest = 1.0 - np.minimum(np.maximum(wf.sum(axis=-1), 0.0), 1.0)
        out = u_a + rest[..., None] * ub
    if v_max_mps is not None:
        out = saturate(out, v_max_mps)
    return out


def saturate(v_mps: ArrayLike, v_max_mps: float) -> FloatArray:
    """Scale each (..., 3) vector down to ‖v‖ ≤ v_max_mps (direction kept)."""
    v = np.asarray(v_mps, dtype=np.float64)
    out = np.empty(v.shape)
    if v.size:                                   # the loop: kernels_team.saturate
        _kt.saturate(v.reshape(-1, 3), float(v_max_mps), out.reshape(-1, 3))
    return out


def virtual_centers(p_i: ArrayLike, u_i: ArrayLike, p_prev: ArrayLike, ubar_prev: ArrayLike,
                    range_m: float, radius_m: float = 0.0
                    ) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Centres of follower i's virtual spheres and which of them are active.

    p_i, u_i (..., 3): UAV i's position and initial flow (eq. 25); p_prev, ubar_prev
    (..., K, 3): the K = i earlier UAVs and their planned ū_j. Active: closing and nearer
    than range_m, or inside the sphere (nearer than radius_m) whatever the motion.
    Returns centres (..., K, 3) (P_j when active, else parked VIRTUAL_PARK_M above P_i)
    and active (..., K).
    """
    pi = np.asarray(p_i, dtype=np.float64)[..., None, :]
    pj = np.asarray(p_prev, dtype=np.float64)
    diff = pi - pj
    rel_v = np.asarray(u_i, dtype=np.float64)[..., None, :] - np.asarray(ubar_prev,
                                                                         dtype=np.float64)
    d2 = (diff * diff).sum(axis=-1)
    active = (((rel_v * diff).sum(axis=-1) < 0.0) & (d2 < range_m**2)) | (d2 < radius_m**2)
    parked = pi + np.array([0.0, 0.0, VIRTUAL_PARK_M])
    return np.where(active[..., None], pj, parked), active


def hits_sphere(d2_m2: ArrayLike, closing_m2ps: ArrayLike, rel2_m2ps2: ArrayLike,
                radius2_m2: float, horizon_s: float = math.inf) -> NDArray[np.bool_]:
    """Whether the straight relative motion comes within a sphere: ‖P_i − P_j + (u_i − ū_j) t‖
    < radius for some t in [0, horizon_s], from d² = ‖P_i − P_j‖², the closing product
    c = (u_i − ū_j)·(P_i − P_j) and ‖u_i − ū_j‖² (closest approach at
    t* = clip(−c/‖·‖², 0, horizon_s): d² + t*(2c + ‖·‖² t*))."""
    d2 = np.asarray(d2_m2, dtype=np.float64)
    c = np.asarray(closing_m2ps, dtype=np.float64)
    r2 = np.asarray(rel2_m2ps2, dtype=np.float64)
    t = np.minimum(np.where(c < 0.0, -c / np.maximum(r2, 1e-300), 0.0), horizon_s)
    return d2 + t * (2.0 * c + r2 * t) < radius2_m2


def deflects(d2_m2: ArrayLike, closing_m2ps: ArrayLike, rel2_m2ps2: ArrayLike,
             radius2_m2: float, omega_max_rad_s: float) -> NDArray[np.bool_]:
    """Whether a virtual sphere in play deflects follower i's flow (eq. 20): within the
    time of a half turn at the rate limit, π/ω_max, the straight relative motion comes
    near the sphere, Γ = d²/radius² < NEAR_GAMMA (the "near" of `iifds.flyable` and the
    spacing guard). Else the sphere is guard-only (docs/planner.md, "Deflect only a
    motion that comes near")."""
    return hits_sphere(d2_m2, closing_m2ps, rel2_m2ps2, NEAR_GAMMA * radius2_m2,
                       math.pi / omega_max_rad_s)


def pass_sides(z_m: ArrayLike) -> FloatArray:
    """sin θ (N, N − 1) of the earlier UAVs' virtual spheres at each UAV under the pass rule
    (θ = ±PASS_THETA_RAD): row i, column j < N − 1 is +1 where UAV i is at or above UAV j
    (the push −(n̂·(u − ū_j)) Γ^{-1/σ} t̂ of eq. (20) on a closing flow then points along
    −t̂2, up and over the sphere), −1 where it is below (+t̂2, down and under). z_m (N,) the
    UAVs' altitudes (m). Columns j ≥ i are never used (only earlier UAVs are spheres)."""
    z = np.asarray(z_m, dtype=np.float64)
    if z.ndim != 1:
        raise ValueError(f"pass_sides: z_m must be (N,), got shape {z.shape}")
    return np.where(z[:, None] >= z[None, :-1], 1.0, -1.0)
