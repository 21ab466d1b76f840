"""The approach-weighted hand-over between overlapping obstacles (an option,
`PlannerParams.approach_floor`, 1 = off = the paper's Table 1 weights).

Owns `approach_weights` (Table 1's normalised weights ω̃ with each obstacle's margin
Γ − 1 divided by how directly the flow approaches it) and `approach` (that activity).
Applied to the real obstacles' stage by `iifds.modulate(..., approach_floor=…)`, by
`Planner` and by the rollout's shared geometry; docs/iifds.md, "Approach-weighted
hand-over". Pure numpy, broadcast over any leading batch shape.

Why: Table 1 shares the weight by proximity alone. A UAV that flows along obstacle A's
surface (n̂_A·u ≈ 0, so M_A u ≈ u) toward a neighbour B ahead (n̂_B·u ≈ −1) gives A
ω̃ ≈ 0.9 and B ≈ 0.1 while A is the nearer, so ū ≈ 0.9 u + 0.1 M_B u flies on into B
until B is nearly as close as A, and then the weights swap within 2–3 s and the flow
swings by ≈ 45° at ω_max (6.4, random7 → random4, docs/rolling.md). A's term does
nothing there (its normal part of u is already ≈ 0): its share is taken from B.
Rule: ω_w = Π_{i≠w} h_i / (h_i + h_w), h_w = max(Γ_w − 1, 0) / a_w,
a_w = f + (1 − f) max(0, −n̂_w·(u − v_w)) / ‖u − v_w‖ ∈ [f, 1], f = approach_floor ∈ (0, 1]:
an obstacle the flow passes tangentially or leaves counts as 1/f times farther in the
weighting (h_w is Γ_w − 1 over the closing fraction: a floored time-to-contact ranking).
Kept: ω̃ sums to 1; on a surface (Γ_w ≤ 1, h_w = 0) ω̃_w = 1 whatever a_w, so eq. (20)'s
n̂·(ū − v) = 0 on every surface still holds; the weights are continuous in the point and
in u (the flow the stage is given, not its result: no feedback); f = 1 is Table 1
exactly (`iifds.weights`, the same operations).
f may differ per batch row (an array of the batch shape): the rolling search can tune it
per UAV (`RollingConfig.approach_floor_range`, AvoidanceSettings.approach_floor).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["approach", "approach_weights", "check_floor", "floor_off"]

_EPS_G = 1e-300  # as iifds._EPS_G: resolves 0/0 between touched surfaces


Floor = float | NDArray[np.float64]


def floor_off(floor: Floor) -> bool:
    """True where f is 1 everywhere: Table 1's weights (`iifds.weights`) apply."""
    return bool(np.all(np.asarray(floor) == 1.0))


def check_floor(floor: Floor, where: str = "approach_weights") -> NDArray[np.float64]:
    """f as a float64 array, or ValueError naming `where` unless every entry is finite
    and in (0, 1]."""
    f = np.asarray(floor, dtype=np.float64)
    if not (np.isfinite(f).all() and (f > 0.0).all() and (f <= 1.0).all()):
        raise ValueError(f"{where}: the approach floor must lie in (0, 1], got "
                         f"{f.tolist()!r}")
    return f


def approach(n_hat: NDArray[np.float64], rel_mps: NDArray[np.float64],
             floor: Floor) -> NDArray[np.float64]:
    """a_w (..., W) ∈ [floor, 1]: floor + (1 − floor) · max(0, −n̂_w·r̂_w), n̂ (..., W, 3)
    the unit normals, rel_mps (..., W, 3) or broadcastable the flow relative to each
    obstacle (u − v_w); a zero relative flow counts as tangential (floor). floor: a float
    or an array of the batch shape (...), one f per row."""
    dot = (n_hat * rel_mps).sum(axis=-1)
    speed = np.sqrt((rel_mps * rel_mps).sum(axis=-1))
    inward = np.where(speed > 0.0, np.maximum(-dot, 0.0) / np.where(speed > 0.0, speed, 1.0),
                      0.0)
    f = np.asarray(floor, dtype=np.float64)[..., None]
    return f + (1.0 - f) * np.minimum(inward, 1.0)


def approach_weights(gammas: ArrayLike, n_hat: ArrayLike, rel_mps: ArrayLike,
                     floor: Floor) -> NDArray[np.float64]:
    """ω̃ (..., W) from Γ (..., W), unit normals (..., W, 3) and the flow relative to each
    obstacle rel_mps (..., W, 3) (or (..., 1, 3) for static obstacles): Table 1's product
    on h = max(Γ − 1, 0) / `approach`(n̂, rel, floor), normalised; floor = 1: Table 1.
    floor: a float or an array of the batch shape (...), one f per row."""
    floor = check_floor(floor)
    g = np.maximum(np.asarray(gammas, dtype=np.float64) - 1.0, 0.0)
    if not floor_off(floor):
        g = g / approach(np.asarray(n_hat, dtype=np.float64),
                         np.asarray(rel_mps, dtype=np.float64), floor)
    h = g + _EPS_G
    if h.shape[-1] <= 1:
        return np.ones_like(h)
    hi = h[..., None, :]  # i along the last axis, w along the one before (diagonal ½ cancels)
    omega = (hi / (hi + h[..., :, None])).prod(axis=-1)
    return omega / omega.sum(axis=-1, keepdims=True)
