"""Streamlines of the IIFDS / IFDS field: `streamline`, RK4 integration of `modulate` with
the obstacles frozen in place — the section 6.2 comparison (IFDS streamlines stay in one
plane, IIFDS ones with different θ do not) and tests. Not used by the planner, which
takes one step of the modulated field per sub-step.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner.iifds import modulate
from companion.planner.obstacles import ObstacleField


def streamline(
    p0_m: ArrayLike,
    u_fn: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    field: ObstacleField,
    rho: ArrayLike = 1.0,
    sigma: ArrayLike = 1.0,
    theta_rad: ArrayLike = 0.0,
    method: str = "iifds",
    moving_decay: float = 10.0,
    *,
    dt_s: float,
    steps: int,
) -> NDArray[np.float64]:
    """RK4 streamlines of the modulated field (obstacles frozen in place).

    p0_m (..., 3): one or a batch of starts; u_fn maps points (..., 3) → initial flow
    (..., 3) (e.g. a sink toward a goal or the LGVF); parameters as in `modulate`
    (per row (..., W) allowed). Returns the path (steps + 1, ..., 3).
    """
    if not (dt_s > 0.0) or int(steps) != steps or steps < 0:
        raise ValueError(f"streamline: need dt_s > 0 and an integer steps ≥ 0, got {dt_s}, {steps}")

    def f(x: NDArray[np.float64]) -> NDArray[np.float64]:
        return modulate(x, u_fn(x), field, rho, sigma, theta_rad, method, moving_decay)

    x = np.array(p0_m, dtype=np.float64)
    path = np.empty((int(steps) + 1,) + x.shape)
    path[0] = x
    for k in range(int(steps)):
        k1 = f(x)
        k2 = f(x + 0.5 * dt_s * k1)
        k3 = f(x + 0.5 * dt_s * k2)
        k4 = f(x + dt_s * k3)
        x = x + dt_s / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        path[k + 1] = x
    return path
