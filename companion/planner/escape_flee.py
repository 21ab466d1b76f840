"""Fleeing a moving threat: what the escape guard keeps, besides an escape, from a threat
that can reach a UAV.

Owns `flee_paths`, `flee_scores` (headless), `lagged_flee_scores` (live: with the
vehicle's lags) and `flee_candidates`, used by companion/planner/escape_guard.py
(docs/iifds.md, "Fleeing a threat").
The guard's escapes end on a circle flown at v_min for ever; a moving threat swallows
that circle, so judged on the threat's snapshot alone the guard let threats close in
until no circle was left, then kept the UAV circling at v_min while the threat swept
over it. A *flee* after a candidate is: the candidate for dt, then a level turn at v_min
and ω_max (the shorter way) to one of FLEE_HEADINGS directions, then straight at v_max,
each threat moving on its velocity, the static obstacles where they are. A candidate's
flee score is its best flee's least margin over the horizon: the guard sends a command
only if it is ≥ 0, and the candidate with the largest when none keeps an escape. Pure
numpy: no state, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner import kernels_distance
from companion.planner.escape_lagged import _wrap, fly_tick
from companion.planner.escape_paths import _distances, _min_distances

FloatArray = NDArray[np.float64]

#: directions a flee may end on, evenly spaced round the horizontal
FLEE_HEADINGS = 12
#: samples of a flee over the horizon
FLEE_SAMPLES = 25


def _least(obstacles: Sequence[Any], points: FloatArray, times: FloatArray,
           compiled_movers: bool = False) -> FloatArray:
    """The least true-surface distance (...) of points (..., 3) reached at times (...):
    the static obstacles compiled where they can be (`_min_distances`), the moving ones
    shifted by their velocity × time (compiled_movers: the shifted points through the
    compiled kernel too, for the shapes it computes: the live guard's path)."""
    still = [o for o in obstacles if not np.any(o.velocity_mps)]
    moving = [o for o in obstacles if np.any(o.velocity_mps)]
    out = np.full(points.shape[:-1], np.inf)
    if still:
        out = _min_distances(still, points, times)
    if compiled_movers:
        rest = []
        for o in moving:
            field = kernels_distance.pack([o], frozen=True)
            if field is None:
                rest.append(o)
                continue
            q = points - times[..., None] * o.velocity_mps
            out = np.minimum(out, kernels_distance.static_min_distance_m(field, q))
        moving = rest
    if moving:
        out = np.minimum(out, _distances(moving, points, times).min(axis=0))
    return out


def flee_candidates(v_prev: FloatArray, dt_s: float, omega_rad_s: float, v_max_mps: float,
                    n_headings: int) -> FloatArray:
    """Level commands at v_max (n_headings, 3) at the headings ψ_prev ± up to ω_max·dt
    (the guard's headings; eq. (3) lets the speed go up to v_max)."""
    psi0 = math.atan2(v_prev[1], v_prev[0])
    turn = omega_rad_s * dt_s
    heads = psi0 + np.linspace(-turn, turn, n_headings)
    return np.stack([v_max_mps * np.cos(heads), v_max_mps * np.sin(heads),
                     np.zeros(n_headings)], axis=1)


def flee_paths(p: FloatArray, cand: FloatArray, dt_s: float, v_min: float, v_max: float,
               omega: float, horizon_s: float) -> tuple[FloatArray, FloatArray]:
    """The flees after candidates cand (K, 3) from p (3,): points (K, H, S, 3) at times
    (S,) from now, H = FLEE_HEADINGS end headings, S = FLEE_SAMPLES instants in
    [dt, dt + horizon_s]. Level after the candidate's step."""
    p1 = p + cand * dt_s                                           # (K, 3)
    psi = np.arctan2(cand[:, 1], cand[:, 0])                       # (K,)
    ends = 2.0 * math.pi * np.arange(FLEE_HEADINGS) / FLEE_HEADINGS
    delta = _wrap(ends[None, :] - psi[:, None])                    # (K, H)
    sign = np.where(delta >= 0.0, 1.0, -1.0)
    tau = np.abs(delta) / omega                                    # turn time (K, H)
    s = np.linspace(0.0, horizon_s, FLEE_SAMPLES)                  # (S,) after the step
    s_turn = np.minimum(s[None, None, :], tau[..., None])          # (K, H, S)
    heading = psi[:, None, None] + sign[..., None] * omega * s_turn
    r = v_min / omega
    x = r * sign[..., None] * (np.sin(heading) - np.sin(psi)[:, None, None])
    y = -r * sign[..., None] * (np.cos(heading) - np.cos(psi)[:, None, None])
    run = v_max * np.maximum(s[None, None, :] - tau[..., None], 0.0)
    x = x + run * np.cos(ends)[None, :, None]
    y = y + run * np.sin(ends)[None, :, None]
    pts = np.empty(x.shape + (3,))
    pts[..., 0] = p1[:, 0, None, None] + x
    pts[..., 1] = p1[:, 1, None, None] + y
    pts[..., 2] = p1[:, 2, None, None]
    return pts, dt_s + s


def flee_scores(p: FloatArray, cand: FloatArray, dt_s: float, limits: Any,
                obstacles: Sequence[Any], thr: float, horizon_s: float) -> FloatArray:
    """Per candidate (K,): its best flee's least true-surface distance to any obstacle,
    less thr (moving obstacles at their velocity), the candidate's own step included."""
    pts, times = flee_paths(p, cand, dt_s, limits.v_min_mps, limits.v_max_mps,
                            limits.omega_max_rad_s, horizon_s)
    step = p + cand[:, None, :] * (dt_s * np.linspace(0.0, 1.0, 5))[None, :, None]
    d_step = _least(obstacles, step, np.broadcast_to(
        dt_s * np.linspace(0.0, 1.0, 5), step.shape[:-1])).min(axis=1)         # (K,)
    d_flee = _least(obstacles, pts, np.broadcast_to(times, pts.shape[:-1])
                    ).min(axis=2)                                               # (K, H)
    return np.minimum(d_step, d_flee.max(axis=1)) - thr


#: samples of a lagged flee (live guard) over the horizon: its Euler steps too
LAGGED_SAMPLES = 27


def lagged_flee_scores(p: FloatArray, v_now: FloatArray, cand: FloatArray, dt_s: float,
                       limits: Any, resp: Any, obstacles: Sequence[Any], thr: float,
                       horizon_s: float, start: Any = None) -> FloatArray:
    """`flee_scores` for the live guard: the vehicle (escape_lagged.VehicleResponse)
    flies the latency and one tick of each candidate with its lags (`fly_tick`), then
    the flee: the turn to each end heading at the escapes' turn rate while its speed
    slows towards v_min (the speed lag and acceleration limit), then straight on while
    it speeds up towards v_max; Euler steps of horizon_s / (LAGGED_SAMPLES − 1), level.
    start: `latency_state`'s result, computed once."""
    pos, spd, psi, _ = fly_tick(p, v_now, cand, limits, resp, start=start)
    t0 = resp.latency_s + resp.tick_s
    w = resp.turn_rate_rad_s(limits.omega_max_rad_s, dt_s)
    v_min, v_max, a, tau = limits.v_min_mps, limits.v_max_mps, resp.accel_max_mps2, resp.tau_v_s
    ends = 2.0 * math.pi * np.arange(FLEE_HEADINGS) / FLEE_HEADINGS
    delta = _wrap(ends[None, :] - psi[:, None])                     # (K, H)
    sign = np.where(delta >= 0.0, 1.0, -1.0)
    left = np.abs(delta)
    head = np.broadcast_to(psi[:, None], delta.shape).copy()
    v = np.broadcast_to(spd[:, None], delta.shape).copy()
    h = horizon_s / (LAGGED_SAMPLES - 1)
    pts = np.empty(delta.shape + (LAGGED_SAMPLES, 3))
    pts[..., 0, :] = pos[:, None, :]
    pts[..., 2] = pos[:, None, None, 2]
    kernels_distance.kernel("flee_steps")(pts, head, v, sign, left, w * h, h, v_min, v_max,
                                          a, tau)
    times = t0 + h * np.arange(LAGGED_SAMPLES)
    d_now = float(_least(obstacles, p[None], np.zeros(1), True)[0])
    d_flee = _least(obstacles, pts, np.broadcast_to(times, pts.shape[:-1]), True).min(axis=2)
    return np.minimum(d_now, d_flee.max(axis=1)) - thr


def _flee_steps_numpy(pts: FloatArray, head: FloatArray, v: FloatArray, sign: FloatArray,
                      left: FloatArray, w_h: float, h: float, v_min: float, v_max: float,
                      a: float, tau: float) -> None:
    """`kernels_distance.flee_steps` in numpy (the reference it is tested against): the
    flees' Euler steps, the turn to each end heading at the escapes' rate while the
    speed slows to v_min, then straight on while it speeds up to v_max; in place."""
    head, v, left = head.copy(), v.copy(), left.copy()
    x, y = pts[..., 0, 0].copy(), pts[..., 0, 1].copy()
    for k in range(1, pts.shape[2]):
        turn = np.minimum(left, w_h)
        goal = np.where(left > 0.0, v_min, v_max)
        v_new = np.clip(v + np.clip((goal - v) / tau, -a, a) * h, v_min, v_max)
        mid_v, mid_head = 0.5 * (v + v_new), head + 0.5 * sign * turn
        x += mid_v * np.cos(mid_head) * h
        y += mid_v * np.sin(mid_head) * h
        head += sign * turn
        left -= turn
        v = v_new
        pts[..., k, 0], pts[..., k, 1] = x, y

