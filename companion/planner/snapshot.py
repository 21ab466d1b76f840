"""What the planner sees and returns: `TeamSnapshot` (the team, the target and the
obstacles at one instant), `AvoidanceSettings` (the per-UAV, per-obstacle IIFDS
parameters, the speed scale and the virtual spheres' parameters the rolling optimiser
tunes) and `PlanStep` (one command per UAV plus why). Validated on construction; no
maths here (that is `companion.planner.planner`, which re-exports these names).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner.handover import check_floor
from companion.planner.obstacles import ObstacleState

FloatArray = NDArray[np.float64]


def _array(value: ArrayLike, shape: tuple[int, ...], what: str) -> FloatArray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != shape:
        raise ValueError(f"{what}: expected shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{what}: contains NaN or inf")
    return arr


@dataclass(frozen=True, eq=False)
class TeamSnapshot:
    """The team at time t_s (ENU): positions_m (N, 3), velocities_mps (N, 3) in leader →
    follower order, the target estimate (3,) each, and the obstacles as seen now."""

    t_s: float
    positions_m: FloatArray
    velocities_mps: FloatArray
    target_position_m: FloatArray
    target_velocity_mps: FloatArray
    obstacles: tuple[ObstacleState, ...] = ()

    def __post_init__(self) -> None:
        pos = np.asarray(self.positions_m, dtype=np.float64)
        n = pos.shape[0] if pos.ndim == 2 else -1
        if n < 1:
            raise ValueError(f"TeamSnapshot.positions_m: expected shape (N ≥ 1, 3), "
                             f"got {pos.shape}")
        object.__setattr__(self, "positions_m", _array(pos, (n, 3), "TeamSnapshot.positions_m"))
        object.__setattr__(self, "velocities_mps", _array(
            self.velocities_mps, (n, 3), "TeamSnapshot.velocities_mps"))
        object.__setattr__(self, "target_position_m", _array(
            self.target_position_m, (3,), "TeamSnapshot.target_position_m"))
        object.__setattr__(self, "target_velocity_mps", _array(
            self.target_velocity_mps, (3,), "TeamSnapshot.target_velocity_mps"))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        if not math.isfinite(self.t_s):
            raise ValueError(f"TeamSnapshot.t_s must be finite, got {self.t_s!r}")

    @property
    def n_uavs(self) -> int:
        return int(self.positions_m.shape[0])


@dataclass(frozen=True, eq=False)
class AvoidanceSettings:
    """IIFDS parameters per UAV and per real obstacle: rho, sigma > 0 and theta_rad, each
    (N, W) with W = len(snapshot.obstacles) in the snapshot's order.

    virtual (3, N, N − 1) or None: (ρ, σ, θ) UAV i uses for the virtual sphere of UAV j
    (column j, used only where j < i); None: the scenario's rho/sigma/theta.

    speed_scale (N,) > 0 or None: UAV i's LGVF speed is clip(s_i · v_i, v_min, v_max)
    with v_i the phase law (eqs. 14/15, already clipped); None (or all 1) is the phase
    law itself. The rolling search bounds it (RollingConfig.speed_scale_range).

    approach_floor (N,) in (0, 1] or None: UAV i's f of the approach-weighted hand-over
    (`companion.planner.handover`) instead of PlannerParams.approach_floor; None: the
    scenario's. The rolling search bounds it (RollingConfig.approach_floor_range)."""

    rho: FloatArray
    sigma: FloatArray
    theta_rad: FloatArray
    speed_scale: FloatArray | None = None
    virtual: FloatArray | None = None
    approach_floor: FloatArray | None = None

    def __post_init__(self) -> None:
        rho = np.asarray(self.rho, dtype=np.float64)
        if rho.ndim != 2:
            raise ValueError(f"AvoidanceSettings.rho: expected shape (N, W), got {rho.shape}")
        object.__setattr__(self, "rho", _array(rho, rho.shape, "AvoidanceSettings.rho"))
        object.__setattr__(self, "sigma", _array(self.sigma, rho.shape,
                                                 "AvoidanceSettings.sigma"))
        object.__setattr__(self, "theta_rad", _array(self.theta_rad, rho.shape,
                                                     "AvoidanceSettings.theta_rad"))
        if (self.rho <= 0).any() or (self.sigma <= 0).any():
            raise ValueError("AvoidanceSettings: rho and sigma must be > 0")
        if self.speed_scale is not None:
            scale = _array(self.speed_scale, (rho.shape[0],), "AvoidanceSettings.speed_scale")
            if (scale <= 0).any():
                raise ValueError(f"AvoidanceSettings.speed_scale must be > 0, got "
                                 f"{scale.tolist()}")
            object.__setattr__(self, "speed_scale", scale)
        if self.virtual is not None:
            n = rho.shape[0]
            virt = _array(self.virtual, (3, n, max(n - 1, 0)), "AvoidanceSettings.virtual")
            if (virt[:2] <= 0).any():
                raise ValueError("AvoidanceSettings.virtual: rho and sigma must be > 0")
            object.__setattr__(self, "virtual", virt)
        if self.approach_floor is not None:
            name = "AvoidanceSettings.approach_floor"
            f = check_floor(_array(self.approach_floor, (rho.shape[0],), name), name)
            object.__setattr__(self, "approach_floor", f)

    @classmethod
    def uniform(cls, n_uavs: int, n_obstacles: int, rho: float, sigma: float,
                theta_rad: float) -> AvoidanceSettings:
        shape = (n_uavs, n_obstacles)
        return cls(np.full(shape, float(rho)), np.full(shape, float(sigma)),
                   np.full(shape, float(theta_rad)))


class LazyInfo(dict):  # type: ignore[type-arg]
    """`PlanStep.info`: a dict whose obstacle entries ("obstacle_ids", "avoided",
    "gamma", "weights", "dominant", "virtual_active") are computed by `fill(self)` on the
    first read of anything (the simulation and the live runtime never read them: 7 % of
    a 3 × 3 step, measured). Every read path fills first, so it behaves as a full dict."""

    __slots__ = ("_fill",)

    def __init__(self, base: dict[str, Any], fill: Any) -> None:
        super().__init__(base)
        self._fill = fill

    def _full(self) -> LazyInfo:
        fill, self._fill = self._fill, None
        if fill is not None:
            fill(self)
        return self

    def __missing__(self, key: str) -> Any:
        if self._fill is None:
            raise KeyError(key)
        return dict.__getitem__(self._full(), key)

    def __contains__(self, key: object) -> bool:
        # a key set at construction or since ("escape_guard") is answered without filling
        return dict.__contains__(self, key) or dict.__contains__(self._full(), key)

    def __iter__(self) -> Any:
        return dict.__iter__(self._full())

    def __len__(self) -> int:
        return dict.__len__(self._full())

    def __repr__(self) -> str:
        return dict.__repr__(self._full())

    def __eq__(self, other: object) -> bool:
        return dict.__eq__(self._full(), other)

    __hash__ = None  # type: ignore[assignment]  # a dict: unhashable

    def get(self, key: str, default: Any = None) -> Any:
        if dict.__contains__(self, key):
            return dict.__getitem__(self, key)
        return dict.get(self._full(), key, default)

    def keys(self) -> Any:
        return dict.keys(self._full())

    def values(self) -> Any:
        return dict.values(self._full())

    def items(self) -> Any:
        return dict.items(self._full())

    def copy(self) -> dict[str, Any]:
        return dict(dict.items(self._full()))


@dataclass(frozen=True, eq=False)
class PlanStep:
    """One planner step: velocity_mps (N, 3) flyable (eq. 3-limited) commands,
    desired_mps (N, 3) the guidance field before the filter, info (see Planner.step)."""

    velocity_mps: FloatArray
    desired_mps: FloatArray
    info: dict[str, Any] = field(default_factory=dict)
