"""Phase coordination on the limit cycle (section 3.2, eqs. 12–15).

Owns the phase angles φ_i = atan2(y_i − y_t, x_i − x_t), the wrapped phase errors
e_i = wrap(φ_{i+1} − φ_i − φ_D) with φ_D = 2π/N (the error is wrapped, never the raw
phases), and the horizontal speeds v_i = R φ̇_i with φ̇_1 = v0/R and
φ̇_{i+1} = φ̇_i − k_i e_i (eq. 14), clipped to [v_min, v_max] (eq. 15).

The chain uses the unclipped rates, as in the paper (that is how the NOTES figure
"UAV3 spans 29.6–70.4 m/s with k = (0.005, 0.008)" arises); only the output speeds are
clipped. With e_i > 0 (UAV i+1 too far ahead of UAV i, counter-clockwise) UAV i+1 slows
down, so the errors decrease: ė_i = −k_i e_i while no speed is clipped.
Every function accepts a leading batch axis (..., N).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]


def phase_angles(rel_m: ArrayLike) -> FloatArray:
    """φ_i of each UAV, rel_m (..., N, 3) = P_i − P_t → (..., N) radians."""
    rel = np.asarray(rel_m, dtype=np.float64)
    return np.arctan2(rel[..., 1], rel[..., 0])


def phase_errors(phases_rad: ArrayLike) -> FloatArray:
    """e_i = wrap_[−π,π)(φ_{i+1} − φ_i − 2π/N), (..., N) → (..., N − 1)."""
    phi = np.asarray(phases_rad, dtype=np.float64)
    n = phi.shape[-1]
    if n < 1:
        raise ValueError("phase_errors: need at least one phase")
    raw = np.diff(phi, axis=-1) - 2.0 * np.pi / n
    return np.mod(raw + np.pi, 2.0 * np.pi) - np.pi


def phase_speeds(phases_rad: ArrayLike, gains: ArrayLike, v0: float, radius: float,
                 v_min: float, v_max: float) -> FloatArray:
    """Eqs. (14)/(15): horizontal speeds (..., N) in m/s from the phases (..., N).

    gains (N − 1,) the k_i in 1/s; v0 the leader's speed; radius R in m.
    """
    phi = np.asarray(phases_rad, dtype=np.float64)
    k = np.asarray(gains, dtype=np.float64)
    n = phi.shape[-1]
    if k.shape != (n - 1,):
        raise ValueError(f"phase_speeds: gains must have shape ({n - 1},) for {n} UAVs, "
                         f"got {k.shape}")
    if not radius > 0:
        raise ValueError(f"phase_speeds: radius must be > 0, got {radius!r}")
    e = phase_errors(phi)
    speeds = np.empty(phi.shape)
    speeds[..., 0] = v0
    speeds[..., 1:] = v0 - radius * np.cumsum(k * e, axis=-1)   # R(v0/R − Σ_{j<i} k_j e_j)
    return np.minimum(np.maximum(speeds, v_min), v_max)
