"""What the team knows of the world in a live run: target estimate and obstacles.

Owns the per-tick inputs of the planner that do not come from the vehicles: the
obstacles of the scenario at mission time t (the same `ObstacleState`s the headless
simulation builds), and the target estimate. In an emulated run the target's truth is
the scenario's motion and the team sees it through the scenario's sensing model (EKF
when `[estimation]` is enabled: the same estimator `companion sim` uses). An
observation or estimate received on the bus (`swarm/<mission>/target`, field runs)
takes precedence while it is fresh. The target-lost failsafe (`failsafe.target_lost`)
decides between tracking, flying the prediction and loitering. Pure apart from the
injected generator; time is an argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.runtime.failsafe import FailsafeParams, target_lost
from companion.sim import _obstacle_states as obstacle_states
from companion.sim import default_target_estimator


@dataclass(frozen=True)
class _Estimate:
    t_s: float
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray


@dataclass(frozen=True)
class TargetView:
    """The aim point for one tick: ENU position (3,), velocity (3,), and the mode of the
    target failsafe ("track", "predict", "loiter"), with the true position when known."""

    position_m: np.ndarray
    velocity_mps: np.ndarray
    mode: str
    true_position_m: np.ndarray | None


class World:
    """The scenario's world seen from a live run (one per process)."""

    def __init__(self, sc: Any, failsafe: FailsafeParams, rng: np.random.Generator,
                 *, bus_target_timeout_s: float = 2.0) -> None:
        self.sc = sc
        self.failsafe = failsafe
        self.rng = rng
        self.estimator = default_target_estimator(sc, rng)
        self.bus_target_timeout_s = bus_target_timeout_s
        self._dt = float(sc.dt_s)
        self._next_estimate_s = -math.inf
        self._estimate: _Estimate | None = None
        self._last_seen_s: float | None = None
        self._prev_refs: dict[str, np.ndarray] = {}
        self._prev_t: float | None = None
        self._obstacle_t: float | None = None
        self._obstacles: tuple = ()

    # ---- obstacles -------------------------------------------------------------------
    def obstacles(self, t_s: float) -> tuple:
        """The scenario's obstacles active at t_s (velocities as `companion sim` gives)."""
        if self._obstacle_t == t_s:
            return self._obstacles
        states, refs = obstacle_states(self.sc, t_s, self._prev_refs, self._prev_t)
        if self._prev_t is None or t_s - self._prev_t >= self._dt:
            self._prev_refs, self._prev_t = refs, t_s
        self._obstacle_t, self._obstacles = t_s, states
        return states

    # ---- target ----------------------------------------------------------------------
    def true_target(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        m = self.sc.target.motion
        return (np.asarray(m.position_m(t_s), dtype=float).reshape(3),
                np.asarray(m.velocity_mps(t_s), dtype=float).reshape(3))

    def target(self, t_s: float, uav_positions_m: np.ndarray,
               bus_target: Any | None = None) -> TargetView:
        """The target estimate for this tick. The estimator (sensing model / EKF) runs
        once per ΔT of the scenario and is extrapolated at its velocity in between."""
        true_p, true_v = self.true_target(t_s)
        if bus_target is not None and t_s - bus_target.t_s <= self.bus_target_timeout_s:
            vel = np.asarray(bus_target.velocity_enu_mps or (0.0, 0.0, 0.0), dtype=float)
            self._estimate = _Estimate(float(bus_target.t_s),
                                       np.asarray(bus_target.position_enu_m, dtype=float), vel)
            self._last_seen_s = float(bus_target.t_s)
        elif t_s >= self._next_estimate_s:
            self._next_estimate_s = t_s + self._dt
            p, v = self.estimator(t_s, true_p, true_v, np.asarray(uav_positions_m, dtype=float))
            self._estimate = _Estimate(t_s, np.asarray(p, dtype=float),
                                       np.asarray(v, dtype=float))
            if self._seen(true_p, uav_positions_m):
                self._last_seen_s = t_s
        decision = target_lost(self._estimate, self._last_seen_s, t_s, self.failsafe)
        assert decision.position_enu_m is not None and decision.velocity_enu_mps is not None
        return TargetView(np.asarray(decision.position_enu_m, dtype=float),
                          np.asarray(decision.velocity_enu_mps, dtype=float),
                          decision.mode, true_p)

    def _seen(self, true_p: np.ndarray, uav_positions_m: np.ndarray) -> bool:
        if getattr(self.sc.target, "known", False):
            return True
        d = np.hypot(*(np.asarray(uav_positions_m)[:, :2] - true_p[:2]).T)
        return bool(np.any(d <= self.sc.sensing.detect_radius_m))
