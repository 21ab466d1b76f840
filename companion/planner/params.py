"""Planner parameters: one frozen bundle of plain floats and tuples, built once per run.

Owns `PlannerParams` (every value of the scenario's [limits], [tracking], [cooperation]
and [avoidance] sections, plus the team size) and its `from_scenario` constructor. The
defaults are the paper's Table 2 values (Yao, Wang, Su 2016), so tests and tools can build
params without a scenario file. The core receives these plain values, never the
scenario loader's objects.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from companion.planner.escape_lagged import VehicleResponse
from companion.planner.limits import FlightLimits

_GUIDANCE = ("lgvf", "goal")
_METHODS = ("iifds", "ifds")


@dataclass(frozen=True)
class PlannerParams:
    """Everything the planner needs, in SI units with units in the names.

    `phase_gains` holds the n_uavs − 1 gains k_i (1/s) of eq. (14): a shorter tuple is
    extended with its last value (as the scenario loader does), a longer one is cut
    (the Table 2 default is for three UAVs). `delta_d_m` ≤ 0 means "0.1 · d_inf_m"
    (NOTES [decision]).
    """

    n_uavs: int = 3
    # [limits], eq. (3)
    v0_mps: float = 50.0
    v_min_mps: float = 30.0
    v_max_mps: float = 70.0
    omega_max_dps: float = 30.0
    gamma_min_deg: float = -30.0
    gamma_max_deg: float = 30.0
    h_min_m: float = 200.0
    h_max_m: float = 3000.0
    # [tracking], section 3
    standoff_radius_m: float = 500.0
    height_m: float = 500.0
    height_gain: float = 0.01
    phase_gains: tuple[float, ...] = (0.005, 0.008)
    guidance: str = "lgvf"
    # [cooperation], section 4.2
    d_safe_m: float = 100.0
    d_inf_m: float = 2000.0
    delta_d_m: float = 200.0
    # [avoidance], section 4.1
    expansion: float = 1.12
    buffer_m: float = 100.0
    rho: float = 1.0
    sigma: float = 1.0
    theta_rad: float = 0.0
    rho_range: tuple[float, float] = (0.1, 5.0)
    sigma_range: tuple[float, float] = (0.1, 5.0)
    theta_range_rad: tuple[float, float] = (-math.pi, math.pi)
    moving_decay: float = 10.0
    method: str = "iifds"
    # project extension (not in the scenario file): an earlier UAV is a virtual obstacle
    # only within virtual_range_factor · d_safe_m (math.inf: the paper's unlimited range)
    virtual_range_factor: float = 5.0
    # project extension: the earlier UAVs' virtual spheres have radius
    # virtual_radius_factor · d_safe_m + virtual_margin_s · (v_max_mps − v_min_mps)
    # (factor 1, margin 0: the paper's d_safe; docs/planner.md, "Spacing margin")
    virtual_radius_factor: float = 1.0
    virtual_margin_s: float = 0.5
    # project extension: eq. (21)'s switch uses d_inf_m − attract_shift · delta_d_m, so the
    # attraction is full (f ≈ 0.98) by d_inf − Δd/2, not at d_inf (docs/planner.md)
    attract_shift: float = 0.5
    # project extension: the real obstacles' IIFDS field keeps the commanded horizontal
    # speed within this relative band (speed_keep.keep_speed; 0: exactly); None: off, the
    # paper's eq. (20) speed (docs/rolling.md, "Speed-keeping modulation")
    speed_keep_band: float | None = None
    # with speed_keep_band: the kept speed is also bounded by speed_keep.turn_cap_mps (the
    # speed at which the UAV can still turn parallel to the nearest surface at ω_max)
    speed_keep_turn_cap: bool = False
    # project extension: the real obstacles' Table 1 weights count an obstacle the flow
    # passes tangentially or leaves as up to 1/approach_floor times farther
    # (handover.approach_weights; 1: the paper's weights, off; docs/iifds.md)
    approach_floor: float = 1.0
    # project extension: the escape guard on what `step` sends (escape_guard.py;
    # False: the paper's planner alone; docs/iifds.md, "Overlapping models"). False
    # here, for the formulas' unit tests; a scenario's default is on (from_scenario)
    escape_guard: bool = False
    # with the guard: its escapes prefer keeping d_safe from the team-mates
    # (escape_guard.spacing_scores; False: team-mates ignored by the guard)
    guard_spacing: bool = True
    # with the guard: the moving threats count for its escapes too, where they are now
    # (escape_guard.guard_commands frozen_movers; False: left to the IIFDS flow)
    guard_movers: bool = True
    # how the vehicles follow a command, for the escape guard (escape_lagged.py): None,
    # the headless simulation's (flown at once for ΔT); the live runtime sets the run
    # config's [response] at its plan rate (docs/runtime.md)
    guard_response: VehicleResponse | None = None
    limits: FlightLimits = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        def bad(name: str, why: str) -> ValueError:
            return ValueError(f"PlannerParams.{name}: {why} (got {getattr(self, name)!r})")

        if int(self.n_uavs) != self.n_uavs or self.n_uavs < 1:
            raise bad("n_uavs", "must be an integer ≥ 1")
        gains = tuple(float(k) for k in self.phase_gains)
        want = self.n_uavs - 1
        if want > 0 and not gains:
            raise bad("phase_gains", f"needs {want} entries for {self.n_uavs} UAVs")
        gains = (gains + (gains[-1],) * want)[:want] if want else ()
        if any(not (k > 0 and math.isfinite(k)) for k in gains):
            raise bad("phase_gains", "every gain must be a finite number > 0")
        object.__setattr__(self, "phase_gains", gains)
        object.__setattr__(self, "n_uavs", int(self.n_uavs))
        if self.delta_d_m <= 0:
            object.__setattr__(self, "delta_d_m", 0.1 * float(self.d_inf_m))
        positive = ("v_min_mps", "omega_max_dps", "h_max_m", "standoff_radius_m",
                    "height_gain", "d_safe_m", "d_inf_m", "expansion", "rho", "sigma",
                    "moving_decay", "virtual_range_factor", "virtual_radius_factor")
        for name in positive:
            value = getattr(self, name)
            if not (value > 0 and (math.isfinite(value) or name == "virtual_range_factor")):
                raise bad(name, "must be a finite number > 0")
        if not self.v_min_mps <= self.v0_mps <= self.v_max_mps:
            raise bad("v0_mps", f"must lie in [v_min_mps, v_max_mps] = "
                                f"[{self.v_min_mps}, {self.v_max_mps}]")
        if not -90 < self.gamma_min_deg <= 0 <= self.gamma_max_deg < 90:
            raise bad("gamma_min_deg", "need −90 < gamma_min_deg ≤ 0 ≤ gamma_max_deg < 90")
        if not 0 <= self.h_min_m < self.h_max_m:
            raise bad("h_min_m", f"need 0 ≤ h_min_m < h_max_m = {self.h_max_m}")
        for name in ("virtual_margin_s", "attract_shift"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise bad(name, "must be a finite number ≥ 0")
        if self.speed_keep_band is not None and not (
                self.speed_keep_band >= 0 and math.isfinite(self.speed_keep_band)):
            raise bad("speed_keep_band", "must be None (off) or a finite number ≥ 0")
        if not 0.0 < self.approach_floor <= 1.0:
            raise bad("approach_floor", "must lie in (0, 1] (1: off)")
        if not self.d_attract_m > 0:
            raise bad("attract_shift", "leaves d_inf_m − attract_shift · delta_d_m ≤ 0")
        if self.buffer_m < 0 or self.height_m < 0:
            raise bad("buffer_m" if self.buffer_m < 0 else "height_m", "must be ≥ 0")
        if self.guidance not in _GUIDANCE:
            raise bad("guidance", f"must be one of {_GUIDANCE}")
        if self.method not in _METHODS:
            raise bad("method", f"must be one of {_METHODS}")
        object.__setattr__(self, "limits", FlightLimits(
            v_min_mps=float(self.v_min_mps), v_max_mps=float(self.v_max_mps),
            omega_max_rad_s=math.radians(self.omega_max_dps),
            gamma_min_rad=math.radians(self.gamma_min_deg),
            gamma_max_rad=math.radians(self.gamma_max_deg),
            h_min_m=float(self.h_min_m), h_max_m=float(self.h_max_m)))

    @property
    def virtual_radius_m(self) -> float:
        """Radius of the earlier UAVs' virtual spheres (section 4.2.1): d_safe (times the
        factor) plus the distance the horizontal speed band closes in virtual_margin_s,
        (v_max − v_min) · virtual_margin_s: a follower that sits on the sphere and cannot
        slow below v_min drifts into it by no more than that per second of lag."""
        return (self.virtual_radius_factor * self.d_safe_m
                + self.virtual_margin_s * (self.v_max_mps - self.v_min_mps))

    @property
    def d_attract_m(self) -> float:
        """The d_inf of eq. (21)'s switch: d_inf_m − attract_shift · delta_d_m (the
        attraction is full Δd/2 before d_inf with the default ½, so a follower that the
        eq. (3) limits keep from turning at once still has that band to turn in)."""
        return self.d_inf_m - self.attract_shift * self.delta_d_m

    @property
    def omega_max_rad_s(self) -> float:
        return math.radians(self.omega_max_dps)

    @classmethod
    def from_scenario(cls, sc: Any) -> PlannerParams:
        """Build from a `companion.scenario.Scenario` (attributes per docs/interfaces.md)."""
        lim, trk, coop, av = sc.limits, sc.tracking, sc.cooperation, sc.avoidance
        return cls(
            n_uavs=len(sc.uavs),
            v0_mps=float(lim.v0_mps), v_min_mps=float(lim.v_min_mps),
            v_max_mps=float(lim.v_max_mps), omega_max_dps=float(lim.omega_max_dps),
            gamma_min_deg=float(lim.gamma_min_deg), gamma_max_deg=float(lim.gamma_max_deg),
            h_min_m=float(lim.h_min_m), h_max_m=float(lim.h_max_m),
            standoff_radius_m=float(trk.standoff_radius_m), height_m=float(trk.height_m),
            height_gain=float(trk.height_gain),
            phase_gains=tuple(float(k) for k in trk.phase_gains)[: max(len(sc.uavs) - 1, 0)],
            guidance=str(getattr(trk, "guidance", "lgvf")),
            d_safe_m=float(coop.d_safe_m), d_inf_m=float(coop.d_inf_m),
            delta_d_m=float(coop.delta_d_m),
            expansion=float(av.expansion), buffer_m=float(av.buffer_m), rho=float(av.rho),
            sigma=float(av.sigma), theta_rad=float(av.theta_rad),
            rho_range=_pair(av.rho_range), sigma_range=_pair(av.sigma_range),
            theta_range_rad=_pair(av.theta_range_rad),
            moving_decay=float(av.moving_decay), method=str(av.method),
            speed_keep_band=(float(av.speed_keep_band)
                             if getattr(av, "speed_keep", False) else None),
            speed_keep_turn_cap=bool(getattr(av, "speed_keep_turn_cap", False)),
            approach_floor=float(getattr(av, "approach_floor", 1.0)),
            escape_guard=bool(getattr(av, "escape_guard", False)),
            guard_spacing=bool(getattr(av, "guard_spacing", True)),
            guard_movers=bool(getattr(av, "guard_movers", True)),
        )


def _pair(values: Any) -> tuple[float, float]:
    lo, hi = values
    return float(lo), float(hi)
