"""The team's sensing model and the trackers built on it (section 2.3, section 6 R_r).

Owns:
- `observe(rng, true_pos_m, uav_positions_m, detect_radius_m, noise_m) -> z | None`:
  the target (or a threat) is seen when its **horizontal** distance to at least one UAV
  is ≤ R_r; what the team sees is the true position plus N(0, noise_m² I₃) drawn from
  the injected Generator (one draw of three normals per observation, none when unseen,
  so a run is reproducible from the seed). The team shares what any UAV sees.
- `TargetTracker`: a `TargetEKF` stepped every ΔT. Each `step` predicts to the new time,
  fuses the observation when there is one, and returns a `TrackEstimate` (position,
  velocity, observed now or not, time since the last observation). While the target is
  unseen the estimate is the filter's prediction, so the team keeps flying it; the first
  observation after a gap corrects it (re-acquisition).
- `known_motion_path(motion, t_s, steps, dt_s)`: the same (steps, 6) prediction for an
  object whose motion the scenario declares known (`known_motion = true`): sampled from
  its `Motion` (position_m / velocity_mps), no filter.
The same `TargetTracker` class serves a moving threat whose motion is not known.
Pure: no clock (time is an argument), no I/O, randomness injected.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.estimation.ekf import EkfParams, EstimationError, TargetEKF, _finite_vector


def observe(
    rng: np.random.Generator,
    true_pos_m: Any,
    uav_positions_m: Any,
    detect_radius_m: float,
    noise_m: float,
) -> np.ndarray | None:
    """A noisy observation (3,) of `true_pos_m`, or None when no UAV is within R_r.

    uav_positions_m (N, 3) ENU; detection uses the horizontal distance only.
    """
    p = _finite_vector(true_pos_m, 3, "observe true_pos_m")
    uavs = np.asarray(uav_positions_m, dtype=np.float64)
    if uavs.ndim != 2 or uavs.shape[1] != 3:
        raise EstimationError(f"observe uav_positions_m: expected (N, 3), got {uavs.shape}")
    if not np.all(np.isfinite(uavs)):
        raise EstimationError("observe uav_positions_m: non-finite UAV position refused")
    r = float(detect_radius_m)
    s = float(noise_m)
    if not math.isfinite(r) or r < 0.0:
        raise EstimationError(f"observe detect_radius_m: must be finite and ≥ 0, got {r}")
    if not math.isfinite(s) or s < 0.0:
        raise EstimationError(f"observe noise_m: must be finite and ≥ 0, got {s}")
    if uavs.shape[0] == 0:
        return None
    d2 = np.sum((uavs[:, 0:2] - p[0:2]) ** 2, axis=1)
    if not np.any(d2 <= r * r):
        return None
    if s == 0.0:
        return p.copy()
    return p + rng.normal(0.0, s, size=3)


@dataclass(frozen=True)
class TrackEstimate:
    """What the team believes at time t_s.

    position_m / velocity_mps (3,) ENU; observed: an observation was fused at t_s;
    time_since_observation_s: inf before the first one; covariance (6, 6).
    """

    t_s: float
    position_m: np.ndarray
    velocity_mps: np.ndarray
    observed: bool
    time_since_observation_s: float
    covariance: np.ndarray


class TargetTracker:
    """An EKF fed by the sensing model, stepped once per ΔT (or at any increasing times).

    `prior_position_m` / `prior_velocity_mps` (optional): the briefed start state, used
    to initialise the filter (with the configured initial std) before the first
    observation — without it the tracker has no estimate (`step` returns None) until
    the target is first seen.
    """

    def __init__(
        self,
        params: EkfParams,
        prior_position_m: Any | None = None,
        prior_velocity_mps: Any | None = None,
    ) -> None:
        self.params = params
        self.ekf = TargetEKF(params)
        self._t_s: float | None = None
        self._last_obs_s: float | None = None
        if prior_position_m is not None:
            self.ekf.initialize(prior_position_m, prior_velocity_mps)

    @property
    def t_s(self) -> float | None:
        return self._t_s

    def _advance(self, t_s: float) -> None:
        t = float(t_s)
        if not math.isfinite(t):
            raise EstimationError(f"TargetTracker: non-finite time {t_s!r} refused")
        if self._t_s is not None:
            if t < self._t_s:
                raise EstimationError(
                    f"TargetTracker: time went back from {self._t_s} s to {t} s")
            self.ekf.predict(t - self._t_s)
        self._t_s = t

    def step(self, t_s: float, z_enu_m: Any | None) -> TrackEstimate | None:
        """Predict to t_s, fuse z (3,) when given; the estimate (None if never seen)."""
        self._advance(t_s)
        if z_enu_m is not None:
            self.ekf.update(z_enu_m)
            self._last_obs_s = float(t_s)
        return self.estimate(observed=z_enu_m is not None)

    def sense_and_step(
        self,
        rng: np.random.Generator,
        t_s: float,
        true_pos_m: Any,
        uav_positions_m: Any,
        detect_radius_m: float,
    ) -> TrackEstimate | None:
        """`observe` with the configured noise, then `step` (the emulated-run path)."""
        z = observe(rng, true_pos_m, uav_positions_m, detect_radius_m, self.params.noise_m)
        return self.step(t_s, z)

    def estimate(self, observed: bool = False) -> TrackEstimate | None:
        if not self.ekf.initialized or self._t_s is None:
            return None
        x = self.ekf.state
        since = math.inf if self._last_obs_s is None else self._t_s - self._last_obs_s
        return TrackEstimate(
            t_s=self._t_s,
            position_m=x[0:3],
            velocity_mps=x[3:6],
            observed=observed,
            time_since_observation_s=since,
            covariance=self.ekf.covariance,
        )

    def predict_path(self, steps: int, dt_s: float) -> np.ndarray:
        """(steps, 6) predicted states at t + dt, …, t + steps·dt (filter untouched)."""
        return self.ekf.predict_path(steps, dt_s)


def known_motion_path(motion: Any, t_s: float, steps: int, dt_s: float) -> np.ndarray:
    """(steps, 6) [position, velocity] of a known `Motion` at t + dt, …, t + steps·dt."""
    n = int(steps)
    if n < 0:
        raise EstimationError(f"known_motion_path: steps must be ≥ 0, got {steps}")
    t = float(t_s) + float(dt_s) * np.arange(1, n + 1, dtype=np.float64)
    out = np.empty((n, 6))
    if n == 0:
        return out
    out[:, 0:3] = np.asarray(motion.position_m(t), dtype=np.float64).reshape(n, 3)
    out[:, 3:6] = np.asarray(motion.velocity_mps(t), dtype=np.float64).reshape(n, 3)
    return out
