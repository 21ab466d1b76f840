"""Seeded random static cylinders (`obstacles_random` in a scenario file).

Draws `count` vertical cylinders standing on z = 0 from
`numpy.random.default_rng(seed)`: for each cylinder one call `rng.uniform(size=4)` maps
to (x, y) in the region, the radius in `radius_m` and the height in `height_m`. PCG64
and `uniform` give the same numbers on every machine and numpy version that keeps the
stream stable, so the same seed gives the same obstacles. A draw that would put a UAV
start inside the cylinder or within `buffer_m` of it (conservatively: horizontal
distance < radius + buffer and altitude < height + buffer) is redrawn, at most
`MAX_TRIES` times per cylinder; ids are random1, random2, …
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.scenario.model import ObstacleSpec
from companion.scenario.motion import Motion

MAX_TRIES = 100


@dataclass(frozen=True)
class RandomFieldSpec:
    count: int
    seed: int
    region: tuple[tuple[float, float], tuple[float, float]]  # (xmin, ymin), (xmax, ymax)
    radius_m: tuple[float, float]
    height_m: tuple[float, float]


def draw_cylinders(spec: RandomFieldSpec, uav_starts_m: np.ndarray,
                   buffer_m: float) -> list[ObstacleSpec] | None:
    """The cylinders, or None if one could not be placed clear of the starts (N, 3)."""
    rng = np.random.default_rng(spec.seed)
    (xmin, ymin), (xmax, ymax) = spec.region
    lo = np.array([xmin, ymin, spec.radius_m[0], spec.height_m[0]])
    hi = np.array([xmax, ymax, spec.radius_m[1], spec.height_m[1]])
    starts = np.asarray(uav_starts_m, dtype=np.float64).reshape(-1, 3)
    out: list[ObstacleSpec] = []
    for k in range(spec.count):
        for _ in range(MAX_TRIES):
            x, y, r, h = lo + (hi - lo) * rng.uniform(size=4)
            d_xy = np.hypot(starts[:, 0] - x, starts[:, 1] - y)
            clash = (d_xy < r + buffer_m) & (starts[:, 2] < h + buffer_m)
            if not clash.any():
                break
        else:
            return None
        out.append(ObstacleSpec(
            id=f"random{k + 1}", shape="cylinder",
            motion=Motion.constant((float(x), float(y), 0.0)),
            radius_m=float(r), height_m=float(h)))
    return out
