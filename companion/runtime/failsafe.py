"""Failsafe rules: what the team does when a peer, the bus, the leader or the target is
lost. Pure functions of (state, ages, now, params) -> decision; no clock, no I/O. The
runtime carries the decisions out. Why each rule is what it is: docs/failsafes.md.

- `link_lost`: a peer whose newest state is older than `peer_timeout_s` stops being a
  teammate and becomes a spherical obstacle at its last position extrapolated with its
  last velocity (for at most `extrapolate_max_s`), radius d_safe + k·age·|v| (capped).
- `bus_lost`: with the bus down, fly on the last team state while its freshest member is
  at most `bus_timeout_s` old, then hold.
- `select_leader`: the leader is the first vehicle in the configured order whose state
  is fresh; the others follow in order.
- `target_lost`: track while observations are fresh, fly the prediction for
  `target_predict_s` after they stop, then loiter over where the prediction ended.

All times are mission time in seconds; vectors are ENU (3,) float64.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner.obstacles import ObstacleState

Vec = NDArray[np.float64]


class Track(Protocol):
    """What a failsafe needs of a vehicle's or target's last state (e.g. a StateMsg)."""

    t_s: float
    position_enu_m: ArrayLike
    velocity_enu_mps: ArrayLike


@dataclass(frozen=True)
class FailsafeParams:
    """Thresholds of the failsafe rules (seconds, metres; `growth_k` is dimensionless)."""

    d_safe_m: float
    peer_timeout_s: float = 2.0
    bus_timeout_s: float = 5.0
    growth_k: float = 1.0
    extrapolate_max_s: float = 10.0
    radius_max_m: float = 500.0
    target_timeout_s: float = 2.0
    target_predict_s: float = 30.0

    def __post_init__(self) -> None:
        for name in ("d_safe_m", "peer_timeout_s", "bus_timeout_s", "target_timeout_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"failsafe {name} must be a finite number > 0, got {value!r}")
        for name in ("growth_k", "extrapolate_max_s", "target_predict_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ValueError(f"failsafe {name} must be a finite number >= 0, got {value!r}")
        if not self.radius_max_m >= self.d_safe_m:
            raise ValueError(f"failsafe radius_max_m ({self.radius_max_m}) must be >= "
                             f"d_safe_m ({self.d_safe_m})")

    @classmethod
    def from_config(cls, cfg: Any, d_safe_m: float, **extra: float) -> FailsafeParams:
        """From a run config's failsafe section (companion.runtime.config.FailsafeConfig)
        and the scenario's d_safe: peer_state_timeout_s, bus_lost_hold_s and
        target_lost_predict_s map onto the rules; `extra` sets the rest."""
        return cls(d_safe_m=d_safe_m, peer_timeout_s=cfg.peer_state_timeout_s,
                   bus_timeout_s=cfg.bus_lost_hold_s,
                   target_predict_s=cfg.target_lost_predict_s, **extra)


def _vec(x: ArrayLike) -> Vec:
    return np.asarray(x, dtype=np.float64).reshape(3)


# ---- a peer's link lost ----------------------------------------------------------------

@dataclass(frozen=True)
class PeerDecision:
    """Which peers are teammates (fresh) and which are obstacles (lost), sorted by id."""

    fresh: tuple[str, ...]
    lost: tuple[str, ...]
    obstacles: tuple[ObstacleState, ...]


def lost_peer_obstacle(vehicle_id: str, last: Track, now_s: float,
                       params: FailsafeParams) -> ObstacleState:
    """The sphere a lost peer becomes: centre p + v·min(age, extrapolate_max_s), moving
    with v until then (still after), radius min(radius_max, d_safe + k·age·|v|)."""
    age_s = max(0.0, now_s - last.t_s)
    p, v = _vec(last.position_enu_m), _vec(last.velocity_enu_mps)
    moving = age_s < params.extrapolate_max_s
    center = p + v * min(age_s, params.extrapolate_max_s)
    speed = float(np.linalg.norm(v))
    radius = min(params.radius_max_m, params.d_safe_m + params.growth_k * age_s * speed)
    return ObstacleState(id=f"lost-{vehicle_id}", shape="sphere", reference_m=center,
                         velocity_mps=v if moving else np.zeros(3), radius_m=radius)


def link_lost(peers: Mapping[str, Track], now_s: float, params: FailsafeParams) -> PeerDecision:
    """Split the peers' last states into fresh teammates and lost ones (as obstacles).

    A peer is lost when its newest state is older than `peer_timeout_s` (judged from the
    message time); a state from the future (clock skew) counts as fresh.
    """
    fresh, lost, obstacles = [], [], []
    for vid in sorted(peers):
        last = peers[vid]
        if now_s - last.t_s > params.peer_timeout_s:
            lost.append(vid)
            obstacles.append(lost_peer_obstacle(vid, last, now_s, params))
        else:
            fresh.append(vid)
    return PeerDecision(tuple(fresh), tuple(lost), tuple(obstacles))


# ---- the bus lost ----------------------------------------------------------------------

@dataclass(frozen=True)
class BusDecision:
    """`action`: "normal" (bus up), "continue" (bus down, team state still fresh), "hold"."""

    action: str
    team_age_s: float
    reason: str


def bus_lost(connected: bool, peer_ages_s: Mapping[str, float],
             params: FailsafeParams) -> BusDecision:
    """What to do about the bus. `peer_ages_s`: every expected peer's state age
    (`math.inf` if never heard). The team state is as fresh as its freshest member."""
    team_age = min(peer_ages_s.values(), default=0.0)
    if connected:
        return BusDecision("normal", team_age, "bus connected")
    if not peer_ages_s:
        return BusDecision("continue", team_age, "bus down, but no peers to hear from")
    if team_age <= params.bus_timeout_s:
        return BusDecision("continue", team_age,
                           f"bus down; team state {team_age:.2f} s old <= {params.bus_timeout_s} s")
    return BusDecision("hold", team_age,
                       f"bus down; team state {team_age:.2f} s old > {params.bus_timeout_s} s")


# ---- the leader lost -------------------------------------------------------------------

@dataclass(frozen=True)
class LeaderDecision:
    """`leader` (None if nobody is fresh), the live team in planning order (leader
    first), and the vehicles skipped as lost."""

    leader: str | None
    order: tuple[str, ...]
    lost: tuple[str, ...]


def select_leader(order: Sequence[str], ages_s: Mapping[str, float],
                  params: FailsafeParams, self_id: str | None = None) -> LeaderDecision:
    """The first vehicle of `order` whose state is fresh (age <= peer_timeout_s) leads.

    `self_id` is always fresh to itself. A vehicle with no age is lost. Every node that
    sees the same ages picks the same leader; an old leader that comes back leads again.
    """
    if len(set(order)) != len(order):
        raise ValueError(f"leader order has repeated ids: {list(order)}")

    def fresh(vid: str) -> bool:
        return vid == self_id or ages_s.get(vid, math.inf) <= params.peer_timeout_s

    live = tuple(v for v in order if fresh(v))
    lost = tuple(v for v in order if not fresh(v))
    return LeaderDecision(live[0] if live else None, live, lost)


# ---- the target lost -------------------------------------------------------------------

@dataclass(frozen=True)
class TargetDecision:
    """`mode`: "track", "predict", "loiter" or "none" (never estimated); where to aim
    (ENU position and velocity, None for "none") and how old the last observation is."""

    mode: str
    position_enu_m: Vec | None
    velocity_enu_mps: Vec | None
    observation_age_s: float


def target_lost(estimate: Track | None, last_observation_t_s: float | None, now_s: float,
                params: FailsafeParams) -> TargetDecision:
    """Aim point for the standoff tracking, from the last estimate (constant velocity).

    - observation age <= target_timeout_s: "track" the estimate, extrapolated to now;
    - up to target_timeout_s + target_predict_s: "predict" (same extrapolation, flown
      without new observations);
    - after that: "loiter" over the point where the prediction ended, velocity zero.
    """
    if estimate is None:
        return TargetDecision("none", None, None, math.inf)
    obs_t = estimate.t_s if last_observation_t_s is None else last_observation_t_s
    obs_age = now_s - obs_t
    p, v = _vec(estimate.position_enu_m), _vec(estimate.velocity_enu_mps)
    give_up_s = obs_t + params.target_timeout_s + params.target_predict_s
    if now_s <= give_up_s:
        mode = "track" if obs_age <= params.target_timeout_s else "predict"
        return TargetDecision(mode, p + v * (now_s - estimate.t_s), v, obs_age)
    end = p + v * max(0.0, give_up_s - estimate.t_s)
    return TargetDecision("loiter", end, np.zeros(3), obs_age)
