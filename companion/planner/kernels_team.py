"""Compiled kernels of the planner step's team-level blocks (numba; see `kernels`).

Owns the loops behind: the fused guidance of eqs. (12)–(15), (7), (9)/(10) for B teams
(`guidance`: `Planner._guidance` with B = 1 and the rolling rollout's candidates), the
eq. (3) filter (`limit`, for `limits._limit_finite`), the cluster weights of eq. (22)
(`cluster_w` for `cooperation.cluster_weights`, `cluster_weights` for every follower at
once), `cooperation.saturate` (`saturate`), and the planner's batch of rows (`plan_rows`,
`plan_tail`) and a follower's real-obstacle stage (`follower_real`), composed from the
per-obstacle kernels of `kernels` (one implementation per formula). Same rules as
`kernels`: explicit any-layout signatures, no fastmath, pure (no clock, no I/O).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.planner import kernels as _kk
from companion.planner.kernel_build import lazy, registrar
from companion.planner.kernels import HEADING_EPS_MPS, R_EPS_M

# compiled on first use, as `kernels` (see there): `_load` compiles `kernels` first and
# binds the helpers these kernels call
_PENDING: list = []
_NAMES: set[str] = set()
_LOADED = False
_kernel = registrar(_PENDING, _NAMES)
_SHARED = ("_eq20_sum", "_max", "_min", "_mod2pi", "apply_eq20", "lean_flip",
           "moving_velocity", "terms", "weights")
# bound by `_load`
_F8: Any = None
_B1: Any = None
_I8: Any = None
_ro: Any = None
_rw: Any = None
_void: Any = None
_eq20_sum: Any = None
_max: Any = None
_min: Any = None
_mod2pi: Any = None
apply_eq20: Any = None
lean_flip: Any = None
moving_velocity: Any = None
terms: Any = None
weights: Any = None


def _bind_shared(g: dict) -> None:
    """`kernels`' helpers this module's kernels call (compiling `kernels` first)."""
    for name in _SHARED:
        g[name] = getattr(_kk, name)


# compile (or load from the cache) `kernels` and then every kernel here, once
_load, __getattr__ = lazy(globals(), _PENDING, _NAMES, before=_bind_shared)


@_kernel(lambda: _void(_ro(1), _ro(1), _ro(1), _ro(2), _ro(1), _ro(2), _ro(2), _ro(1, _B1),
                 _ro(1, _B1), _B1, _rw(1)))
def follower_real(u, v, om, n_hat, cap, m, t1, flip_b, moving, lean, out):  # pragma: no cover
    """A follower's real-obstacle stage of eq. (20) on the batch rows' terms (Planner._plan):
    rel = u − v (u, v (3,)); with the lean rule (lean), t̂1 reversed (m += 2 t1, t1 (W, 2)
    the t̂1 part of m) where this flow's flip (`lean_flip`: moving (W,) and t̂1·rel > 0)
    differs from the batch row's flip_b (W,); then ū = rel − Σ ω̃ min(n̂·rel, cap) m + v."""
    r0, r1, r2 = u[0] - v[0], u[1] - v[1], u[2] - v[2]
    mm = m
    if lean:
        mm = np.empty(m.shape)
        for w in range(m.shape[0]):
            mm[w, 0], mm[w, 1], mm[w, 2] = m[w, 0], m[w, 1], m[w, 2]
            f = moving[w] and n_hat[w, 1] * r0 - n_hat[w, 0] * r1 > 0.0
            if f != flip_b[w]:
                mm[w, 0] += 2.0 * t1[w, 0]
                mm[w, 1] += 2.0 * t1[w, 1]
    s0, s1, s2 = _eq20_sum(r0, r1, r2, om, n_hat, cap, mm)
    out[0] = r0 - s0 + v[0]
    out[1] = r1 - s1 + v[1]
    out[2] = r2 - s2 + v[2]


@_kernel(lambda: _void(_ro(2), _ro(2), _ro(1), _F8, _F8, _F8, _F8, _F8, _F8, _F8, _F8, _rw(2)))
def limit(v_prev, v_des, z, dt_s, v_min, v_max, omega_max, tan_gmin, tan_gmax, h_min,
          h_max, out):  # pragma: no cover - compiled
    """The eq. (3) filter (limits._limit_finite) per row: v_prev, v_des (M, 3), z (M,)
    finite; out (M, 3). Heading turned toward ψ_des by ≤ ω_max dt, horizontal speed
    ‖v_des,xy‖ cos(what is left of the turn) in [v_min, v_max], v_z inside the altitude
    band over dt and then within the γ limits."""
    max_turn = omega_max * dt_s
    for i in range(v_prev.shape[0]):
        px, py = v_prev[i, 0], v_prev[i, 1]
        dx, dy = v_des[i, 0], v_des[i, 1]
        psi_prev = math.atan2(py, px)
        speed_des = math.hypot(dx, dy)
        psi_des = math.atan2(dy, dx) if speed_des > HEADING_EPS_MPS else psi_prev
        want = _mod2pi(psi_des - psi_prev + math.pi) - math.pi
        turn = _min(_max(want, -max_turn), max_turn)
        if math.hypot(px, py) > HEADING_EPS_MPS:
            psi = psi_prev + turn
            left = want - turn
        else:
            psi = psi_des
            left = 0.0
        speed = _min(_max(speed_des * math.cos(left), v_min), v_max)
        vz = _min(_max(v_des[i, 2], (h_min - z[i]) / dt_s), (h_max - z[i]) / dt_s)
        vz = _min(_max(vz, speed * tan_gmin), speed * tan_gmax)
        out[i, 0] = speed * math.cos(psi)
        out[i, 1] = speed * math.sin(psi)
        out[i, 2] = vz


@_kernel(lambda: _void(_ro(3), _ro(1), _ro(3), _F8, _F8, _ro(1), _ro(2), _F8, _F8, _F8, _F8, _F8,
                _F8, _F8, _rw(3), _rw(2), _rw(2), _rw(2), _rw(2), _rw(2, _B1)))
def guidance(pos, tgt, vel, tvx, tvy, gains, scale, v0, big_r, v_min, v_max, height_gain,
             height_m, phi_d, u, err, speeds, law, alpha, no_root):  # pragma: no cover
    """Eqs. (12)–(15), (7), (9)/(10) for B teams of N UAVs (Planner._guidance, B = 1, and
    the rollout's candidates): pos (B, N, 3) the UAVs, tgt (3,) the target (rel = P − P_t),
    vel (B, N, 3) (the heading where r < R_EPS_M), target velocity (tvx, tvy), gains
    (N − 1,) the k_i (a prefix of a larger team's: phi_d = 2π / its size), scale (B, N)
    the speed scale or empty. Writes u (B, N, 3); err (B, N − 1) the phase errors; speeds
    (B, N) the commanded horizontal speeds v_i = clip(v0 − R Σ_{j<i} k_j e_j) (× scale,
    clipped again), v_max where at or below the target's speed (eq. 10 has no root);
    law (B, N) the same without the scale; alpha (B, N) (1 for a static target, 0 where
    no root) and no_root (B, N)."""
    n_b, n = pos.shape[0], pos.shape[1]
    tx, ty, tz = tgt[0], tgt[1], tgt[2]
    target_speed = math.hypot(tvx, tvy)
    moving = target_speed > 0.0
    big_r2 = big_r * big_r
    scaled = scale.size > 0
    for bb in range(n_b):
        if n > 0:
            speeds[bb, 0] = v0
        acc = 0.0
        prev = math.atan2(pos[bb, 0, 1] - ty, pos[bb, 0, 0] - tx) if n > 0 else 0.0
        for i in range(1, n):
            ph = math.atan2(pos[bb, i, 1] - ty, pos[bb, i, 0] - tx)
            e = _mod2pi(ph - prev - phi_d + math.pi) - math.pi
            err[bb, i - 1] = e
            acc += gains[i - 1] * e                         # Σ_{j<i} k_j e_j
            speeds[bb, i] = v0 - big_r * acc
            prev = ph
        for i in range(n):
            s = _min(_max(speeds[bb, i], v_min), v_max)
            s_law = s
            if scaled:
                s = _min(_max(s * scale[bb, i], v_min), v_max)
            if moving and s <= target_speed:
                s = v_max   # eq. (10) has no positive root at or below the target's speed
            if moving and s_law <= target_speed:
                s_law = v_max
            speeds[bb, i] = s
            law[bb, i] = s_law
            x, y, h = pos[bb, i, 0] - tx, pos[bb, i, 1] - ty, pos[bb, i, 2] - tz
            r = math.hypot(x, y)
            if r < R_EPS_M:
                psi = math.atan2(vel[bb, i, 1], vel[bb, i, 0])
                ex, ey = math.cos(psi), math.sin(psi)
            else:
                rs = _max(r, R_EPS_M)
                ex, ey = x / rs, y / rs
            r2 = r * r
            sc = s / (r2 + big_r2)
            radial = big_r2 - r2
            tangential = r * (2.0 * big_r)
            ux = sc * (radial * ex - tangential * ey)
            uy = sc * (radial * ey + tangential * ex)
            u[bb, i, 2] = sc * -height_gain * (h * h - height_m * height_m)
            if moving:
                a = ux * ux + uy * uy
                b = ux * tvx + uy * tvy
                c = (tvx * tvx + tvy * tvy) - s * s
                if c < 0 and a > 0:
                    al = (math.sqrt(_max(b * b - a * c, 0.0)) - b) / a
                    u[bb, i, 0] = al * ux + tvx
                    u[bb, i, 1] = al * uy + tvy
                    alpha[bb, i] = al
                    no_root[bb, i] = False
                else:
                    kk = s / target_speed
                    u[bb, i, 0] = 0.0 * ux + kk * tvx
                    u[bb, i, 1] = 0.0 * uy + kk * tvy
                    alpha[bb, i] = 0.0
                    no_root[bb, i] = True
            else:
                u[bb, i, 0] = ux
                u[bb, i, 1] = uy
                alpha[bb, i] = 1.0
                no_root[bb, i] = False


@_kernel(inline="always")
def _cluster_w(f, k, j):
    """Eq. (22)'s w_j over the first k entries of f (1-D): Π_{m<k, m≠j} g_m / (g_m + g_j)
    (a 0/0 term ½), g = clip(1 − f, 0, 1)."""
    gj = _min(_max(1.0 - f[j], 0.0), 1.0)
    p = 1.0
    for m in range(k):
        if m == j:
            continue
        gm = _min(_max(1.0 - f[m], 0.0), 1.0)
        den = gm + gj
        p *= gm / den if den > 0 else 0.5
    return p


@_kernel(lambda: _void(_ro(2), _rw(2)))
def cluster_w(f, out):  # pragma: no cover - compiled
    """Eq. (22) per row (cooperation.cluster_weights): f (M, K) the switch of a follower's
    K earlier UAVs → w (M, K) (1 when K = 1)."""
    m_rows, k = f.shape
    for r in range(m_rows):
        for j in range(k):
            out[r, j] = _cluster_w(f[r], k, j)


@_kernel(lambda: _void(_ro(2), _rw(2), _rw(1)))
def cluster_weights(f, wf, rest):  # pragma: no cover - compiled
    """Eq. (22) × f for every follower over the earlier UAVs (Planner._cluster_weights):
    f (N, N) the switch f(d_ij); wf (N, N) = w_ij f_ij for j < i (`_cluster_w` over
    f[i, :i]), 0 for j ≥ i; rest (N,) = 1 − clip(Σ_j w_ij f_ij, 0, 1)."""
    n = f.shape[0]
    for i in range(n):
        tot = 0.0
        for j in range(n):
            if j >= i:
                wf[i, j] = 0.0
                continue
            wf[i, j] = _cluster_w(f[i], i, j) * f[i, j]
            tot += wf[i, j]
        rest[i] = 1.0 - _min(_max(tot, 0.0), 1.0)


@_kernel(lambda: _B1(_ro(2), _rw(3), _I8, _ro(2), _ro(3), _ro(2, _B1), _B1, _F8, _B1, _ro(2),
                     _ro(2),
                _ro(2), _ro(2), _B1, _rw(2), _rw(2), _rw(2), _rw(2), _rw(2, _B1), _rw(2),
                _rw(3), _rw(3), _rw(2, _B1), _rw(2)))
def plan_rows(gam, n_hat, w, u0, vel, moving, lean, lam, om_given, neg_inv_rho,
              neg_inv_sigma, cos_t, sin_t, iifds, decay, om, v_real, rel, flip, cap, m, t1,
              deg, out):  # pragma: no cover - compiled
    """The planner's batch of rows (Planner._plan), every UAV at once, on the geometry
    of `gamma_normal`: gam (N, K), n_hat (N, K, 3) of the W real obstacles then the N − 1
    virtual spheres at P_0 … P_{N−2} (UAV i's own sphere, n̂ = 0 there, gets the dummy
    normal x̂: never used, and it would send t̂1 to its vertical fallback for nothing).
    Over the real obstacles (w > 0): ω̃ (N, W) by `weights` (unless om_given), decay
    (N, W) and v_real (N, 3) by `moving_velocity` (vel (1, W, 3)),
    rel = u0 − v_real, the lean rule's flip (N, K) (moving (1, W), lean: on); the eq. (20)
    terms of every column (`terms`, flow u0 (N, 3)); out (N, 3) = eq. (20) of the real
    obstacles on u0 (`apply_eq20`). Returns whether some normal was vertical."""
    n, k = gam.shape
    for i in range(n - 1):
        n_hat[i, w + i, 0] = 1.0
    for i in range(n):
        for j in range(k):
            flip[i, j] = False
    if w:
        if not om_given:
            weights(gam[:, :w], om)
        moving_velocity(gam[:, :w], om, vel, lam, decay, v_real)
        for i in range(n):
            for c in range(3):
                rel[i, c] = u0[i, c] - v_real[i, c]
        if lean:
            lean_flip(n_hat[:, :w], rel, moving, flip[:, :w])
    any_deg = terms(gam, n_hat, u0, neg_inv_rho, neg_inv_sigma, cos_t, sin_t, iifds, flip,
                    cap, m, t1, deg)
    if w:
        apply_eq20(rel, v_real, om, n_hat[:, :w], cap[:, :w], m[:, :w], out)
    return any_deg


@_kernel(inline="always")
def _saturate_row(x, y, z, v_max):
    """cooperation.saturate for one vector: scaled down to ‖v‖ ≤ v_max (direction kept)."""
    f = _min(v_max / _max(math.sqrt(x * x + y * y + z * z), 1e-12), 1.0)
    return x * f, y * f, z * f


@_kernel(lambda: _void(_ro(2), _F8, _rw(2)))
def saturate(v, v_max, out):  # pragma: no cover - compiled
    """cooperation.saturate per row: v, out (M, 3)."""
    for i in range(v.shape[0]):
        out[i, 0], out[i, 1], out[i, 2] = _saturate_row(v[i, 0], v[i, 1], v[i, 2], v_max)


@_kernel(lambda: _I8(_ro(2), _F8, _ro(2), _ro(1, _B1), _rw(2)))
def plan_tail(out, v_max, u0, alone, ubar):  # pragma: no cover - compiled
    """The batch rows' end (Planner._plan): ubar (N, 3) = saturate(out, v_max); a batched
    (alone) row that is not finite falls back to u0. Returns the number of those."""
    bad = 0
    for i in range(out.shape[0]):
        x, y, z = _saturate_row(out[i, 0], out[i, 1], out[i, 2], v_max)
        if alone[i] and not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            bad += 1
            x, y, z = u0[i, 0], u0[i, 1], u0[i, 2]
        ubar[i, 0], ubar[i, 1], ubar[i, 2] = x, y, z
    return bad


for _name in _NAMES:     # reached through __getattr__ (which compiles them) from here on
    del globals()[_name]
