"""The rolling search's settings: `RollingConfig` (the search's size and schedule, the
weights of J and its penalties, the optional variables and rules of docs/rolling.md) and
`MODES` (joint or leader first), each field checked on construction. Re-exported by
`companion.planner.rolling`; the decisions behind the defaults are in docs/rolling.md.
"""
from __future__ import annotations

from dataclasses import dataclass

MODES = ("leader_first", "joint")


@dataclass(frozen=True)
class RollingConfig:
    """Search and cost settings (weights w1..w4 of J, penalty for violations)."""

    horizon: int = 5
    population: int = 48
    iterations: int = 1
    elite: int = 8
    substeps: int = 2
    mode: str = "joint"
    w_lyapunov: float = 1.0
    w_turn: float = 1.0
    w_gamma: float = 1.0
    w_gamma_abs: float = 1.0
    w_speed: float = 0.2
    w_near_limits: float = 0.0
    turn_soft: float = 0.65
    speed_soft_mps: float = 3.5
    penalty: float = 1e3
    gamma_margin: float = 1.05
    margin_soft: float = 100.0
    spacing_margin_m: float = 0.0
    max_obstacles_per_uav: int = 2
    probe_length_m: float = 2500.0
    probe_step_m: float = 200.0
    probe_with_lgvf: bool = False
    w_probe_progress: float = 10.0
    probe_penalty: float = 10.0
    theta_grid: int = 8
    hold_margin: float = 0.0
    follow_lead: bool = True
    # τ of the hand-back to the defaults of an obstacle no longer searched (rolling_release)
    release_s: float = 5.0
    init_std: float = 0.25
    min_std: float = 0.03
    blockwise: bool = True
    speed_scale_range: tuple[float, float] = (1.0, 1.0)
    w_speed_scale: float = 0.0
    # f of the approach-weighted hand-over searched per UAV within (lo, hi) (handover.py;
    # lo = hi: not searched, PlannerParams.approach_floor flies)
    approach_floor_range: tuple[float, float] = (1.0, 1.0)
    tune_virtual: bool = False
    share_theta: bool = False
    # θ only level (−π, 0, π) on obstacles spanning the altitude band (rolling_level)
    level_full_height: bool = True
    w_cohesion: float = 100.0
    cohesion_fraction: float = 0.9
    # None: d_inf / (2 v0), the time a pair flying apart at cruise speed takes to open d_inf
    cohesion_lookahead_s: float | None = None
    cohesion_abeam: bool = False
    cohesion_cap: bool = True
    seed: int = 0

    def __post_init__(self) -> None:
        if int(self.horizon) != self.horizon or self.horizon < 1:
            raise ValueError(f"RollingConfig.horizon must be an integer ≥ 1, got {self.horizon}")
        if self.mode not in MODES:
            raise ValueError(f"RollingConfig.mode must be one of {MODES}, got {self.mode!r}")
        if self.population < 2 or self.iterations < 1 or not 1 <= self.elite <= self.population:
            raise ValueError("RollingConfig: need population ≥ 2, iterations ≥ 1, "
                             "1 ≤ elite ≤ population")
        if self.substeps < 1:
            raise ValueError(f"RollingConfig.substeps must be ≥ 1, got {self.substeps}")
        if self.probe_length_m < 0 or not self.probe_step_m > 0 or self.theta_grid < 0:
            raise ValueError("RollingConfig: need probe_length_m ≥ 0, probe_step_m > 0, "
                             "theta_grid ≥ 0")
        lo_v, hi_v = self.speed_scale_range
        if not 0.0 < lo_v <= 1.0 <= hi_v:
            raise ValueError(f"RollingConfig.speed_scale_range must be (lo, hi) with "
                             f"0 < lo ≤ 1 ≤ hi, got {self.speed_scale_range!r}")
        lo_f, hi_f = self.approach_floor_range
        if not 0.0 < lo_f <= hi_f <= 1.0:
            raise ValueError(f"RollingConfig.approach_floor_range must be (lo, hi) with "
                             f"0 < lo ≤ hi ≤ 1, got {self.approach_floor_range!r}")
        if self.w_cohesion < 0 or (self.cohesion_lookahead_s is not None
                                   and self.cohesion_lookahead_s < 0):
            raise ValueError("RollingConfig: need w_cohesion ≥ 0 and cohesion_lookahead_s "
                             f"≥ 0 (or None), got {self.w_cohesion}, "
                             f"{self.cohesion_lookahead_s}")
        if self.hold_margin < 0:
            raise ValueError(f"RollingConfig.hold_margin must be ≥ 0, got {self.hold_margin}")
        if not self.release_s >= 0:
            raise ValueError(f"RollingConfig.release_s must be ≥ 0, got {self.release_s}")
