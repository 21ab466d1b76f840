"""The rules at the virtual spheres that the paper's eq. (20) does not give
(**[decision]**, docs/planner.md "Flyable tangent and spacing margins" and "Spacing guard
and turns at the rate limit"): `_escape` (a follower inside an earlier UAV's virtual
sphere leaves it) and `_keep_clear` (the real-obstacle stage may not add closing on an
active virtual sphere), and `NEAR_GAMMA`, the "near the dominant real obstacle" threshold
they share with `iifds.flyable`. Applied by `iifds.modulate` (given limits), `Planner`
and the rollout's shared-geometry path. Pure numpy, broadcast over any batch shape.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

__all__ = ["NEAR_GAMMA"]

#: `flyable` acts only where the dominant real obstacle's Γ is below this (near it: for a
#: sphere d < √2 R, for the flat-topped cylinder a few percent outside its side)
NEAR_GAMMA = 2.0


def _escape(ubar: NDArray[np.float64], gam: NDArray[np.float64], n_hat: NDArray[np.float64],
            omega: NDArray[np.float64], vel_mps: NDArray[np.float64],
            escape_mps: float) -> NDArray[np.float64]:
    """Inside a virtual sphere (Γ_w < 1, an earlier UAV nearer than the sphere's radius):
    **[decision]** ū gains Σ_w ω̃_w max(0, e_w − n̂_w·(ū − v_w)) n̂_w with
    e_w = escape_mps (1 − Γ_w) (Γ = (d / radius)² for a sphere), so that it leaves the
    sphere at a speed growing with the depth, `escape_mps` (v_max − v_min) at the centre.
    Eq. (20) only cancels an inward motion there (lee-side rule); a follower flying
    alongside inside the sphere would stay inside for ever (docs/planner.md)."""
    inside = gam < 1.0
    if not inside.any():
        return ubar
    e = escape_mps * (1.0 - np.clip(gam, 0.0, 1.0))
    nr = (n_hat * (ubar[..., None, :] - vel_mps)).sum(axis=-1)
    add = np.where(inside, omega * np.maximum(e - nr, 0.0), 0.0)
    return ubar + (add[..., None] * n_hat).sum(axis=-2)


def _keep_clear(ubar: NDArray[np.float64], first: NDArray[np.float64],
                n_v: NDArray[np.float64], coef_v: NDArray[np.float64],
                gam_r: NDArray[np.float64],
                n_r: NDArray[np.float64]) -> NDArray[np.float64]:
    """The spacing guard after the real-obstacle stage (**[decision]**, docs/planner.md,
    "Spacing guard"): ū (..., 3) the real stage's result (after `flyable`), first (..., 3)
    the virtual stage's (after `_escape`); n_v (..., K, 3), coef_v (..., K) = ω̃_j Γ_j^{-1/ρ_j}
    (0 for an inactive sphere) of the virtual spheres; gam_r (..., W), n_r (..., W, 3) of
    the real obstacles.

    Where the real stage made the follower close on an earlier UAV faster than the virtual
    stage left it, n̂_j·(ū − ū_j) < n̂_j·(first − ū_j) (ū_j cancels), that extra closing is
    removed as eq. (20)'s normal term removes it in the virtual stage (the fraction
    ω̃_j Γ_j^{-1/ρ_j}, 1 on and inside the sphere): c = Σ_j coef_j max(0, n̂_j·(first − ū)) n̂_j.
    Near the dominant real obstacle (Γ < NEAR_GAMMA, as `flyable`), an inward part of c is
    dropped (c − (c·n̂_r) n̂_r where c·n̂_r < 0), so the non-penetration of eq. (20) is kept
    (dropped at any distance instead: 114 of 120 generated rolling runs, against 117)."""
    short = (n_v * (first - ubar)[..., None, :]).sum(axis=-1)            # (..., K)
    amt = coef_v * np.maximum(short, 0.0)
    if not (amt > 0.0).any():
        return ubar
    c = (amt[..., None] * n_v).sum(axis=-2)
    if gam_r.shape[-1]:
        k = np.argmin(gam_r, axis=-1)[..., None]
        g = np.take_along_axis(gam_r, k, axis=-1)[..., 0]
        n = np.take_along_axis(n_r, k[..., None], axis=-2)[..., 0, :]
        cn = (c * n).sum(axis=-1)
        cut = np.where((g < NEAR_GAMMA) & (cn < 0.0), cn, 0.0)
        c = c - cut[..., None] * n
    return ubar + c
