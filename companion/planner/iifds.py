"""IIFDS (section 4.1, eqs. 16–20, Table 1): the modulation of an initial flow by obstacles.

Owns `modulate` (ū = M̄(u − v) + v), `weights` (normalised ω̃), `tangent_basis`
(t̂1, t̂2 of eqs. 16–17 for the unit normals of `gamma_normal`) and the planner's
departures near obstacles: `flyable` (flyable tangent, reversal, flyable speed),
`_escape` (leaving a virtual sphere) and `_keep_clear` (the spacing guard: the real
obstacles' stage may not add closing on an earlier UAV's sphere), applied by `modulate`
only when given limits. RK4 streamlines of the modulated field (section 6.2, tests):
`companion.planner.streamlines`. Pure; broadcast over any leading batch shape; no
Python loop over points or obstacles (the loops are the compiled kernels of
`companion.planner.kernels`, called with flattened rows).

Per obstacle w (n = ∇Γ_w, unit vectors throughout):
    t = cos θ t̂1 + sin θ t̂2,  t1 = [Γy, −Γx, 0],  t2 = n × t1 = [Γx Γz, Γy Γz, −(Γx²+Γy²)]
    M_w = I − n̂ n̂ᵀ / Γ^{1/ρ} + t̂ n̂ᵀ / Γ^{1/σ}          (eq. 20; "ifds": no t term)
with Γ clamped ≥ 1 (the UAV is never treated as inside), so Γ^{-1/ρ} ∈ (0, 1] never
overflows; only unit vectors are used, so huge ∇Γ never overflows either.
Decisions (docs/iifds.md): weights normalised to sum 1; the moving-obstacle velocity is
v = Σ ω̃_w exp(−(Γ_w − 1)/λ_m) v_w — the paper's exp(−Γ_w/λ_m) shifted by one so that the
factor is exactly 1 on the surface, which makes n·(ū − v_w) = 0 there (no penetration of
a moving obstacle), which the paper's form cannot guarantee for any finite λ_m; and the
lee-side rule: where Γ_w < 1 (only reached by a discrete step) an outward n̂·(u − v) is
left untouched by M_w, so an overshooting point leaves instead of sticking; and the lean
rule: for a moving real obstacle, t̂1 is reversed where the flow relative to it leans
along t̂1 (t̂1·(u − v) > 0). On the surface ū − v = (u − v)_tan + (−n̂·(u − v)) t̂, so with
eq. (16)'s fixed t̂1 and θ ≈ 0 a flow leaning one way and the push the other cancel and
ū → v: the UAV is carried along with the threat (docs/planner.md, team sizes). Static
obstacles and virtual spheres keep eq. (16) as written.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner import kernels as _k
from companion.planner.cooperation import VIRTUAL_PARK_M
from companion.planner.handover import Floor, approach_weights, floor_off
from companion.planner.limits import FlightLimits
from companion.planner.obstacles import ObstacleField, gamma_normal
from companion.planner.speed_keep import keep_speed, turn_cap_mps
from companion.planner.virtual_rules import NEAR_GAMMA, _escape, _keep_clear

__all__ = ["METHODS", "NEAR_GAMMA", "apply_eq20", "flyable", "keep_speed", "modulate",
           "tangent_basis", "turn_cap_mps", "weights"]

METHODS = ("iifds", "ifds")
_PARK_UP = np.array([0.0, 0.0, VIRTUAL_PARK_M])  # where `guard_only` spheres are parked
_EPS_G = _k.EPS_G  # added to Γ − 1 in the weights, see `weights`
_DEGENERATE = _k.DEGENERATE  # n̂x² + n̂y² below this: the normal is vertical, eq. 16 undefined
_NH_EPS = 1e-9  # ‖n̂_xy‖ below this: a (nearly) vertical normal has no inward heading
_NO_HEADING = np.zeros((1, 3))  # `flyable` without a heading (the kernel reads none)


def weights(gammas: ArrayLike) -> NDArray[np.float64]:
    """Normalised weights ω̃ (..., W) of Table 1 from Γ (..., W); they sum to 1.

    ω_w = Π_{i≠w} g_i / (g_i + g_w), g = max(Γ − 1, 0); a point on the surface of one
    obstacle (g_w = 0) gets ω̃_w = 1 (shared equally between surfaces it touches).
    """
    # g + ε (ε = 1e-300): g is 0 (on/inside) or ≥ ~1e-16 (Γ − 1 in float64), so ε only
    # resolves 0/0: two touched surfaces give each other 1/2, an obstacle not touched gets
    # ε/g_w ≈ 0 from a touched one. The diagonal i = w is not skipped: it is 1/2 in every
    # row, a common factor that cancels in ω/Σω.
    gam = np.asarray(gammas, dtype=np.float64)
    if gam.shape[-1] <= 1:
        return np.ones_like(gam)
    out = np.empty(gam.shape)
    if gam.size:
        _k.weights(gam.reshape(-1, gam.shape[-1]), out.reshape(-1, gam.shape[-1]))
    return out


def _horizontal_unit(
    n_hat: NDArray[np.float64], u: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(cx, cy), each like n̂[..., 0]: t̂1 = (cx, cy, 0) ∝ [n̂y, −n̂x, 0], or ∝ [u_y, −u_x, 0]
    (east if u is vertical too) where the normal is vertical; u broadcasts against n̂."""
    cx, cy, _ = _horizontal_unit_deg(n_hat, u)
    return cx, cy


def _horizontal_unit_deg(
    n_hat: NDArray[np.float64], u: NDArray[np.float64]
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_] | None]:
    """`_horizontal_unit` and the mask of vertical normals (None when there is none)."""
    nx, ny = n_hat[..., 0], n_hat[..., 1]
    h2 = nx * nx + ny * ny
    deg = h2 < _DEGENERATE
    if not deg.any():
        h = np.sqrt(h2)
        return ny / h, -nx / h, None
    h = np.sqrt(np.where(deg, 1.0, h2))
    cx, cy = ny / h, -nx / h
    ux, uy = u[..., 0], u[..., 1]
    uh = np.sqrt(ux * ux + uy * uy)
    ok = uh > 0.0
    uh = np.where(ok, uh, 1.0)
    fx = np.where(ok, uy / uh, 1.0)
    fy = np.where(ok, -ux / uh, 0.0)
    cx = np.where(deg, fx, cx)
    cy = np.where(deg, fy, cy)
    return cx, cy, deg


def tangent_basis(
    n_hat: ArrayLike, u: ArrayLike
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Orthonormal tangents (t̂1, t̂2), each (..., 3), for unit normals n̂ (..., 3) (e.g.
    (..., W, 3) from `gamma_normal`) and the flow u broadcastable to n̂ (e.g. (..., 1, 3)).

    t̂1 ∝ [Γy, −Γx, 0] (eq. 16), t̂2 = n̂ × t̂1 (= eq. 17 normalised). When the normal is
    vertical (straight above/below an obstacle) t̂1 is the horizontal unit vector ∝
    [u_y, −u_x, 0], orthogonal to u and n̂ (east if u is vertical too).
    """
    n = np.asarray(n_hat, dtype=np.float64)
    uu = np.asarray(u, dtype=np.float64)
    cx, cy = _horizontal_unit(n, uu)
    nx, ny, nz = n[..., 0], n[..., 1], n[..., 2]
    cx, cy = np.broadcast_arrays(cx, cy)
    t1 = np.stack([cx, cy, np.zeros_like(cx)], axis=-1)
    t2 = np.stack([-nz * cy, nz * cx, nx * cy - ny * cx], axis=-1)
    return t1, t2


def _check_positive(name: str, value: ArrayLike) -> NDArray[np.float64] | float:
    if isinstance(value, float | int):
        if not value > 0.0:
            raise ValueError(f"modulate: {name} must be > 0, got {value!r}")
        return float(value)
    arr = np.asarray(value, dtype=np.float64)
    if not (arr > 0.0).all():
        raise ValueError(f"modulate: {name} must be > 0 everywhere, got {value!r}")
    return arr


def _modulation_terms(
    gam: NDArray[np.float64],
    n_hat: NDArray[np.float64],
    u: NDArray[np.float64],
    rho: ArrayLike,
    sigma: ArrayLike,
    theta_rad: ArrayLike,
    method: str = "iifds",
    rel: NDArray[np.float64] | None = None,
    moving: NDArray[np.bool_] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The per-obstacle parts of eq. (20) that do not depend on the weights or on v.

    gam (..., W), n_hat (..., W, 3) from `gamma_normal`; u (..., 3) the flow (only used
    where a normal is vertical, for t̂1). Returns (cap (..., W), m (..., W, 3)) with
    m = Γ^{-1/ρ} n̂ − Γ^{-1/σ} t̂ ("ifds": Γ^{-1/ρ} n̂), Γ clamped ≥ 1, and cap = 0 where
    Γ < 1 (lee-side rule: min(n̂·(u − v), cap) lets an outward flow out), +inf elsewhere,
    so that M̄(u − v) = (u − v) − Σ_w ω̃_w min(n̂_w·(u − v), cap_w) m_w. For `modulate`
    and for callers (the planner) that apply one geometry to several flows.
    rel (..., 3) = u − v and moving (..., W): see `_terms_pre` (the lean rule).
    """
    def neg_inv(x: ArrayLike) -> NDArray[np.float64] | float:
        return -1.0 / x if isinstance(x, float | int) else -1.0 / np.asarray(x, np.float64)

    if isinstance(theta_rad, float | int):
        c, s = math.cos(theta_rad), math.sin(theta_rad)
    else:
        theta = np.asarray(theta_rad, dtype=np.float64)
        c, s = np.cos(theta), np.sin(theta)
    nis = neg_inv(sigma) if method == "iifds" else -1.0
    cap, m, _ = _terms_pre(gam, n_hat, u, neg_inv(rho), nis, c, s, method, rel, moving)
    return cap, m


def flyable(
    ubar: NDArray[np.float64], v: NDArray[np.float64] | float, gam: NDArray[np.float64],
    n_hat: NDArray[np.float64], gamma_limits_rad: tuple[float, float],
    heading_mps: NDArray[np.float64] | None = None, near_gamma: float = NEAR_GAMMA,
    v_min_mps: float = 0.0,
) -> NDArray[np.float64]:
    """ū (..., 3) of the real obstacles, bent where the eq. (3) filter would fly it inward.

    gam (..., W), n_hat (..., W, 3): Γ and n̂ of the real obstacles at the point; v (..., 3)
    or 0 their velocity term (ū − v is what eq. 20 made tangent); gamma_limits_rad
    (γ_min, γ_max); heading_mps (..., 3) the UAV's velocity now (None: no reversal rule).
    Acts only near the dominant obstacle — the one of least Γ, which is the one of largest
    ω̃ (`weights` is decreasing in Γ_w) — where its Γ < near_gamma and its normal has a
    horizontal part; elsewhere ū is returned unchanged (the same object when nothing
    needs it). **[decision]** (docs/planner.md, "Flyable tangent"):

    - *reversal*: a desired heading more than 90° off the current one whose shortest turn
      (the filter's way, an exact reversal turning clockwise) is toward the obstacle's
      side — a turn of up to 180° at ω_max that curves the path into it — is replaced by
      the current heading turned 90° to the outward side (same horizontal speed, same
      v_z): the filter then turns away from the obstacle.
    - *flyable tangent*: where ū climbs steeper than γ_max with n̂ pointing up (or dives
      below γ_min with n̂ pointing down), the filter would clip γ and keep ū's heading,
      which there points into the obstacle. Instead ū − v = w_n n̂ + a t̂1 + c t̂2
      (t̂1 ∝ [n̂y, −n̂x, 0], t̂2 = n̂ × t̂1, t̂2z = −‖n̂_xy‖) is rotated within the tangent
      plane, a² + c² kept and the sign of a kept (+ at a = 0), until the tangent part
      flies at the limiting γ: |c| ≤ √(a² + c²) sin γ_lim / ‖n̂_xy‖. n̂·(ū − v) is
      unchanged, so non-penetration (eq. 20 on the surface) still holds.
    - *flyable speed*: where ‖ū_xy‖ < v_min_mps (near stagnation in front of the
      obstacle) the filter would lift the horizontal speed to v_min along ū's heading,
      keeping v_z, which over a curved surface leaves the tangent plane (inward above a
      sphere's equator). Instead ū − v is scaled (k ≥ 1, so n̂·(ū − v) = 0 stays 0) until
      ‖ū_xy‖ = v_min.
    """
    w = gam.shape[-1]
    if w == 0:
        return ubar
    lead = ubar.shape[:-1]
    if not (gam.shape[:-1] == lead and n_hat.shape[:-1] == gam.shape):
        lead = np.broadcast_shapes(lead, gam.shape[:-1], n_hat.shape[:-2])

    def rows(x: ArrayLike, tail: tuple[int, ...]) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        if x.ndim == 0:                      # v = 0 (no moving obstacle)
            return np.full((out.size // 3,) + tail, float(x))
        return (x if x.shape == lead + tail else np.broadcast_to(x, lead + tail)).reshape(
            (-1,) + tail)

    lo, hi = gamma_limits_rad
    out = np.empty(lead + (3,))
    hd = _NO_HEADING if heading_mps is None else rows(heading_mps, (3,))
    if _k.flyable(rows(ubar, (3,)), rows(v, (3,)), rows(gam, (w,)), rows(n_hat, (w, 3)),
                  math.tan(lo), math.tan(hi), math.sin(lo), math.sin(hi), hd,
                  heading_mps is not None, float(near_gamma), float(v_min_mps), _NH_EPS,
                  out.reshape(-1, 3)):
        return out
    return ubar


def apply_eq20(rel: NDArray[np.float64], v: NDArray[np.float64] | float,
               omega: NDArray[np.float64], n_hat: NDArray[np.float64],
               cap: NDArray[np.float64], m: NDArray[np.float64]) -> NDArray[np.float64]:
    """Eq. (20) with the terms of `_terms_pre`: ū = (u − v) − Σ_w ω̃_w min(n̂_w·(u − v),
    cap_w) m_w + v, (..., 3), from rel (..., 3) = u − v, v (..., 3) or a scalar, ω̃ / cap
    (..., W), n̂ / m (..., W, 3) (`kernels.apply_eq20`; shared by `modulate`, `Planner`
    and the rollout)."""
    w = omega.shape[-1]
    lead = omega.shape[:-1]
    if (isinstance(v, np.ndarray) and rel.shape == v.shape and rel.shape[:-1] == lead
            and n_hat.shape == m.shape and m.shape[:-2] == lead and cap.shape == omega.shape):
        if omega.ndim == 2:            # the planner's rows: no copies, no broadcasting
            out = np.empty(rel.shape)
            _k.apply_eq20(rel, v, omega, n_hat, cap, m, out)
            return out
        if omega.ndim == 1:            # one row
            out = np.empty((1, 3))
            _k.apply_eq20(rel[None], v[None], omega[None], n_hat[None], cap[None], m[None],
                          out)
            return out[0]
    lead = np.broadcast_shapes(np.shape(rel)[:-1], np.shape(v)[:-1], lead,
                               n_hat.shape[:-2], cap.shape[:-1], m.shape[:-2])
    out = np.empty(lead + (3,))
    if out.size == 0:
        return out

    def rows(x: NDArray[np.float64] | float, tail: tuple[int, ...]) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        full = lead + tail
        if x.ndim == 0:                      # v = 0 (no moving obstacle)
            return np.full((out.size // 3,) + tail, float(x))
        return (x if x.shape == full else np.broadcast_to(x, full)).reshape((-1,) + tail)

    _k.apply_eq20(rows(rel, (3,)), rows(v, (3,)), rows(omega, (w,)), rows(n_hat, (w, 3)),
                  rows(cap, (w,)), rows(m, (w, 3)), out.reshape(-1, 3))
    return out


def _lean_flip(n_hat: NDArray[np.float64], rel: NDArray[np.float64],
               moving: NDArray[np.bool_]) -> NDArray[np.bool_]:
    """Where the lean rule reverses t̂1 (..., W): a moving obstacle and a flow relative to
    it, rel (..., 3) = u − v, leaning along t̂1 ∝ [n̂y, −n̂x, 0], i.e. n̂y rel_x − n̂x rel_y
    > 0 (never where the normal is vertical: t̂1 then comes from u, eq. 16 has none)."""
    w = n_hat.shape[-2]
    mv = np.asarray(moving, dtype=bool)
    lead = n_hat.shape[:-2]
    if not (rel.shape[:-1] == lead and mv.shape[:-1] in ((), lead)):
        lead = np.broadcast_shapes(lead, rel.shape[:-1], mv.shape[:-1])
    out = np.empty(lead + (w,), dtype=bool)
    if out.size == 0:
        return out
    nn = n_hat if n_hat.shape[:-2] == lead else np.broadcast_to(n_hat, lead + (w, 3))
    rr = rel if rel.shape[:-1] == lead else np.broadcast_to(rel, lead + (3,))
    mm = mv.reshape(1, w) if mv.ndim == 1 else np.broadcast_to(mv, lead + (w,)).reshape(-1, w)
    _k.lean_flip(nn.reshape(-1, w, 3), rr.reshape(-1, 3), mm, out.reshape(-1, w))
    return out


def moving_velocity(gam: NDArray[np.float64], omega: NDArray[np.float64],
                    vel_mps: NDArray[np.float64], moving_decay: float
                    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """(decay (..., W) = exp(−(Γ − 1)/λ_m), v (..., 3) = Σ_w ω̃_w decay_w v_w): the moving
    obstacles' term of eq. (20) (module docstring), from Γ / ω̃ (..., W) and the
    obstacles' velocities (W, 3) or (..., W, 3) (`kernels.moving_velocity`)."""
    w = gam.shape[-1]
    lead = gam.shape[:-1]
    if not (omega.shape == gam.shape and (vel_mps.ndim == 2 or vel_mps.shape[:-2] == lead)):
        lead = np.broadcast_shapes(lead, omega.shape[:-1], vel_mps.shape[:-2])
    decay = np.empty(lead + (w,))
    v = np.empty(lead + (3,))
    if decay.size == 0:
        v[...] = 0.0
        return decay, v
    g = gam if gam.shape[:-1] == lead else np.broadcast_to(gam, lead + (w,))
    om = omega if omega.shape[:-1] == lead else np.broadcast_to(omega, lead + (w,))
    vv = vel_mps[None] if vel_mps.ndim == 2 else np.broadcast_to(
        vel_mps, lead + (w, 3)).reshape(-1, w, 3)
    _k.moving_velocity(g.reshape(-1, w), om.reshape(-1, w), vv, float(moving_decay),
                       decay.reshape(-1, w), v.reshape(-1, 3))
    return decay, v



def _terms_pre(
    gam: NDArray[np.float64], n_hat: NDArray[np.float64], u: NDArray[np.float64],
    neg_inv_rho: NDArray[np.float64] | float, neg_inv_sigma: NDArray[np.float64] | float,
    c: NDArray[np.float64] | float, s: NDArray[np.float64] | float, method: str,
    rel: NDArray[np.float64] | None = None, moving: NDArray[np.bool_] | None = None,
    flip: NDArray[np.bool_] | None = None, t1_out: NDArray[np.float64] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_] | None]:
    """`_modulation_terms` from −1/ρ, −1/σ, cos θ, sin θ (precomputed by a caller that
    reuses them); also returns where t̂1 came from u (vertical normal), or None.

    Lean rule (moving obstacles, `_lean_flip`): where `moving` (..., W) is true and the
    flow relative to the obstacles, rel (..., 3) = u − v, leans along t̂1 (t̂1·rel > 0),
    t̂1 is reversed (t̂2 kept), so that the push −(n̂·rel) Γ^{-1/σ} t̂ adds to the flow's
    own sideways part instead of cancelling it (module docstring). Or `flip`
    (..., W' ≤ W): `_lean_flip` already computed for the first W' columns (the planner);
    t1_out (..., W', 2), if given, receives the t̂1 part of m there (m[..., :2] holds its
    negative), so that a caller can reverse t̂1 later by adding 2 t1_out."""
    # the loops are `kernels.terms`: Γ clamped ≥ 1 (Γ^{-1/ρ} ∈ (0, 1], never overflows),
    # t̂ = cos θ t̂1 + sin θ t̂2, t̂1 = (cx, cy, 0), t̂2 = n̂ × t̂1, scaled by Γ^{-1/σ}
    shape = gam.shape
    if not (n_hat.shape[:-1] == shape and u.shape[:-1] == shape[:-1] and all(
            isinstance(x, np.ndarray) and x.shape == shape
            for x in (neg_inv_rho, neg_inv_sigma, c, s))):
        shape = np.broadcast_shapes(shape, np.shape(neg_inv_rho), np.shape(neg_inv_sigma),
                                    np.shape(c), np.shape(s), u.shape[:-1] + (1,))
    kk = shape[-1] if shape else 0
    cap = np.empty(shape)
    m = np.empty(shape + (3,))
    if gam.size == 0:
        return cap, m, None
    rows = (-1, kk)

    def flat(x: NDArray[np.float64] | float) -> NDArray[np.float64]:
        x = np.asarray(x, dtype=np.float64)
        return (x if x.shape == shape else np.broadcast_to(x, shape)).reshape(rows)

    iifds = method == "iifds"
    fl = np.zeros(shape, dtype=bool)
    if flip is not None:
        fl[..., : flip.shape[-1]] = flip
    elif iifds and moving is not None and rel is not None and np.any(moving):
        fl[:] = _lean_flip(n_hat, rel, moving)
    t1 = np.empty(shape + (2,))
    deg = np.empty(shape, dtype=bool)
    uu = u if u.shape[:-1] == shape[:-1] else np.broadcast_to(u, shape[:-1] + (3,))
    nn = n_hat if n_hat.shape[:-1] == shape else np.broadcast_to(n_hat, shape + (3,))
    any_deg = _k.terms(flat(gam), nn.reshape(rows + (3,)), uu.reshape(-1, 3),
                       flat(neg_inv_rho), flat(neg_inv_sigma), flat(c), flat(s), iifds,
                       fl.reshape(rows), cap.reshape(rows), m.reshape(rows + (3,)),
                       t1.reshape(rows + (2,)), deg.reshape(rows))
    if not iifds:
        return cap, m, None
    if t1_out is not None:
        t1_out[...] = t1[..., : t1_out.shape[-2], :]
    return cap, m, (deg if any_deg else None)


def modulate(
    points_m: ArrayLike,
    u_mps: ArrayLike,
    field: ObstacleField,
    rho: ArrayLike,
    sigma: ArrayLike,
    theta_rad: ArrayLike,
    method: str = "iifds",
    moving_decay: float = 10.0,
    limits: FlightLimits | None = None,
    heading_mps: ArrayLike | None = None,
    speed_band: float | None = None,
    turn_cap: bool = False,
    guard_only: ArrayLike | None = None,
    approach_floor: Floor = 1.0,
) -> NDArray[np.float64]:
    """The disturbed flow ū (..., 3) = M̄(u − v) + v at `points_m` (..., 3) for flow u (..., 3).

    rho, sigma, theta_rad: scalars or arrays broadcastable to (..., W) (per obstacle, per
    batch row). method "iifds" or "ifds" (tangential term off). moving_decay = λ_m > 0.
    W = 0 returns u unchanged (broadcast to the points' shape). `limits` (eq. 3) given, as
    `Planner` does: the real obstacles' result is passed through `flyable` (heading_mps
    (..., 3), the UAV's velocity now, for its reversal rule), and inside a virtual sphere
    the flow leaves it (`_escape`); None (the default): eq. (20) alone. speed_band (with
    limits; PlannerParams.speed_keep_band): the real obstacles' result then goes through
    `keep_speed` against the flow they were given (turn_cap: bounded by `turn_cap_mps`);
    None (the default): not. guard_only (with limits; bool (..., V) over the field's V
    virtual spheres in field order): spheres that only the spacing guard reads — the
    first stage sees them parked VIRTUAL_PARK_M above the point (`cooperation.deflects`).
    approach_floor (PlannerParams.approach_floor): the real obstacles' weights are
    `handover.approach_weights` on u (1, the default: Table 1's; an array of the batch
    shape: one f per row); virtual spheres keep Table 1's.

    **[decision]** A field with both virtual obstacles (`field.virtual`, the earlier UAVs'
    spheres of section 4.2.1) and real ones is applied in two stages: the virtual ones
    modulate u first, weighted among themselves, and the real ones then modulate that
    result, weighted among themselves. The last modulation makes n̂·(ū − v) = 0 on its
    surfaces whatever its input, so a real threat is never entered for another UAV's sake
    (in one combined sum a UAV inside a virtual sphere gives it ω̃ = 1 and the real threat
    next to it ω̃ ≈ 0).
    """
    virt = np.asarray(field.virtual, dtype=bool)     # always (W,) after construction
    if virt.any() and not virt.all():
        r, s, t = (np.asarray(x, dtype=np.float64) for x in (rho, sigma, theta_rad))
        vi, ri = np.flatnonzero(virt), np.flatnonzero(~virt)

        def part(x: NDArray[np.float64], idx: NDArray[np.intp]) -> NDArray[np.float64]:
            return np.broadcast_to(x, x.shape[:-1] + (field.size,))[..., idx] if x.ndim else x

        fv, fr = field.select(vi), field.select(ri)
        fm = fv
        if guard_only is not None and limits is not None and np.any(guard_only):
            g = np.asarray(guard_only, dtype=bool)[..., None]
            top = np.asarray(points_m, dtype=np.float64)[..., None, :] + _PARK_UP
            fm = fv.moved(np.where(g, top, fv.center_m),
                          np.broadcast_to(fv.velocity_mps, g.shape[:-1] + (3,)))
        first = modulate(points_m, u_mps, fm, part(r, vi), part(s, vi),
                         part(t, vi), method, moving_decay, limits)
        out = modulate(points_m, first, fr, part(r, ri), part(s, ri),
                       part(t, ri), method, moving_decay, limits, heading_mps, speed_band,
                       turn_cap, approach_floor=approach_floor)
        if limits is None:
            return out
        # the spacing guard (`_keep_clear`): the same Γ, n̂, ω̃ and Γ^{-1/ρ} as the stages
        p = np.asarray(points_m, dtype=np.float64)
        gv, nv = gamma_normal(fv, p)
        coef = weights(gv) * np.power(np.maximum(gv, 1.0), -1.0 / part(r, vi))
        gr, nr = gamma_normal(fr, p)
        return _keep_clear(out, first, nv, coef, gr, nr)
    if method not in METHODS:
        raise ValueError(f"modulate: method must be one of {METHODS}, got {method!r}")
    if not moving_decay > 0.0:
        raise ValueError(f"modulate: moving_decay (λ_m) must be > 0, got {moving_decay!r}")
    p = np.asarray(points_m, dtype=np.float64)
    u = np.asarray(u_mps, dtype=np.float64)
    if u.shape[-1:] != (3,):
        raise ValueError(f"modulate: u_mps must have shape (..., 3), got {u.shape}")
    if field.size == 0:
        return np.array(np.broadcast_to(u, np.broadcast_shapes(p.shape, u.shape)))
    rho = _check_positive("rho", rho)
    if method == "iifds":
        sigma = _check_positive("sigma", sigma)
    gam, n_hat = gamma_normal(field, p)  # (..., W), (..., W, 3)
    omega = (weights(gam) if virt.any() or floor_off(approach_floor) else approach_weights(
        gam, n_hat, u[..., None, :] - field.velocity_mps, approach_floor))
    # v = Σ ω̃ exp(−(Γ−1)/λ_m) v_w  (the paper's exp(−Γ/λ_m) shifted, see module doc)
    v: NDArray[np.float64] | float
    if field.velocity_mps.any():
        v = moving_velocity(gam, omega, field.velocity_mps, moving_decay)[1]
        rel = u - v  # (..., 3)
    else:
        v, rel = 0.0, u
    moving = None if virt.any() else np.abs(field.velocity_mps).sum(axis=-1) > 0.0
    cap, m = _modulation_terms(gam, n_hat, u, rho, sigma, theta_rad, method, rel, moving)
    # inside a model (Γ < 1, a discrete step overshot) an outward flow is let out instead of
    # being made tangent: otherwise a point that lands inside on the lee side is held at
    # the rear stagnation point for ever (docs/iifds.md, "lee-side rule")
    # Σ ω M_w (u − v) = (u − v) − Σ ω min(n̂·(u−v), cap) [Γ^{-1/ρ} n̂ − Γ^{-1/σ} t̂]
    out = apply_eq20(rel, v, omega, n_hat, cap, m)
    if limits is not None:
        if virt.any():
            out = _escape(out, gam, n_hat, omega, field.velocity_mps,
                          limits.v_max_mps - limits.v_min_mps)
        else:
            hd = None if heading_mps is None else np.asarray(heading_mps, dtype=np.float64)
            out = flyable(out, v, gam, n_hat, (limits.gamma_min_rad, limits.gamma_max_rad),
                          hd, v_min_mps=limits.v_min_mps)
            if speed_band is not None:
                cap = None if not turn_cap or hd is None else turn_cap_mps(
                    p, field.center_m, gam, n_hat, field.exponents, hd,
                    limits.omega_max_rad_s)
                out = keep_speed(out, v, u, speed_band, cap)
    return out
