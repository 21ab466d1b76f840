"""World prediction over the rolling horizon (section 5.2): where the target and the
obstacles will be at t_k + j ΔT, j = 0..N.

Owns `Prediction` (arrays the batched rollout reads), `constant_velocity_prediction`
(everything at its snapshot velocity — the snapshot's target velocity is the EKF's
estimate), `predict_world` (known obstacle motions sampled from the scenario, and the
target on a given path, e.g. `TargetEKF.predict_path`) and `extend_prediction` (a
look-ahead beyond the horizon at the last velocities). Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Prediction:
    """Predicted world at t_k + j ΔT, j = 0..N (row 0 is now).

    target_m / target_vel_mps (N+1, 3); obstacle_m / obstacle_vel_mps (N+1, W, 3) the
    reference points and velocities of the snapshot's W real obstacles.
    """

    target_m: FloatArray
    target_vel_mps: FloatArray
    obstacle_m: FloatArray
    obstacle_vel_mps: FloatArray


def constant_velocity_prediction(snap: Any, steps: int, dt_s: float) -> Prediction:
    """Target and obstacles extrapolated at their snapshot velocities."""
    k = np.arange(steps + 1, dtype=np.float64)[:, None] * dt_s
    tp = np.asarray(snap.target_position_m, dtype=np.float64)
    tv = np.asarray(snap.target_velocity_mps, dtype=np.float64)
    obs = tuple(snap.obstacles)
    ref = np.array([o.reference_m for o in obs]).reshape(-1, 3)
    vel = np.array([o.velocity_mps for o in obs]).reshape(-1, 3)
    return Prediction(tp + k * tv, np.broadcast_to(tv, (steps + 1, 3)).copy(),
                      ref[None] + k[:, :, None] * vel[None],
                      np.broadcast_to(vel, (steps + 1,) + vel.shape).copy())


def extend_prediction(pred: Prediction, extra: int, dt_s: float) -> Prediction:
    """`pred` continued `extra` more ΔT at its last velocities (the look-ahead)."""
    if extra <= 0:
        return pred
    k = dt_s * np.arange(1, extra + 1, dtype=np.float64)[:, None]
    tv = np.broadcast_to(pred.target_vel_mps[-1], (extra, 3))
    ov = np.broadcast_to(pred.obstacle_vel_mps[-1], (extra,) + pred.obstacle_vel_mps.shape[1:])
    return Prediction(
        np.concatenate([pred.target_m, pred.target_m[-1] + k * tv]),
        np.concatenate([pred.target_vel_mps, tv]),
        np.concatenate([pred.obstacle_m, pred.obstacle_m[-1] + k[:, :, None] * ov]),
        np.concatenate([pred.obstacle_vel_mps, ov]))


def predict_world(snap: Any, steps: int, dt_s: float,
                  known_motions: dict[str, Any] | None = None,
                  target_path: FloatArray | None = None) -> Prediction:
    """Prediction over `steps` ΔT: constant velocity from the snapshot, except obstacles
    whose motion is known (`known_motions[id]` a scenario Motion: the reference point
    follows it) and the target when `target_path` (steps, 6) is given (e.g. the EKF's
    `predict_path`)."""
    pred = constant_velocity_prediction(snap, steps, dt_s)
    t = float(snap.t_s) + dt_s * np.arange(steps + 1, dtype=np.float64)
    if known_motions:
        for k, o in enumerate(tuple(snap.obstacles)):
            motion = known_motions.get(o.id)
            if motion is None or motion.is_static:
                continue
            pos = np.asarray(motion.position_m(t), dtype=np.float64).reshape(-1, 3)
            pred.obstacle_m[:, k] = o.reference_m + (pos - pos[0])
            pred.obstacle_vel_mps[:, k] = np.asarray(motion.velocity_mps(t)).reshape(-1, 3)
    if target_path is not None and steps:
        pred.target_m[1:] = target_path[:steps, :3]
        pred.target_vel_mps[1:] = target_path[:steps, 3:]
    return pred
