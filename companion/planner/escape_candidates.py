"""The escape guard's candidate commands and the order they are tried in.

Owns `candidates` (the headings a guarded UAV may be sent instead of the planner's
command, all within eq. (3) of its velocity), `candidate_order` (nearest the command
first, the team's spacing first when it is judged), `lagged_pick` (the live guard's
two-pass choice over them) and `mover_margins` (how near a moving threat comes to a
straight flight at each candidate). Used by `companion.planner.escape_guard`, whose
docstring gives the rule they serve (docs/iifds.md, "Overlapping models").
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner.escape_paths import _distances

FloatArray = NDArray[np.float64]

#: headings tried between ψ_prev − ω_max·dt and ψ_prev + ω_max·dt
N_HEADINGS = 9
#: instants over a lap (ΔT + 2π/ω_max) at which a give-way is judged against moving threats
MOVER_SAMPLES = 14
#: lagged candidates are scored this many at a time, nearest first
BLOCK = 6


def mover_margins(p: FloatArray, cand: FloatArray, movers: Sequence[Any], horizon_s: float,
                  thr: float, v_max_mps: float) -> FloatArray | None:
    """Per candidate (K,) of a UAV at p: the least true-surface distance to any moving
    obstacle over the next horizon_s, the UAV flying straight at the candidate and each
    obstacle at its velocity (MOVER_SAMPLES instants); None if none can come within thr."""
    speeds = np.array([float(np.linalg.norm(o.velocity_mps)) for o in movers])
    now = _distances(movers, p[None], np.zeros(1))[:, 0]
    if np.all(now - (speeds + v_max_mps) * horizon_s >= thr):
        return None
    times = np.linspace(0.0, horizon_s, MOVER_SAMPLES)
    points = p + cand[:, None, :] * times[None, :, None]            # (K, T, 3)
    return _distances(movers, points, np.broadcast_to(times, points.shape[:-1])
                      ).min(axis=(0, 2))


def candidate_order(cand: FloatArray, c: FloatArray, sp: FloatArray | None
                     ) -> tuple[NDArray[np.int64], int]:
    """The candidates in the order they are tried, and how many keep the spacing: those
    that do (sp ≥ 0) nearest to c first, then the others, the most spacing first (with
    no team-mate near, nearest to c first, as without team-mates)."""
    near = np.linalg.norm(cand - c, axis=1)
    if sp is None:
        return np.argsort(near, kind="stable"), cand.shape[0]
    ok = np.flatnonzero(sp >= 0.0)
    bad = np.flatnonzero(sp < 0.0)
    return (np.concatenate([ok[np.argsort(near[ok], kind="stable")],
                            bad[np.argsort(-sp[bad], kind="stable")]]), ok.size)


def lagged_pick(score: FloatArray, order: NDArray[np.int64], n_ok: int, scores_of: Any
                 ) -> int:
    """The lagged guard's choice: the first viable candidate in `order`, all candidates
    at once in two blocks (the nearest BLOCK, the rest) — first on the escapes turning
    within SHALLOW_STARTS ticks (a sent escape's continuation turns one tick sooner, so
    it is found in the same pass), then on every turn start. A viable candidate beyond
    the first n_ok (it does not keep the team's spacing) is kept in reserve while the
    deep pass looks for one of the first n_ok; -1 if none is viable. score (K,) is filled
    in place by scores_of(block, deep)."""
    reserve = -1
    for deep in (False, True):
        blocks = (order[:BLOCK], order[BLOCK:])
        if deep and reserve >= 0:                     # only the spacing-keeping ones left
            blocks = (order[:min(BLOCK, n_ok)], order[min(BLOCK, n_ok):n_ok])
        for block in blocks:
            if block.size == 0:
                continue
            score[block] = scores_of(block, deep)
            viable = block[score[block] >= 0.0]
            if viable.size == 0:
                continue
            first = int(viable[0])
            if n_ok == 0 or first in order[:n_ok]:
                return first
            if reserve < 0:
                reserve = first
    return reserve


def candidates(p: FloatArray, v_prev: FloatArray, c: FloatArray, dt_s: float, limits: Any,
                lagged: bool) -> FloatArray:
    """The guard's candidate commands (K, 3) for a UAV at p flying v_prev, asked for c:
    the headings ψ_prev ± up to ω_max·dt at c's speed with c's γ, then at v_min with c's
    γ; c's heading at v_min with c's γ; then, level at v_min, the continuations of a
    turning escape, and the straight one at the UAV's γ now (level if that leaves the
    altitude band; lagged: v_z held against the UAV's speed, as the vehicle reads it)."""
    v_min, omega = limits.v_min_mps, limits.omega_max_rad_s
    band = (limits.h_min_m, limits.h_max_m)
    s_c = math.hypot(c[0], c[1])
    s_prev = math.hypot(v_prev[0], v_prev[1])
    psi0 = math.atan2(v_prev[1], v_prev[0])
    psi_c = math.atan2(c[1], c[0])
    tan_g = c[2] / s_c
    tan_prev = v_prev[2] / s_prev
    if not band[0] <= p[2] + v_min * tan_prev * dt_s <= band[1]:
        tan_prev = 0.0
    turn = omega * dt_s
    heads = psi0 + np.linspace(-turn, turn, N_HEADINGS)
    spd = np.concatenate([np.full(N_HEADINGS, s_c), np.full(2 * N_HEADINGS + 2, v_min)])
    hh = np.concatenate([heads, heads, [psi_c], heads, [psi0]])
    tg = np.concatenate([np.full(2 * N_HEADINGS + 1, tan_g), np.zeros(N_HEADINGS),
                         [tan_prev]])
    cand = np.stack([spd * np.cos(hh), spd * np.sin(hh), spd * tg], axis=1)
    if lagged:
        cand[-1, 2] = s_prev * tan_prev
    return cand
