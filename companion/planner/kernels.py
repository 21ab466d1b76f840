"""Compiled kernels of the planner's hot formulas (numba, `@njit(cache=True)`).

Owns the per-obstacle loops behind: Γ and n̂ of eq. (5) (`gamma_normal`, for
`obstacles`), Table 1's normalised weights (`weights`, for `iifds.weights`), the
per-obstacle eq. (20) terms (`terms`, for `iifds._terms_pre`), eq. (20) applied with
those terms (`apply_eq20`), the moving obstacles' velocity term (`moving_velocity`), the
lean rule's test (`lean_flip`) and `iifds.flyable` (`flyable`); `kernels_team` holds the
team-level ones (guidance, the eq. (3) filter, cluster weights, the planner's batch of
rows). Each is the ONE implementation of its formula: the numpy modules call these (the
planner step and the rolling rollout alike) and keep only argument handling and
broadcasting.

Why numba: a planner step for 3 UAVs × 3 obstacles was ≈ 450 numpy calls on 3- to
27-element arrays, each ≈ 0.5 µs of call overhead (docs/planner.md, Speed); a kernel is
one call with explicit loops. No fastmath (IEEE semantics, NaN/inf propagate as in the
numpy version: comparisons are written so that a NaN operand passes through); results
agree with the numpy versions to rounding (libm vs numpy's SIMD exp/log/atan2, the
order of a few sums), which tests/planner/test_frozen_outputs.py bounds at rtol 1e-12.
Pure: no clock, no I/O. `cache=True` keeps the machine code next to this file (or in
numba's user cache dir when the package directory is read-only).

Arrays are 2-D / 3-D float64 with the batch flattened to the first axis by the callers;
outputs are written into arrays the callers allocate.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from companion.planner.kernel_build import lazy, registrar

# compiled — or loaded from numba's cache — on first use, not at import (kernel_build)
_PENDING: list[tuple[str, object, object, dict[str, object]]] = []
_NAMES: set[str] = set()
_LOADED = False
_kernel = registrar(_PENDING, _NAMES)
# the signature helpers, bound when the kernels are compiled
_F8: Any = None
_B1: Any = None
_I8: Any = None
_ro: Any = None
_rw: Any = None
_void: Any = None
_load, __getattr__ = lazy(globals(), _PENDING, _NAMES)


# obstacles.py's constants (the same values; obstacles imports them from here)
GAMMA_MAX = 1e300
LOG_TERM_MAX = math.log(GAMMA_MAX / 3.0)
TINY = 1e-300
EPS_G = 1e-300          # iifds.weights' ε
DEGENERATE = 1e-200     # iifds: n̂x² + n̂y² below this, the normal is vertical
HEADING_EPS_MPS = 1e-6  # limits: below this horizontal speed, no heading
R_EPS_M = 1e-6          # lgvf: below this horizontal distance, ê_r from the heading
TWO_PI = 2.0 * math.pi


@_kernel(inline="always")
def _min(x: float, c: float) -> float:
    """np.minimum(x, c) for floats (a NaN x passes through)."""
    return c if x > c else x


@_kernel(inline="always")
def _max(x: float, c: float) -> float:
    """np.maximum(x, c) for floats (a NaN x passes through)."""
    return c if x < c else x


@_kernel(inline="always")
def _sign(x: float) -> float:
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return x          # ±0 and NaN as np.sign


@_kernel(inline="always")
def _mod2pi(x: float) -> float:
    """np.mod(x, 2π): Python's float % (fmod, then the divisor's sign), as npy_divmod."""
    return x % TWO_PI


@_kernel(inline="always")
def _axis(d, a, two_p, two_p_m1, grad_log_scale):
    """One axis of eq. (5) at offset d: (term |d/a|^{2p} capped, log of the gradient
    component's magnitude, sign of d)."""
    lr = math.log(_max(abs(d) / a, TINY))
    return (math.exp(_min(two_p * lr, LOG_TERM_MAX)), grad_log_scale + two_p_m1 * lr,
            _sign(d))


@_kernel(lambda: _void(_ro(2), _ro(3), _ro(2), _ro(2), _ro(2), _ro(2), _ro(1, _B1), _rw(2), _rw(3)))
def gamma_normal(points, centers, axes, two_p, two_p_m1, grad_log_scale, half_space,
                 gam, n_hat):  # pragma: no cover - compiled
    """Γ (M, W) and n̂ (M, W, 3) of eq. (5) at points (M, 3) for the models (W, ·) placed
    at centers (C, W, 3), C = 1 (shared) or M (per point). Log-space powers, each term
    capped at GAMMA_MAX/3; the cone's z term one-sided (half_space: 0 below the centre);
    n̂ normalised in log space (exact direction for any |∇Γ|), 0 at the centre."""
    m_pts = points.shape[0]
    w_n = axes.shape[0]
    per_point = centers.shape[0] != 1
    for i in range(m_pts):
        ci = i if per_point else 0
        for w in range(w_n):
            dz = points[i, 2] - centers[ci, w, 2]
            t0, l0, s0 = _axis(points[i, 0] - centers[ci, w, 0], axes[w, 0], two_p[w, 0],
                               two_p_m1[w, 0], grad_log_scale[w, 0])
            t1, l1, s1 = _axis(points[i, 1] - centers[ci, w, 1], axes[w, 1], two_p[w, 1],
                               two_p_m1[w, 1], grad_log_scale[w, 1])
            t2, l2, s2 = _axis(dz, axes[w, 2], two_p[w, 2], two_p_m1[w, 2],
                               grad_log_scale[w, 2])
            if half_space[w] and dz < 0.0:
                t2 = t2 * 0.0
                l2 = -np.inf
            gam[i, w] = t0 + t1 + t2
            mx = l0
            if l1 > mx:
                mx = l1
            if l2 > mx:
                mx = l2
            c0 = math.exp(l0 - mx) * s0
            c1 = math.exp(l1 - mx) * s1
            c2 = math.exp(l2 - mx) * s2
            nrm = _max(math.sqrt(c0 * c0 + c1 * c1 + c2 * c2), 1e-300)
            n_hat[i, w, 0] = c0 / nrm
            n_hat[i, w, 1] = c1 / nrm
            n_hat[i, w, 2] = c2 / nrm


@_kernel()
def _block_sum(a, lo, n):  # pragma: no cover - compiled
    """numpy's pairwise summation of a[lo:lo + n] for n ≤ 128 (one block: 8 accumulators)."""
    if n < 8:
        res = 0.0
        for i in range(n):
            res += a[lo + i]
        return res
    r0, r1, r2, r3 = a[lo], a[lo + 1], a[lo + 2], a[lo + 3]
    r4, r5, r6, r7 = a[lo + 4], a[lo + 5], a[lo + 6], a[lo + 7]
    i = 8
    while i < n - (n % 8):
        r0 += a[lo + i]
        r1 += a[lo + i + 1]
        r2 += a[lo + i + 2]
        r3 += a[lo + i + 3]
        r4 += a[lo + i + 4]
        r5 += a[lo + i + 5]
        r6 += a[lo + i + 6]
        r7 += a[lo + i + 7]
        i += 8
    res = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while i < n:
        res += a[lo + i]
        i += 1
    return res


@_kernel()
def _sum(a, n):  # pragma: no cover - compiled
    """Σ a[:n] in np.sum's order for n ≤ 128; beyond, 128-term blocks left to right
    (numpy splits recursively there: the same terms, another rounding order; a recursive
    kernel is avoided because numba's cache does not support it)."""
    if n <= 128:
        return _block_sum(a, 0, n)
    res = 0.0
    lo = 0
    while lo < n:
        k = min(128, n - lo)
        res += _block_sum(a, lo, k)
        lo += k
    return res


@_kernel(lambda: _void(_ro(2), _rw(2)))
def weights(gam, out):  # pragma: no cover - compiled
    """Table 1's normalised weights (M, W) from Γ (M, W) (iifds.weights):
    ω_w = Π_i g_i / (g_i + g_w), g = max(Γ − 1, 0) + ε, ω̃ = ω / Σ ω."""
    m_pts, w_n = gam.shape
    g = np.empty(w_n)
    om = np.empty(w_n)
    for i in range(m_pts):
        if w_n <= 1:
            for w in range(w_n):
                out[i, w] = 1.0
            continue
        for w in range(w_n):
            g[w] = _max(gam[i, w] - 1.0, 0.0) + EPS_G
        for w in range(w_n):
            p = 1.0
            gw = g[w]
            for j in range(w_n):
                p *= g[j] / (g[j] + gw)
            om[w] = p
        tot = _sum(om, w_n)
        for w in range(w_n):
            out[i, w] = om[w] / tot


@_kernel(lambda: _B1(_ro(2), _ro(3), _ro(2), _ro(2), _ro(2), _ro(2), _ro(2), _B1, _ro(2, _B1),
                     _rw(2), _rw(3),
             _rw(3), _rw(2, _B1)))
def terms(gam, n_hat, u, neg_inv_rho, neg_inv_sigma, cos_t, sin_t, iifds, flip,
          cap, m, t1, deg):  # pragma: no cover - compiled
    """The eq. (20) terms per obstacle (iifds._terms_pre): cap (M, K) = 0 where Γ < 1
    else +inf; m (M, K, 3) = Γ^{-1/ρ} n̂ − Γ^{-1/σ} t̂ (iifds) or Γ^{-1/ρ} n̂ (ifds), Γ
    clamped ≥ 1, t̂ = cos θ t̂1 + sin θ t̂2, t̂1 = (cx, cy, 0) ∝ [n̂y, −n̂x, 0] (∝ [u_y,
    −u_x, 0], east if u is vertical too, where the normal is vertical: deg (M, K)),
    t̂1 reversed where flip (M, K); t1 (M, K, 2) the t̂1 part cos θ Γ^{-1/σ} (cx, cy) (with
    the flip). u (M, 3); the settings (M, K). Returns whether any normal was vertical."""
    m_pts, k_n = gam.shape
    any_deg = False
    for i in range(m_pts):
        for k in range(k_n):
            g = gam[i, k]
            g1 = _max(g, 1.0)
            cap[i, k] = 0.0 if g < 1.0 else np.inf
            pr = g1 ** neg_inv_rho[i, k]
            nx, ny, nz = n_hat[i, k, 0], n_hat[i, k, 1], n_hat[i, k, 2]
            mx, my, mz = nx * pr, ny * pr, nz * pr
            if not iifds:
                m[i, k, 0], m[i, k, 1], m[i, k, 2] = mx, my, mz
                deg[i, k] = False
                continue
            h2 = nx * nx + ny * ny
            if h2 < DEGENERATE:
                deg[i, k] = True
                any_deg = True
                ux, uy = u[i, 0], u[i, 1]
                uh = math.sqrt(ux * ux + uy * uy)
                if uh > 0.0:
                    cx, cy = uy / uh, -ux / uh
                else:
                    cx, cy = 1.0, 0.0
            else:
                deg[i, k] = False
                h = math.sqrt(h2)
                cx, cy = ny / h, -nx / h
            ps = g1 ** neg_inv_sigma[i, k]
            cps = cos_t[i, k] * ps
            sps = sin_t[i, k] * ps
            if flip[i, k]:
                cps = -cps
            t1[i, k, 0] = cps * cx
            t1[i, k, 1] = cps * cy
            snz = sps * nz
            m[i, k, 0] = mx - (cps * cx - snz * cy)
            m[i, k, 1] = my - (cps * cy + snz * cx)
            m[i, k, 2] = mz - sps * (nx * cy - ny * cx)
    return any_deg


@_kernel(inline="always")
def _eq20_sum(r0, r1, r2, om, n_hat, cap, m):
    """Σ_w ω̃_w min(n̂_w·rel, cap_w) m_w for one row (om / cap (W,), n_hat / m (W, 3))."""
    s0 = 0.0
    s1 = 0.0
    s2 = 0.0
    for w in range(om.shape[0]):
        nr = _min(n_hat[w, 0] * r0 + n_hat[w, 1] * r1 + n_hat[w, 2] * r2, cap[w])
        f = om[w] * nr
        s0 += f * m[w, 0]
        s1 += f * m[w, 1]
        s2 += f * m[w, 2]
    return s0, s1, s2


@_kernel(lambda: _void(_ro(2), _ro(2), _ro(2), _ro(3), _ro(2), _ro(3), _rw(2)))
def apply_eq20(rel, v, om, n_hat, cap, m, out):  # pragma: no cover - compiled
    """ū = (u − v) − Σ_w ω̃_w min(n̂_w·(u − v), cap_w) m_w + v per row: rel (M, 3) = u − v,
    v (M, 3), om / cap (M, W), n_hat / m (M, W, 3); out (M, 3)."""
    for i in range(rel.shape[0]):
        r0, r1, r2 = rel[i, 0], rel[i, 1], rel[i, 2]
        s0, s1, s2 = _eq20_sum(r0, r1, r2, om[i], n_hat[i], cap[i], m[i])
        out[i, 0] = r0 - s0 + v[i, 0]
        out[i, 1] = r1 - s1 + v[i, 1]
        out[i, 2] = r2 - s2 + v[i, 2]


@_kernel(inline="always")
def _decay(g: float, lam: float) -> float:
    """The moving-obstacle factor exp(−(Γ − 1)/λ_m), Γ clamped ≥ 1 (iifds docstring)."""
    return math.exp((1.0 - _max(g, 1.0)) / lam)


@_kernel(lambda: _void(_ro(2), _ro(2), _ro(3), _F8, _rw(2), _rw(2)))
def moving_velocity(gam, om, vel, lam, decay, v):  # pragma: no cover - compiled
    """The obstacles' velocity term of eq. (20) per row: decay (M, W) = exp(−(Γ − 1)/λ_m)
    (Γ clamped ≥ 1) and v (M, 3) = Σ_w ω̃_w decay_w v_w, from gam / om (M, W) and vel
    (C, W, 3), C = 1 (shared) or M (per row)."""
    m_pts, w_n = gam.shape
    per_row = vel.shape[0] != 1
    for i in range(m_pts):
        ci = i if per_row else 0
        s0 = 0.0
        s1 = 0.0
        s2 = 0.0
        for j in range(w_n):
            d = _decay(gam[i, j], lam)
            decay[i, j] = d
            f = om[i, j] * d
            s0 += f * vel[ci, j, 0]
            s1 += f * vel[ci, j, 1]
            s2 += f * vel[ci, j, 2]
        v[i, 0], v[i, 1], v[i, 2] = s0, s1, s2


@_kernel(lambda: _void(_ro(3), _ro(2), _ro(2, _B1), _rw(2, _B1)))
def lean_flip(n_hat, rel, moving, out):  # pragma: no cover - compiled
    """The lean rule's test (iifds._lean_flip) per row: out (M, W) = moving and t̂1·rel > 0,
    i.e. n̂y rel_x − n̂x rel_y > 0, from n_hat (M, W, 3), rel (M, 3) = u − v and moving
    (C, W), C = 1 (shared) or M."""
    m_pts, w_n = out.shape
    per_row = moving.shape[0] != 1
    for i in range(m_pts):
        ci = i if per_row else 0
        r0, r1 = rel[i, 0], rel[i, 1]
        for j in range(w_n):
            out[i, j] = moving[ci, j] and n_hat[i, j, 1] * r0 - n_hat[i, j, 0] * r1 > 0.0


@_kernel(lambda: _B1(_ro(2), _ro(2), _ro(2), _ro(3), _F8, _F8, _F8, _F8, _ro(2), _B1, _F8, _F8, _F8,
          _rw(2)))
def flyable(ubar, v, gam, n_hat, tan_lo, tan_hi, sin_lo, sin_hi, heading, has_heading,
            near_gamma, v_min, nh_eps, out):  # pragma: no cover - compiled
    """iifds.flyable per row (its docstring has the rules): ubar / v / heading (M, 3), gam
    (M, W), n_hat (M, W, 3) of the real obstacles, W ≥ 1. Near the dominant obstacle
    (least Γ, < near_gamma, ‖n̂_xy‖ > nh_eps): the reversal (has_heading), the flyable
    tangent, then the flyable speed — which, as the numpy version did, re-forms every
    row as v + k (ū − v) (k = 1 off the slow rows) once some row needs it. Writes out and
    returns True, or returns False when nothing needs it (out not written)."""
    m_pts, w_n = gam.shape
    kmin = np.empty(m_pts, dtype=np.int64)
    near = np.empty(m_pts, dtype=np.bool_)
    any_near = False
    for i in range(m_pts):
        k = 0
        best = gam[i, 0]
        if best == best:                     # np.argmin: the first least (or first NaN)
            for j in range(1, w_n):
                g = gam[i, j]
                if g != g:
                    k = j
                    best = g
                    break
                if g < best:
                    k = j
                    best = g
        kmin[i] = k
        near[i] = best < near_gamma
        any_near = any_near or near[i]
    if not any_near:
        return False
    up = np.empty(m_pts, dtype=np.bool_)
    down = np.empty(m_pts, dtype=np.bool_)
    slow = np.empty(m_pts, dtype=np.bool_)
    back = np.empty(m_pts, dtype=np.bool_)
    uh_all = np.empty(m_pts)
    act = False
    for i in range(m_pts):
        ux, uy, uz = ubar[i, 0], ubar[i, 1], ubar[i, 2]
        uh = math.sqrt(ux * ux + uy * uy)
        uh_all[i] = uh
        up[i] = uz > tan_hi * uh
        down[i] = uz < tan_lo * uh
        slow[i] = uh < v_min
        back[i] = has_heading and heading[i, 0] * ux + heading[i, 1] * uy < 0.0
        act = act or ((up[i] or down[i] or back[i] or slow[i]) and near[i])
    if not act:
        return False
    any_slow = False
    for i in range(m_pts):
        k = kmin[i]
        nx, ny, nz = n_hat[i, k, 0], n_hat[i, k, 1], n_hat[i, k, 2]
        nh = math.sqrt(nx ** 2 + ny ** 2)
        nr = near[i] and nh > nh_eps
        o0, o1, o2 = ubar[i, 0], ubar[i, 1], ubar[i, 2]
        if back[i] and nr:                   # the reversal
            hx, hy = heading[i, 0], heading[i, 1]
            s_out = hx * ny - hy * nx
            s_turn = hx * o1 - hy * o0
            if s_out != 0.0 and (s_turn > 0.0) != (s_out > 0.0):
                hn = math.sqrt(hx * hx + hy * hy)
                f = (1.0 if s_out > 0.0 else -1.0) * uh_all[i] / (hn if hn > 0.0 else np.inf)
                o0, o1 = -f * hy, f * hx
        if ((up[i] and nz > 0.0) or (down[i] and nz < 0.0)) and nr:   # the tangent
            sin_lim = sin_hi if up[i] else -sin_lo
            w0, w1, w2 = o0 - v[i, 0], o1 - v[i, 1], o2 - v[i, 2]
            nh1 = nh if nh > nh_eps else 1.0
            t1x, t1y = ny / nh1, -nx / nh1
            t2x, t2y, t2z = nz * nx / nh1, nz * ny / nh1, -nh
            a = t1x * w0 + t1y * w1
            c = t2x * w0 + t2y * w1 + t2z * w2
            s = math.sqrt(a * a + c * c)
            c_new = _sign(c) * _min(abs(c), s * sin_lim / nh1)
            a_new = (1.0 if a >= 0.0 else -1.0) * math.sqrt(_max(s * s - c_new * c_new, 0.0))
            da, dc = a_new - a, c_new - c
            o0 = o0 + (da * t1x + dc * t2x)
            o1 = o1 + (da * t1y + dc * t2y)
            o2 = o2 + dc * t2z
        out[i, 0], out[i, 1], out[i, 2] = o0, o1, o2
        slow[i] = slow[i] and nr
        any_slow = any_slow or slow[i]
    if any_slow:                             # the flyable speed
        for i in range(m_pts):
            v0, v1, v2 = v[i, 0], v[i, 1], v[i, 2]
            w0, w1, w2 = out[i, 0] - v0, out[i, 1] - v1, out[i, 2] - v2
            kk = 1.0
            a = w0 ** 2 + w1 ** 2
            if slow[i] and a > 1e-12:
                b = v0 * w0 + v1 * w1
                c = v0 ** 2 + v1 ** 2 - v_min * v_min
                kr = (math.sqrt(_max(b * b - a * c, 0.0)) - b) / a
                if kr > 1.0:
                    kk = kr
            out[i, 0], out[i, 1], out[i, 2] = v0 + kk * w0, v1 + kk * w1, v2 + kk * w2
    return True


for _name in _NAMES:     # reached through __getattr__ (which compiles them) from here on
    del globals()[_name]
