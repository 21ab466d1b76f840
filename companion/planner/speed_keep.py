"""The speed-keeping modulation (an option, `PlannerParams.speed_keep_band`, off by
default): the real obstacles' IIFDS field rescaled to the commanded horizontal speed.

Owns `keep_speed` (ū − v scaled so that ‖ū_xy‖ stays within a band of the command's)
and `turn_cap_mps` (its optional bound: the speed at which the UAV can still turn
parallel to the nearest surface at ω_max). Applied by `iifds.modulate(...,
speed_band=…)` (the rollout) and by `Planner`; docs/iifds.md, docs/rolling.md
"Speed-keeping modulation (fourth round)". Pure numpy, broadcast over any batch shape.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

__all__ = ["keep_speed", "turn_cap_mps"]


def keep_speed(ubar: NDArray[np.float64], v: NDArray[np.float64] | float,
               u: NDArray[np.float64], band: float = 0.0,
               cap_mps: NDArray[np.float64] | None = None) -> NDArray[np.float64]:
    """ū (..., 3) with ū − v rescaled so that ‖ū_xy‖ lies within `band` of ‖u_xy‖ (and,
    given cap_mps (...), not above max(cap_mps, eq. 20's ‖ū_xy‖): `turn_cap_mps`).

    **[decision, option]** (docs/iifds.md; docs/rolling.md "Speed-keeping modulation"):
    u (..., 3) is the flow the obstacles were given, ū their field, v (..., 3) or 0 their
    velocity term. Eq. (20) slows the flow near a surface, which eq. (3) then lifts to
    v_min along ū's heading; here, at every point, ū = v + k (ū − v), k > 0 such that
    ‖ū_xy‖ = clip(‖ū_xy‖, (1 − band) ‖u_xy‖, (1 + band) ‖u_xy‖): n̂·(ū − v) = 0 stays 0
    (static and moving surfaces), a static field's direction is kept. Unchanged where no
    such k exists (‖ū_xy − v_xy‖ ≤ 1 mm/s, or ‖v_xy‖ ≥ the wanted speed)."""
    if not (band >= 0.0 and math.isfinite(band)):
        raise ValueError(f"keep_speed: band must be a finite number ≥ 0, got {band!r}")
    vv = np.broadcast_to(np.asarray(v, dtype=np.float64), ubar.shape)
    w = ubar - vv
    s_ref = np.sqrt(u[..., 0] ** 2 + u[..., 1] ** 2)
    s_now = np.sqrt(ubar[..., 0] ** 2 + ubar[..., 1] ** 2)
    s_want = np.minimum(np.maximum(s_now, (1.0 - band) * s_ref), (1.0 + band) * s_ref)
    if cap_mps is not None:
        s_want = np.minimum(s_want, np.maximum(s_now, cap_mps))
    a = w[..., 0] ** 2 + w[..., 1] ** 2
    b = vv[..., 0] * w[..., 0] + vv[..., 1] * w[..., 1]
    c = vv[..., 0] ** 2 + vv[..., 1] ** 2 - s_want * s_want
    # c < 0 (v slower than wanted): exactly one root k > 0 of a k² + 2 b k + c = 0
    ok = (a > 1e-6) & (c < 0.0) & (s_want != s_now)
    if not ok.any():
        return ubar
    k = (np.sqrt(np.maximum(b * b - a * c, 0.0)) - b) / np.where(ok, a, 1.0)
    k = np.where(ok, k, 1.0)
    return vv + k[..., None] * w


def turn_cap_mps(points_m: NDArray[np.float64], center_m: NDArray[np.float64],
                 gam: NDArray[np.float64], n_hat: NDArray[np.float64],
                 exponents: NDArray[np.float64], heading_mps: NDArray[np.float64],
                 omega_rad_s: float) -> NDArray[np.float64]:
    """The speed (...) at which a UAV flying `heading_mps` (..., 3) can still turn parallel
    to the dominant (least-Γ) obstacle's surface before reaching it, at ω_max:
    ω d / (1 − cos α), α the heading's inward angle to the surface (sin α = −ĥ·n̂ over the
    horizontal parts), d = ‖(P − c)_xy‖ (1 − Γ^{−1/2p}) the distance to the surface along
    the horizontal ray from the centre (exact for a cylinder's side, short of it off a
    sphere's equator); +inf where the heading does not point inward."""
    k = np.argmin(gam, axis=-1)[..., None]
    g = np.maximum(np.take_along_axis(gam, k, axis=-1)[..., 0], 1.0)
    n = np.take_along_axis(n_hat, k[..., None], axis=-2)[..., 0, :]
    c = np.take_along_axis(np.broadcast_to(center_m, gam.shape + (3,)), k[..., None],
                           axis=-2)[..., 0, :]
    pw = np.asarray(exponents, dtype=np.float64)[..., 0][k[..., 0]]
    r = np.hypot(points_m[..., 0] - c[..., 0], points_m[..., 1] - c[..., 1])
    d = r * (1.0 - g ** (-0.5 / pw))
    hh = np.hypot(heading_mps[..., 0], heading_mps[..., 1])
    nh = np.hypot(n[..., 0], n[..., 1])
    s_in = -(heading_mps[..., 0] * n[..., 0] + heading_mps[..., 1] * n[..., 1]) / np.where(
        (hh > 0) & (nh > 0), hh * nh, np.inf)
    s_in = np.clip(s_in, 0.0, 1.0)
    one_m_cos = s_in * s_in / (1.0 + np.sqrt(1.0 - s_in * s_in))   # 1 − cos α, no cancel
    return np.where(one_m_cos > 0.0, omega_rad_s * d / np.where(one_m_cos > 0.0,
                                                                  one_m_cos, 1.0), np.inf)
