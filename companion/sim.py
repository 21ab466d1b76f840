"""Headless lockstep simulation: the planner flying ideal kinematics under eq. (3).

Owns `simulate(sc, ...) -> RunResult` and the target-estimator hooks. No clock enters
the maths: time advances by the scenario's ΔT = dt_s, split into K sub-steps
(K = ceil(v_max·ΔT / 10 m), so no sub-step moves more than ~10 m). At each sub-step the
team snapshot is built on the newest state (UAVs, target estimate, obstacles at that
time), `Planner.step(snap, ΔT/K)` returns flyable velocities (the eq. (3) filter is the
planner's) and every UAV moves with its velocity over the sub-step; obstacles and the
target move by their `Motion`. One sample per ΔT is recorded (t = 0 included), with the
planning time of the ΔT that produced it. The one measurement is `time.perf_counter`
around the planner calls (planning_ms); it never feeds back into the maths.

Hooks:
- `target_estimator(t_s, true_position_m, true_velocity_mps, uav_positions_m)` →
  `(position_m (3,), velocity_mps (3,))`, called once per ΔT; within a ΔT the estimate
  is extrapolated at its velocity. Default: `default_target_estimator(sc, rng)`.
- `settings_fn(snapshot) -> AvoidanceSettings | None`: the rolling optimiser, called once
  per ΔT on the snapshot at the start of the ΔT; its settings hold for the K sub-steps
  (it is called again within the ΔT only if an obstacle appears or leaves).
  Default: `companion.planner.rolling.make_settings_fn` when `rolling.enabled`, with
  the target predicted on its true motion (known target) or by the EKF (`EkfTarget`);
  none (the scenario's fixed ρ, σ, θ) when it is disabled.

Obstacles are sensed perfectly (position at every sub-step); their velocity is the true
one when `known_motion`, else the finite difference over the last ΔT (zero at first).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace
from typing import Any, Protocol

import numpy as np

from companion.guard_log import GuardLog
from companion.metrics import ObstacleTrack, RunData, TargetTrack, UavTrack

#: A sub-step moves at most about this far at v_max (m).
SUBSTEP_M = 10.0

RunResult = RunData  # the run in memory: what write_run writes and read_run reads


class TargetEstimator(Protocol):
    def __call__(self, t_s: float, true_position_m: np.ndarray, true_velocity_mps: np.ndarray,
                 uav_positions_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


class KnownTarget:
    """The team is told the target's true state (scenario `target.known = true`)."""

    def __call__(self, t_s, true_position_m, true_velocity_mps, uav_positions_m):
        return np.array(true_position_m, dtype=float), np.array(true_velocity_mps, dtype=float)


class SensedTruth:
    """The true state while some UAV is within detect_radius_m horizontally; when none
    is, the last seen state extrapolated at its velocity. At t = 0 the team is briefed
    with the target's start state (so it has something to fly to)."""

    def __init__(self, detect_radius_m: float) -> None:
        self.detect_radius_m = float(detect_radius_m)
        self._last: tuple[float, np.ndarray, np.ndarray] | None = None

    def __call__(self, t_s, true_position_m, true_velocity_mps, uav_positions_m):
        p = np.array(true_position_m, dtype=float)
        v = np.array(true_velocity_mps, dtype=float)
        d = np.hypot(*(np.asarray(uav_positions_m)[:, :2] - p[:2]).T)
        if self._last is None or np.any(d <= self.detect_radius_m):
            self._last = (float(t_s), p, v)
            return p, v
        t0, p0, v0 = self._last
        return p0 + v0 * (t_s - t0), v0.copy()


class EkfTarget:
    """companion.estimation's TargetTracker (EKF + sensing model with the scenario's
    detect radius and noise), briefed with the start position (no velocity)."""

    def __init__(self, sc: Any, rng: np.random.Generator) -> None:
        from companion.estimation import EkfParams, TargetTracker

        self.rng = rng
        self.radius_m = float(sc.sensing.detect_radius_m)
        start = np.asarray(sc.target.motion.position_m(0.0), dtype=float)
        v0 = (np.asarray(sc.target.motion.velocity_mps(0.0), dtype=float).reshape(3)
              if getattr(sc.estimation, "brief_velocity", False) else None)
        self.tracker = TargetTracker(EkfParams.from_scenario(sc), prior_position_m=start,
                                     prior_velocity_mps=v0)

    def __call__(self, t_s, true_position_m, true_velocity_mps, uav_positions_m):
        est = self.tracker.sense_and_step(self.rng, t_s, true_position_m, uav_positions_m,
                                          self.radius_m)
        return np.array(est.position_m, dtype=float), np.array(est.velocity_mps, dtype=float)


def default_target_estimator(sc: Any, rng: np.random.Generator) -> TargetEstimator:
    """`target.known` → KnownTarget; `[estimation] enabled` → EkfTarget; else SensedTruth."""
    if getattr(sc.target, "known", False):
        return KnownTarget()
    if getattr(sc.estimation, "enabled", False):
        return EkfTarget(sc, rng)
    return SensedTruth(sc.sensing.detect_radius_m)


def default_settings_fn(sc: Any, estimator: Any) -> Callable[[Any], Any] | None:
    """The rolling optimiser of section 5.2 when the scenario enables it, else None."""
    if not sc.rolling.enabled:
        return None
    from companion.estimation import known_motion_path
    from companion.planner.rolling import make_settings_fn

    predictor = None
    if isinstance(estimator, KnownTarget):
        def predictor(t_s, steps, dt_s):
            return known_motion_path(sc.target.motion, t_s, steps, dt_s)
    elif isinstance(estimator, EkfTarget):
        def predictor(t_s, steps, dt_s):  # the tracker has just been stepped to t_s
            return estimator.tracker.predict_path(steps, dt_s)
    return make_settings_fn(sc, target_predictor=predictor)


def substeps(sc: Any) -> int:
    """K = ceil(v_max·ΔT / SUBSTEP_M), at least 1."""
    return max(1, math.ceil(sc.limits.v_max_mps * sc.dt_s / SUBSTEP_M - 1e-9))


def _obstacle_states(sc: Any, t_s: float, prev_ref: dict[str, np.ndarray],
                     prev_t: float | None) -> tuple[tuple, dict[str, np.ndarray]]:
    from companion.planner.obstacles import ObstacleState

    states = []
    refs = {}
    for spec in sc.obstacles:
        if not spec.active(t_s):
            continue
        ref = np.asarray(spec.motion.position_m(t_s), dtype=float).reshape(3)
        refs[spec.id] = ref
        if spec.is_static:
            vel = np.zeros(3)
        elif getattr(spec, "known_motion", True):
            vel = np.asarray(spec.motion.velocity_mps(t_s), dtype=float).reshape(3)
        elif spec.id in prev_ref and prev_t is not None and t_s > prev_t:
            vel = (ref - prev_ref[spec.id]) / (t_s - prev_t)
        else:
            vel = np.zeros(3)
        states.append(ObstacleState(id=spec.id, shape=spec.shape, reference_m=ref,
                                    velocity_mps=vel, radius_m=spec.radius_m,
                                    height_m=spec.height_m, size_m=spec.size_m,
                                    exponents=spec.exponents))
    return tuple(states), refs


def crease_closures(sc: Any) -> Any:
    """A fresh `CreaseClosures` for one run when `avoidance.close_creases` (with the
    escape guard: it closes only what the guard refused), else None."""
    av = sc.avoidance
    if not (getattr(av, "close_creases", False) and getattr(av, "escape_guard", False)):
        return None
    from companion.planner.closures import CreaseClosures

    return CreaseClosures(sc.avoidance.expansion, sc.avoidance.buffer_m)


def guidance_obstacles(sc: Any, states: tuple[Any, ...], closures: Any = None
                       ) -> tuple[Any, ...]:
    """The obstacles as the guidance sees them: `states` (the true shapes, which the
    escape guard judges) with `avoidance.merge_overlaps` applied, then the creases
    `closures` (a `CreaseClosures` or None) has closed."""
    if getattr(sc.avoidance, "merge_overlaps", False):
        from companion.planner.merge import merge_overlapping

        states = merge_overlapping(states, sc.avoidance.expansion, sc.avoidance.buffer_m)
    return closures.view(states) if closures is not None else states


def simulate(sc: Any, *, horizon: int | None = None,
             progress: Callable[[int, int], None] | None = None,
             rng: np.random.Generator | None = None,
             target_estimator: TargetEstimator | None = None,
             settings_fn: Callable[[Any], Any] | None = None) -> RunResult:
    """Fly the scenario for duration_s; returns the run (the scenario as run included).

    horizon: overrides `rolling.horizon` (recorded in the returned scenario). settings_fn:
    None follows the scenario (see the module docstring). progress:
    called as progress(done_samples, total_samples) after every ΔT. rng: the sensing
    noise generator (default: seeded from `sensing.seed`).
    """
    from companion.planner.params import PlannerParams
    from companion.planner.planner import Planner, TeamSnapshot

    if horizon is not None:
        sc = replace(sc, rolling=replace(sc.rolling, horizon=int(horizon)))
    rng = rng if rng is not None else np.random.default_rng(sc.sensing.seed)
    estimator = target_estimator or default_target_estimator(sc, rng)
    if settings_fn is None:
        settings_fn = default_settings_fn(sc, estimator)
    planner = Planner(PlannerParams.from_scenario(sc))
    closures = crease_closures(sc)
    guard_log = GuardLog([u.id for u in sc.uavs]) if sc.avoidance.escape_guard else None

    dt = float(sc.dt_s)
    n_samples = int(math.floor(sc.duration_s / dt + 1e-9)) + 1
    k_sub = substeps(sc)
    h = dt / k_sub
    ids = [u.id for u in sc.uavs]
    n = len(ids)
    v0 = sc.limits.v0_mps

    pos = np.array([u.start_m for u in sc.uavs], dtype=float)
    psi = np.radians([u.heading_deg for u in sc.uavs])
    vel = np.stack([v0 * np.cos(psi), v0 * np.sin(psi), np.zeros(n)], axis=1)

    P = np.empty((n_samples, n, 3))
    V = np.empty((n_samples, n, 3))
    plan_ms = np.full(n_samples, np.nan)
    t_grid = dt * np.arange(n_samples)
    tgt_true = np.asarray(sc.target.motion.position_m(t_grid), dtype=float).reshape(-1, 3)
    tgt_vel = np.asarray(sc.target.motion.velocity_mps(t_grid), dtype=float).reshape(-1, 3)
    tgt_est = np.full((n_samples, 3), np.nan)
    obs_ids = [o.id for o in sc.obstacles]
    obs_pos = {oid: np.full((n_samples, 3), np.nan) for oid in obs_ids}
    for o in sc.obstacles:
        obs_pos[o.id][:] = np.asarray(o.motion.position_m(t_grid), dtype=float).reshape(-1, 3)

    prev_ref: dict[str, np.ndarray] = {}
    prev_t: float | None = None
    for k in range(n_samples):
        t_k = float(t_grid[k])
        P[k], V[k] = pos, vel
        est_p, est_v = estimator(t_k, tgt_true[k], tgt_vel[k], pos.copy())
        tgt_est[k] = est_p
        if progress is not None:
            progress(k + 1, n_samples)
        if k == n_samples - 1:
            break
        # velocity estimates of unknown-motion obstacles: over the last ΔT
        _, refs_k = _obstacle_states(sc, t_k, prev_ref, prev_t)
        step_prev, step_prev_t = prev_ref, prev_t
        prev_ref, prev_t = refs_k, t_k
        spent = 0.0
        settings = None
        settings_ids: tuple[str, ...] = ()
        for j in range(k_sub):
            t_j = t_k + j * h
            true_obstacles, _ = _obstacle_states(sc, t_j, step_prev, step_prev_t)
            obstacles = guidance_obstacles(sc, true_obstacles, closures)
            snap = TeamSnapshot(t_s=t_j, positions_m=pos.copy(), velocities_mps=vel.copy(),
                                target_position_m=est_p + est_v * (t_j - t_k),
                                target_velocity_mps=est_v.copy(), obstacles=obstacles)
            t0 = time.perf_counter()
            ids_j = tuple(o.id for o in obstacles)
            if settings_fn is not None and (j == 0 or ids_j != settings_ids):
                # once per ΔT, and again if an obstacle appears / leaves inside the ΔT
                # (the settings are per obstacle of the snapshot) or a crease closes
                settings, settings_ids = settings_fn(snap), ids_j
            step = planner.step(snap, h, settings, guard_obstacles=true_obstacles)
            spent += time.perf_counter() - t0
            if closures is not None and "escape_guard" in step.info:
                closures.note(true_obstacles, snap.positions_m, step.info["escape_guard"])
            if guard_log is not None:
                guard_log.note(step.info, ids, t_j, h)
            vel = np.asarray(step.velocity_mps, dtype=float).reshape(n, 3)
            if not np.all(np.isfinite(vel)):
                raise FloatingPointError(f"simulate: planner returned a non-finite velocity "
                                         f"at t = {t_j:.3f} s: {vel.tolist()}")
            pos = pos + vel * h
        plan_ms[k + 1] = spent * 1e3

    uavs = {uid: UavTrack(t_s=t_grid.copy(), position_m=P[:, i].copy(),
                          velocity_mps=V[:, i].copy(), planning_ms=plan_ms.copy())
            for i, uid in enumerate(ids)}
    target = TargetTrack(t_s=t_grid.copy(), true_m=tgt_true, estimate_m=tgt_est)
    obstacle_tracks = {oid: ObstacleTrack(t_s=t_grid.copy(), position_m=obs_pos[oid])
                       for oid in obs_ids}
    return RunData(scenario=sc, uavs=uavs, target=target, obstacles=obstacle_tracks,
                   guard=None if guard_log is None else guard_log.summary())
