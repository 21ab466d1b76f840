"""What `Planner.step` reports of the obstacles, on demand (`PlanStep.info`, a `LazyInfo`):
`obstacle_info` fills Γ of every obstacle and virtual sphere at every UAV, which of them
each UAV avoided, the normalised weights ω̃ and the dominant obstacle. Pure numpy.
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner.iifds import weights
from companion.planner.obstacles import GAMMA_MAX, ObstacleField, gamma

FloatArray = NDArray[np.float64]

# Γ given to the obstacles a UAV did not avoid when its weights are reported: their
# weight is then 0 and the others' are unchanged (finite: 2·ABSENT_GAMMA < 1.8e308).
ABSENT_GAMMA = 1e300


def obstacle_info(info: dict[str, Any], real: ObstacleField, virtual_ids: Sequence[str],
                  virtual_radius_m: float, p: FloatArray, dist: FloatArray,
                  active: NDArray[np.bool_], gam_real: FloatArray | None = None,
                  om_real: FloatArray | None = None) -> None:
    """Γ (N, W + N − 1) of every obstacle at every UAV (real, then the spheres of
    radius d_safe around UAVs 0 … N−2 at their true positions, Γ = (d/d_safe)²),
    `avoided` (what UAV i's IIFDS used: the real obstacles and its active virtual
    spheres) and the normalised weights ω̃ over the avoided ones (0 elsewhere).
    gam_real / om_real: Γ and ω̃ of the real obstacles alone, when already known.
    virtual_ids: the spheres' ids (at least N − 1), virtual_radius_m their radius d_safe."""
    n, w = p.shape[0], real.size
    ids = real.ids + tuple(virtual_ids[:n - 1])
    k = w + n - 1
    g = np.empty((n, k))
    if w:
        g[:, :w] = gamma(real, p) if gam_real is None else np.minimum(gam_real, GAMMA_MAX)
    g[:, w:] = (dist[:, :n - 1] / virtual_radius_m) ** 2
    keep = np.empty((n, k), dtype=bool)
    keep[:, :w] = True
    keep[:, w:] = active
    any_active = bool(active.any())
    # ω̃ per modulation stage (iifds.modulate, field.virtual): the real obstacles among
    # themselves, the active virtual spheres among themselves
    om = np.zeros((n, k))
    if w:
        om[:, :w] = weights(g[:, :w]) if om_real is None else om_real
    if any_active:
        om[:, w:] = np.where(active, weights(np.where(active, g[:, w:], ABSENT_GAMMA)),
                             0.0)
    info["obstacle_ids"] = ids
    info["avoided"] = keep
    info["gamma"] = g
    info["weights"] = om
    if w:
        top = np.argmax(om, axis=1).tolist()
        info["dominant"] = [ids[t] for t in top]
    elif k and any_active:
        top = np.argmax(om, axis=1).tolist()
        used: list[bool] = np.asarray(active.any(axis=1)).tolist()
        info["dominant"] = [ids[t] if a else None for t, a in zip(top, used, strict=True)]
    else:
        info["dominant"] = [None] * n
    info["virtual_active"] = active
