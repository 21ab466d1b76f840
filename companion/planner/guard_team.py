"""The team's spacing as the escape guard judges it (companion/planner/escape_guard.py,
`avoidance.guard_spacing`): how near (d_safe) and how far (d_inf) a UAV's candidate
commands take it from its team-mates over the spacing horizon, all flying straight.

Owns `spacing_horizon_s`, `spacing_scores` (d_safe: the closest approach),
`team_scores` (d_safe and d_inf, d_safe ranked first), `FAR_MARGIN_M` and
`NEAR_MARGIN_M`. Pure numpy;
docs/iifds.md, "The guard and the team's spacing", "The guard's spacing judges d_inf
too" and "d_inf judged short".
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

#: how far below every d_safe-keeping candidate one that breaks d_safe ranks (m)
D_SAFE_FIRST_M = 1.0e6
#: how far short of d_inf the far end is judged (m). The look-ahead flies both UAVs
#: straight for 4 s; the flow curves and a vehicle lags its command, and a give-way that
#: just keeps d_inf on that model broke it by 0.5–9 m on the generated worlds
#: (docs/iifds.md, "d_inf judged short").
FAR_MARGIN_M = 10.0
#: how far beyond d_safe the near side is judged (m), for the same reason: judged
#: exactly, a give-way that kept d_safe on the straight model broke it by 0.3 m
#: (generated world 156, rolling on; docs/iifds.md, "d_safe judged long")
NEAR_MARGIN_M = 5.0


def spacing_horizon_s(dt_s: float, omega_max_rad_s: float) -> float:
    """How far ahead a guarded UAV's candidates are judged against its team-mates: the
    step plus a quarter lap at ω_max (the time to turn off a head-on course)."""
    return dt_s + 0.5 * math.pi / omega_max_rad_s


def spacing_scores(i: int, cand: FloatArray, p_m: FloatArray, mates_mps: FloatArray,
                   spacing_m: float, horizon_s: float, v_max_mps: float) -> FloatArray | None:
    """Per candidate (K,) of UAV i: the least distance to any team-mate j over the next
    horizon_s, both flying straight (i at the candidate, j at mates_mps[j]: its decided or
    planned command), less spacing_m (the closest point of approach, clipped to the
    horizon); None if no team-mate can come within spacing_m in that time."""
    mates = np.arange(p_m.shape[0]) != i
    r = p_m[i] - p_m[mates]                                      # (M, 3)
    w = mates_mps[mates]
    near = np.linalg.norm(r, axis=1) < spacing_m + 2.0 * v_max_mps * horizon_s
    if not near.any():
        return None
    r, w = r[near], w[near]
    rel = cand[:, None, :] - w[None]                             # (K, M, 3)
    rr = np.einsum("kmd,kmd->km", rel, rel)
    t = np.clip(np.divide(-np.einsum("md,kmd->km", r, rel), rr, out=np.zeros_like(rr),
                          where=rr > 1e-12), 0.0, horizon_s)
    d = np.linalg.norm(r[None] + rel * t[..., None], axis=2)
    return d.min(axis=1) - spacing_m


def team_scores(i: int, cand: FloatArray, p_m: FloatArray, mates_mps: FloatArray,
                spacing_m: float, far_m: float | None, horizon_s: float, v_max_mps: float
                ) -> FloatArray | None:
    """`spacing_scores`, and with far_m (the team's d_inf) the least of it and
    far_m − FAR_MARGIN_M less UAV i's farthest team-mate at the horizon's end (both
    flying straight; the end alone, so that a UAV already too far still ranks its
    candidates by how far they bring it back) (K,); None if no team-mate can bind
    either. d_safe ranks first: a candidate within spacing_m of a mate scores its d_safe
    score less D_SAFE_FIRST_M, below every candidate that keeps d_safe however far (a
    split is not traded for a near miss)."""
    sp = spacing_scores(i, cand, p_m, mates_mps, spacing_m, horizon_s, v_max_mps)
    if far_m is None:
        return sp
    far_m = far_m - FAR_MARGIN_M
    mates = np.arange(p_m.shape[0]) != i
    r = p_m[i] - p_m[mates]                                      # (M, 3)
    if np.all(np.linalg.norm(r, axis=1) + 2.0 * v_max_mps * horizon_s < far_m):
        return sp
    w = mates_mps[mates]
    end = np.linalg.norm(r[None] + (cand[:, None, :] - w[None]) * horizon_s, axis=2)
    far = far_m - end.max(axis=1)
    if sp is None:
        return far
    return np.where(sp < 0.0, sp - D_SAFE_FIRST_M, np.minimum(sp, far))
