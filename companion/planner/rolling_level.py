"""The rolling search's θ on an obstacle no UAV can pass over or under: level only.

Owns `spans_band`, `level_z` and `snap_level`, used by companion/planner/rolling.py
(`RollingConfig.level_full_height`; docs/rolling.md, "Level θ on full-height obstacles").
IIFDS's tangential direction is t̂ = cos θ t̂1 + sin θ t̂2 (eqs. 16–19), t̂1 level. On a
vertical side (a cylinder's, a box's) t̂2 is vertical, so θ away from 0 and ±π sends the
flow up or down the side. Where the obstacle spans the whole altitude band
[h_min, h_max], that leads over or under nothing: the climb or dive only ends at the
band's edge or eq. (3)'s γ limit. Measured on 6.4, where the threat cylinder reaches
h_max: the search took uav2 down at −24° past it. So on such an obstacle the search
tries only the level tangents, θ ∈ {−π, 0, π} within the θ range. Pure: no state.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

def spans_band(o: Any, h_min_m: float, h_max_m: float) -> bool:
    """Whether the true shape of obstacle o (an `ObstacleState`) is vertical-sided (a
    cylinder or a box: side normals level, so t̂2 vertical) and covers every height of
    [h_min_m, h_max_m]: no way over it or under it."""
    z = float(o.reference_m[2])
    if o.shape == "cylinder":
        return z <= h_min_m and z + float(o.height_m) >= h_max_m
    if o.shape == "box":
        c = float(o.size_m[2])
        return z - c <= h_min_m and z + c >= h_max_m
    return False


def level_z(theta_lo_rad: float, theta_hi_rad: float) -> FloatArray:
    """The search coordinates z ∈ [0, 1] of the level tangents θ ∈ {−π, 0, π} that lie
    in [theta_lo_rad, theta_hi_rad] (z = (θ − lo) / (hi − lo)); empty if none does."""
    span = theta_hi_rad - theta_lo_rad
    if not span > 0.0:
        return np.zeros(0)
    ts = [t for t in (-math.pi, 0.0, math.pi) if theta_lo_rad - 1e-12 <= t <= theta_hi_rad + 1e-12]
    return np.clip((np.array(ts, dtype=np.float64) - theta_lo_rad) / span, 0.0, 1.0)


def snap_level(z_theta: FloatArray, zs: FloatArray) -> FloatArray:
    """Each θ coordinate of z_theta (...) moved to the nearest of zs (the level ones)."""
    if zs.size == 0:
        return z_theta
    return zs[np.argmin(np.abs(z_theta[..., None] - zs), axis=-1)]
