"""The scenario as frozen values (docs/interfaces.md, `companion.scenario`).

Plain Python floats, tuples for vectors, no config-library objects. Defaults are the
paper's Table 2 values (and the spec example where Table 2 is silent); the loader fills
them in, so every field here is always set after loading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from companion.scenario.motion import Motion

SHAPES = ("sphere", "cylinder", "cone", "box", "superquadric")


@dataclass(frozen=True)
class Origin:
    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


@dataclass(frozen=True)
class Limits:
    """Eq. (3); speeds are horizontal speeds."""

    v0_mps: float = 50.0
    v_min_mps: float = 30.0
    v_max_mps: float = 70.0
    omega_max_dps: float = 30.0
    gamma_min_deg: float = -30.0
    gamma_max_deg: float = 30.0
    h_min_m: float = 200.0
    h_max_m: float = 3000.0


@dataclass(frozen=True)
class Tracking:
    """LGVF, section 3; `guidance = "goal"` is a project extension (sink flow to target)."""

    standoff_radius_m: float = 500.0
    height_m: float = 500.0
    height_gain: float = 0.01
    phase_gains: tuple[float, ...] = (0.005, 0.008)
    guidance: str = "lgvf"


@dataclass(frozen=True)
class Cooperation:
    d_safe_m: float = 100.0
    d_inf_m: float = 2000.0
    delta_d_m: float = 200.0


@dataclass(frozen=True)
class Avoidance:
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
    # project extension (docs/scenario-extensions.md): the speed-keeping modulation,
    # PlannerParams.speed_keep_band / speed_keep_turn_cap; off by default
    speed_keep: bool = False
    speed_keep_band: float = 0.0
    speed_keep_turn_cap: bool = False
    # project extension: the approach-weighted hand-over (PlannerParams.approach_floor;
    # 1: the paper's Table 1 weights, off)
    approach_floor: float = 1.0
    # project extension: overlapping static cylinders as one model for the planner
    # (companion/planner/merge.py; off: every obstacle its own model, as the paper)
    merge_overlaps: bool = False
    # project extension: the escape guard (companion/planner/escape_guard.py; on by
    # default since the sixteenth session, docs/scenario-extensions.md; off: the paper's
    # planner alone)
    escape_guard: bool = True
    # project extension: creases the escape guard refused are closed in what the guidance
    # sees (companion/planner/closures.py; needs escape_guard: the loader's default is
    # escape_guard's value; off: never merged)
    close_creases: bool = True
    # project extension: a guarded UAV prefers the escapes that keep d_safe from its
    # team-mates (escape_guard.spacing_scores; only with escape_guard; off: team-mates
    # ignored by the guard)
    guard_spacing: bool = True
    # project extension: the escape guard keeps an escape from each moving threat where it
    # is now, as well as from the static obstacles (escape_guard.py; only with
    # escape_guard; off: moving threats left to the IIFDS flow, as before)
    guard_movers: bool = True


@dataclass(frozen=True)
class Rolling:
    horizon: int = 5
    enabled: bool = True
    # project extension: τ (s) of the hand-back to the defaults of an obstacle no longer
    # searched (RollingConfig.release_s; docs/scenario-extensions.md)
    release_s: float = 5.0


@dataclass(frozen=True)
class Sensing:
    detect_radius_m: float = 2000.0
    noise_m: float = 0.0
    seed: int = 1


@dataclass(frozen=True)
class Estimation:
    """Project extension: the target filter (docs/scenario-extensions.md)."""

    enabled: bool = True
    model: str = "cv"
    process_noise_mps2: float = 1.0
    init_pos_std_m: float = 50.0
    init_vel_std_mps: float = 20.0
    # the team is briefed with the target's start velocity as well as its position (the
    # filter's prior; false: velocity 0, both ± the init stds; docs/estimation.md)
    brief_velocity: bool = False


@dataclass(frozen=True)
class UavSpec:
    id: str
    start_m: tuple[float, float, float]
    heading_deg: float = 0.0


@dataclass(frozen=True)
class TargetSpec:
    """The target; `known` (extension): the team is told its true motion (else sensed)."""

    motion: Motion
    known: bool = False


@dataclass(frozen=True)
class ObstacleSpec:
    """One obstacle; `motion` moves its reference point (center, or base for
    cylinder/cone). Present for start_s ≤ t < end_s (None = unbounded).
    `known_motion` (extension): the planner is told its velocity (else it predicts it)."""

    id: str
    shape: str
    motion: Motion
    radius_m: float | None = None
    height_m: float | None = None
    size_m: tuple[float, float, float] | None = None
    exponents: tuple[float, float, float] | None = None
    start_s: float | None = None
    end_s: float | None = None
    known_motion: bool = True

    def active(self, t: float) -> bool:
        """True while the obstacle exists at time t (s)."""
        if self.start_s is not None and t < self.start_s:
            return False
        return not (self.end_s is not None and t >= self.end_s)

    @property
    def is_static(self) -> bool:
        return self.motion.is_static


@dataclass(frozen=True)
class Scenario:
    name: str
    duration_s: float
    dt_s: float
    origin: Origin
    limits: Limits
    tracking: Tracking
    cooperation: Cooperation
    avoidance: Avoidance
    rolling: Rolling
    sensing: Sensing
    estimation: Estimation
    uavs: tuple[UavSpec, ...]
    target: TargetSpec
    obstacles: tuple[ObstacleSpec, ...]
    source: str = field(default="<string>", compare=False)
