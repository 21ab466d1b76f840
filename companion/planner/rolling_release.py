"""The hand-back of searched IIFDS parameters to the defaults (`RollingConfig.release_s`).

Owns `release`: when an obstacle leaves a UAV's searched set (out of the rollout's reach,
or no obstacle in reach at all) while it is still in the snapshot, the UAV does not jump
back to the scenario's ρ, σ, θ on it. Every real obstacle is always avoided (normalised
weights, eq. 20), so one just out of reach still bends the flow: in 6.4 (N = 5) the jump
turned uav2's desired heading by 28° in one ΔT and its path by the full ω_max
(docs/rolling.md "Releasing an obstacle"). Its last searched values relax to the
defaults instead, z ← z_def + (z − z_def)·exp(−ΔT/τ), θ on the short arc when θ's range is
the whole circle; a pair searched again starts from where it was released.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Key = tuple[int, str]
# a released pair whose scaled parameters are all within this of the defaults is dropped
SETTLED = 1e-3


def release(held: dict[Key, FloatArray], searched: set[Key], present: set[str],
            z_default: FloatArray, dt_s: float, release_s: float,
            theta_wraps: bool) -> dict[Key, FloatArray]:
    """The released pairs after one ΔT: {(uav, obstacle id): scaled z (3,)} for the pairs
    of `held` (last values flown) that are not in `searched` and whose obstacle is in
    `present`, each moved toward `z_default` by the factor 1 − exp(−dt_s/release_s)
    (release_s ≤ 0: dropped at once, the defaults). Settled pairs are left out."""
    if release_s <= 0.0:
        return {}
    keep = math.exp(-dt_s / release_s)
    out: dict[Key, FloatArray] = {}
    for key, z in held.items():
        if key in searched or key[1] not in present:
            continue
        d = np.asarray(z, dtype=np.float64) - z_default
        if theta_wraps:
            d[2] = (d[2] + 0.5) % 1.0 - 0.5
        d *= keep
        if np.max(np.abs(d)) <= SETTLED:
            continue
        z_new = z_default + d
        if theta_wraps:
            z_new[2] %= 1.0
        out[key] = z_new
    return out
