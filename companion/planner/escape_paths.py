"""The escape guard's escapes and their scores: what a UAV flies to get away after a
command, and how near that comes to the obstacles' true surfaces.

Owns the escape shapes of companion/planner/escape_guard.py (its docstring states the
rule they serve): `_escapes` (after a candidate, straight or bent chords at v_min, then
a full turn at v_min and ω_max, sampled at fixed angles about its centre), `_scores` (a
candidate's best escape's worst margin: the straight escapes, then the bent ones
(`BENDS`) for the candidates they leave without a viable one) and the distances they
use (`_distances` in numpy, moving obstacles shifted; `_min_distances`, compiled for
static spheres, boxes and cylinders). Pure numpy: no state, no clock.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.geometry import signed_distance_m
from companion.planner import kernels_distance

FloatArray = NDArray[np.float64]

#: the longest straight run (m) flown at v_min before an escape turn
STRAIGHT_M = 600.0
#: at most this many straight samples (fewer than STRAIGHT_M / (v_min·dt) when dt is small)
MAX_STRAIGHT = 160
#: samples round an escape circle, at fixed angles about its centre
N_CIRCLE = 24
#: the bent escapes' turn per chord, as fractions of ω_max·dt (each is a heading of the
#: candidates at v_min, level, so a sent bent escape's continuation is a candidate);
#: tried after the straight ones fail (`_scores`)
BENDS = (0.25, -0.25, 0.5, -0.5)
_HEADING_EPS_MPS = 1e-6
_ANGLES = 2.0 * math.pi * np.arange(N_CIRCLE) / N_CIRCLE


def _distances(obstacles: Sequence[Any], points: FloatArray, times: FloatArray
               ) -> FloatArray:
    """Signed true-surface distance (W, ...) of points (..., 3) reached at times (...)
    (from now) to each obstacle, moving ones shifted by their velocity × time."""
    out = np.empty((len(obstacles),) + points.shape[:-1])
    for k, ob in enumerate(obstacles):
        q = points
        if ob.velocity_mps.any():
            q = points - times[..., None] * ob.velocity_mps
        out[k] = signed_distance_m(ob, ob.reference_m, q)
    return out


def _min_distances(obstacles: Sequence[Any], points: FloatArray, times: FloatArray
                   ) -> FloatArray:
    """The least of `_distances` over the obstacles (...): compiled for static spheres,
    boxes and cylinders (kernels_distance), else in numpy."""
    if kernels_distance.compiled(obstacles):
        return kernels_distance.static_min_distance_m(obstacles, points)
    return _distances(obstacles, points, times).min(axis=0)


def _escapes(p: FloatArray, vel: FloatArray, dt: float, v_min: float, omega: float,
             z_band: tuple[float, float] = (-math.inf, math.inf),
             bend: float | FloatArray = 0.0
             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, float]:
    """The escapes after candidates vel (C, 3) from p (3,).

    Escape j: after the candidate (to p1 = p + vel·dt), j straight chords of v_min·dt at
    the candidate's heading and flight-path angle (the height held in z_band once it
    reaches an edge), then a level turn at v_min and ω_max, left or right,
    for ever: chords of v_min·dt each turned ω_max·dt further, whose vertices all lie on
    one circle (the circumcircle of a regular polygon, radius v_min·dt / (2 sin(ω_max·dt
    / 2))). Returns the straight samples line (C, J + 1, 3) and their times (J + 1,);
    the circles' samples circ (C, J + 1, 2, N_CIRCLE, 3) at fixed angles about their
    centres (the same circle gives the same samples whatever vertex it is seen from,
    so a sent escape stays viable) and their times (C, J + 1, 2, N_CIRCLE); and lip, the
    most any point of a circle can lie nearer an obstacle than its nearest sample.

    bend ≠ 0 (rad per chord, + left; or one per candidate (C,), all ≠ 0): the chords
    bend, chord k → k + 1 at the candidate's heading + (k + 1)·bend, level (a wide turn
    at v_min, the flow's own curve through a passage; `BENDS`); the circle at vertex k
    starts from its heading."""
    p1 = p + vel * dt
    a = omega * dt
    chord = v_min * dt
    r_p = chord / (2.0 * math.sin(0.5 * a))
    n_line, step = math.ceil(STRAIGHT_M / chord - 1e-9), chord
    if n_line > MAX_STRAIGHT:
        n_line, step = MAX_STRAIGHT, STRAIGHT_M / MAX_STRAIGHT
    psi = np.arctan2(vel[:, 1], vel[:, 0])
    k = np.arange(n_line + 1)
    line = np.empty((vel.shape[0], n_line + 1, 3))
    h = np.hypot(vel[:, 0], vel[:, 1])
    if np.ndim(bend) == 0 and bend == 0.0:
        e = np.stack([np.cos(psi), np.sin(psi)], axis=1)                 # (C, 2)
        line[..., :2] = p1[:, None, :2] + (step * k)[None, :, None] * e[:, None, :]
        tan_g = np.divide(vel[:, 2], h, out=np.zeros_like(h), where=h > _HEADING_EPS_MPS)
        psi_k = np.broadcast_to(psi[:, None], (vel.shape[0], n_line + 1))
    else:                       # vertex k's heading ψ + k·bend; its chords' sum
        psi_k = psi[:, None] + (np.asarray(bend) * (step / chord))[..., None] * k[None, :]
        line[:, 0, :2] = p1[:, :2]
        line[:, 1:, 0] = p1[:, None, 0] + step * np.cumsum(np.cos(psi_k[:, 1:]), axis=1)
        line[:, 1:, 1] = p1[:, None, 1] + step * np.cumsum(np.sin(psi_k[:, 1:]), axis=1)
        tan_g = np.zeros_like(h)
    line[..., 2] = np.clip(p1[:, None, 2] + tan_g[:, None] * (step * k)[None, :],
                           np.minimum(z_band[0], p1[:, 2])[:, None],
                           np.maximum(z_band[1], p1[:, 2])[:, None])
    t_line = dt + k * (step / v_min)
    circ = np.empty((vel.shape[0], n_line + 1, 2, N_CIRCLE, 3))
    t_circ = np.empty((vel.shape[0], n_line + 1, 2, N_CIRCLE))
    for s, sign in enumerate((1.0, -1.0)):                      # left (CCW), right
        beta = psi_k + sign * a                                 # the turn's first chord
        off = np.stack([0.5 * chord * np.cos(beta) - sign * r_p * math.cos(0.5 * a) * np.sin(beta),
                        0.5 * chord * np.sin(beta) + sign * r_p * math.cos(0.5 * a) * np.cos(beta)],
                       axis=-1)                                  # tangent point → centre
        cen = line[..., :2] + off                                # (C, J + 1, 2)
        circ[:, :, s, :, 0] = cen[..., 0:1] + r_p * np.cos(_ANGLES)
        circ[:, :, s, :, 1] = cen[..., 1:2] + r_p * np.sin(_ANGLES)
        circ[:, :, s, :, 2] = line[..., None, 2]
        phi0 = np.arctan2(-off[..., 1], -off[..., 0])            # the tangent point's angle
        turned = np.mod(sign * (_ANGLES - phi0[..., None]), 2.0 * math.pi)
        t_circ[:, :, s, :] = t_line[None, :, None] + turned / omega
    return line, t_line, circ, t_circ, r_p * math.sin(math.pi / N_CIRCLE)


#: escapes j are scored in these chunks, stopping at the first chunk with a viable one
_CHUNKS = (0, 1, 9, 41)


def _scores(p: FloatArray, vel: FloatArray, dt: float, v_min: float, omega: float,
            near: Sequence[Any], thr: float,
            z_band: tuple[float, float] = (-math.inf, math.inf), bent: bool = True
            ) -> FloatArray:
    """Per candidate (C,), its best escape's worst margin (`_family_scores`): the
    straight escapes first, then (with `bent`), for the candidates they leave without a
    viable one, the bent ones (`BENDS`)."""
    best = _family_scores(p, vel, dt, v_min, omega, near, thr, z_band)
    short = np.flatnonzero(best < 0.0)
    if short.size and BENDS and bent:            # every bend of every short candidate, one batch
        bends = np.tile(np.asarray(BENDS) * (omega * dt), short.size)
        bent = _family_scores(p, np.repeat(vel[short], len(BENDS), axis=0), dt, v_min,
                              omega, near, thr, z_band, bends)
        best[short] = np.maximum(best[short], bent.reshape(short.size, -1).max(axis=1))
    return best


def _family_scores(p: FloatArray, vel: FloatArray, dt: float, v_min: float, omega: float,
                   near: Sequence[Any], thr: float,
                   z_band: tuple[float, float] = (-math.inf, math.inf),
                   bend: float | FloatArray = 0.0) -> FloatArray:
    """Per candidate (C,), its best escape's worst margin: over the escapes j, the least
    of (true distance − thr) on the straight up to j and (less lip) on the circle at j,
    over the near obstacles; ≥ 0 is viable. The escapes are scored in chunks of j
    (_CHUNKS), stopping after the first chunk where every candidate has a viable one
    (then a score ≥ 0, not necessarily the largest) or where every straight has come
    nearer than thr (no later escape can be viable; the first such j is still scored)."""
    line, t_line, circ, t_circ, lip = _escapes(p, vel, dt, v_min, omega, z_band, bend)
    n_j = line.shape[1]
    best = np.full(vel.shape[0], -np.inf)
    run_min = np.full(vel.shape[0], np.inf)
    for lo, hi in zip(_CHUNKS, _CHUNKS[1:] + (n_j,), strict=True):
        hi = min(hi, n_j)
        if lo >= hi:
            break
        d_line = _min_distances(near, line[:, lo:hi],
                                np.broadcast_to(t_line[lo:hi], line[:, lo:hi].shape[:-1]))
        prefix = np.minimum(run_min[:, None], np.minimum.accumulate(d_line, axis=1))
        run_min = prefix[:, -1]
        alive = int((prefix >= thr).any(axis=0).sum())          # prefix-shaped per row
        top = lo + min(alive + 1, hi - lo)
        d_circ = (_min_distances(near, circ[:, lo:top], t_circ[:, lo:top]).min(axis=3)
                  .max(axis=2) - lip)
        best = np.maximum(best, np.minimum(prefix[:, :top - lo], d_circ).max(axis=1) - thr)
        if (best >= 0.0).all() or alive < hi - lo:
            break
    return best
