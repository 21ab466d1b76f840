"""The rolling search's per-UAV variables (off by default): the speed scale on the
phase-law speed (`RollingConfig.speed_scale_range`, AvoidanceSettings.speed_scale) and
the approach-weighted hand-over's floor f (`RollingConfig.approach_floor_range`,
AvoidanceSettings.approach_floor; `companion.planner.handover`).

Owns `PerUavVariables`: where they sit in the search vector (one more column per UAV,
z[..., 0] the scale, linear in its range; z[..., 1] the floor, log scale in its range;
z[..., 2] unused), their defaults and warm starts between steps, their decoding, and the
scale's prior cost. `RollingOptimizer` (rolling.py) searches the column with ρ, σ, θ;
decisions and measurements: docs/rolling.md ("Speed scale and virtual spheres", "The
floor searched per UAV").
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from companion.planner.params import PlannerParams
from companion.planner.rolling_config import RollingConfig

FloatArray = NDArray[np.float64]


class PerUavVariables:
    """The per-UAV column of the rolling search (see the module docstring)."""

    def __init__(self, params: PlannerParams, config: RollingConfig) -> None:
        lo_v, hi_v = config.speed_scale_range
        self._speed = (lo_v, hi_v)
        self.tune_speed = hi_v > lo_v and params.guidance != "goal"
        self._speed_z0 = (1.0 - lo_v) / (hi_v - lo_v) if self.tune_speed else 0.0
        lo_f, hi_f = config.approach_floor_range
        self.tune_floor = hi_f > lo_f
        self._ln_floor = (math.log(lo_f), math.log(hi_f))
        self._floor_z0 = (float(np.clip((math.log(params.approach_floor) - math.log(lo_f))
                                        / (math.log(hi_f) - math.log(lo_f)), 0.0, 1.0))
                          if self.tune_floor else 0.0)
        self.active = self.tune_speed or self.tune_floor
        self._w_scale = config.w_speed_scale
        self._init_std = config.init_std
        self._warm: dict[int, tuple[FloatArray, FloatArray]] = {}
        # the last settings' values (None: not searched, the planner's own)
        self.last_speed_scale: FloatArray | None = None
        self.last_approach_floor: FloatArray | None = None

    def unset(self) -> None:
        """At the start of a step: no values until the search keeps some."""
        self.last_speed_scale = self.last_approach_floor = None

    def forget(self) -> None:
        """No search this step: the next search starts from the defaults."""
        self._warm.clear()

    def columns(self, u_n: int) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(defaults, warm start, spread), each (U, 1, 3): the column to append."""
        zd = np.full((u_n, 1, 3), 0.5)
        zd[:, 0, 0], zd[:, 0, 1] = self._speed_z0, self._floor_z0
        z0 = zd.copy()
        std = np.full((u_n, 1, 3), self._init_std)
        for i, (zw, sw) in self._warm.items():
            if i < u_n:
                z0[i, 0], std[i, 0] = zw, sw
        return zd, z0, std

    def scale_of(self, z: FloatArray) -> FloatArray | None:
        """The speed scale of the column's z (..., 3), or None when not searched."""
        if not self.tune_speed:
            return None
        lo, hi = self._speed
        return lo + np.clip(z[..., 0], 0.0, 1.0) * (hi - lo)

    def floor_of(self, z: FloatArray) -> FloatArray | None:
        """The hand-over floor f of the column's z (..., 3), or None when not searched."""
        if not self.tune_floor:
            return None
        lo, hi = self._ln_floor
        return np.exp(lo + np.clip(z[..., 1], 0.0, 1.0) * (hi - lo))

    def prior(self, scale: FloatArray | None, steps: int) -> FloatArray | None:
        """(B, U) N·w·((s − 1)/half range)²: the phase law is the scale's default."""
        if scale is None or not self._w_scale:
            return None
        lo, hi = self._speed
        return ((scale - 1.0) / (0.5 * (hi - lo))) ** 2 * (steps * self._w_scale)

    def keep(self, z: FloatArray, std: FloatArray) -> None:
        """The searched column z, std (U, 3): the next step's warm start and the values
        the settings carry."""
        self._warm = {i: (z[i].copy(), std[i].copy()) for i in range(z.shape[0])}
        self.last_speed_scale = self.scale_of(z)
        self.last_approach_floor = self.floor_of(z)
