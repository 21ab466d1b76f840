"""Same-side cohesion of the rolling search (issue 2, docs/rolling.md "Same-side cohesion").

Owns `lookahead_separation` (each pair's spacing a look-ahead time past the rollout's end
at the end's opening rate: the default rule), `pass_separation` (how far apart two team
members will be when they pass an obstacle they both approach: an option),
`cohesion_cost` (J's soft term on either), `cohesion_term` (both for a batch of rollouts,
as `RollingOptimizer` calls it) and `shared_theta` (the team-shared θ option).

The N-step rollout (5 s at N = 5) sees the spacing only while it is still within
[d_safe, d_inf]; two UAVs that take opposite sides of one large obstacle (one over it,
one round it; one east, one west) drift apart for tens of seconds after the choice is
made. That drift is already visible at the end of the rollout: the pair's opening rate
(extrapolated: `lookahead_separation`), or the offsets from the obstacle's centre across
the pair's motion, pushed out to the buffered model (`pass_separation`). The search can
still change it by choosing ρ, σ, θ. Pure: no clock, no I/O.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from companion.planner.obstacles import ObstacleField, gamma

FloatArray = NDArray[np.float64]
NO_IDX = np.zeros(0, dtype=np.intp)


def pass_separation(end_m: FloatArray, end_vel_mps: FloatArray, field: ObstacleField,
                    center_m: FloatArray, shared: NDArray[np.bool_], iu: NDArray[np.intp],
                    ju: NDArray[np.intp]) -> FloatArray:
    """The spacing of each pair (iu[p], ju[p]) when it passes the obstacles both approach.

    end_m, end_vel_mps (B, U, 3): the rollout's last position and velocity per candidate;
    center_m (W, 3) the obstacles' centres at that time (the field's models moved there);
    shared (P, W): pair p and obstacle w are considered (both UAVs near w). Per pair and
    obstacle, each UAV's offset from the centre across the pair's mean direction of motion
    ê (the "abeam" point, reached if both go straight on along ê), pushed out along that
    offset to the buffered model surface where it lies inside (√Γ < 1 → × 1/√Γ, exact for
    a sphere): the distance between the two abeam points. Returns (B, P): the largest over
    the shared obstacles, 0 where the pair shares none.
    """
    b = end_m.shape[0]
    n_p, w = shared.shape
    if n_p == 0 or w == 0 or not shared.any():
        return np.zeros((b, n_p))
    e = end_vel_mps[:, iu] + end_vel_mps[:, ju]                               # (B, P, 3)
    e = e / np.maximum(np.linalg.norm(e, axis=-1, keepdims=True), 1e-9)
    pw, ww = np.nonzero(shared)                                               # (K,) pairs
    cen = center_m[ww]                                                        # (K, 3)
    ek = e[:, pw]                                                             # (B, K, 3)

    def abeam(idx: NDArray[np.intp]) -> FloatArray:
        rel = end_m[:, idx[pw]] - cen[None]                                   # (B, K, 3)
        lat = rel - (rel * ek).sum(axis=-1, keepdims=True) * ek
        g = gamma(field, cen[None] + lat)                                     # (B, K, W)
        g_own = np.take_along_axis(g, np.broadcast_to(ww[None, :, None], (b, ww.size, 1)),
                                   axis=-1)[..., 0]
        out = 1.0 / np.sqrt(np.clip(g_own, 1e-12, 1.0))                      # ≥ 1
        return lat * out[..., None]

    sep = np.linalg.norm(abeam(iu) - abeam(ju), axis=-1)                      # (B, K)
    res = np.zeros((b, n_p))
    np.maximum.at(res, (slice(None), pw), sep)
    return res


def cohesion_cost(sep_m: FloatArray, ju: NDArray[np.intp], n_uavs: int, d_inf_m: float,
                  fraction: float, weight: float) -> FloatArray:
    """(B, U): weight · (excess of sep_m (B, P) over fraction · d_inf, in units of d_inf),
    blamed on the pair's follower ju[p] (as the rollout's spacing constraint is)."""
    excess = np.maximum(sep_m - fraction * d_inf_m, 0.0) / d_inf_m
    return weight * (excess @ (ju[:, None] == np.arange(n_uavs)[None, :]).astype(float))


def lookahead_separation(end_m: FloatArray, end_vel_mps: FloatArray, iu: NDArray[np.intp],
                         ju: NDArray[np.intp], lookahead_s: float,
                         cap_m: FloatArray | None = None) -> FloatArray:
    """(B, P): each pair's spacing `lookahead_s` after the rollout's end if it kept
    opening (or closing) at its end rate: d + ḋ · T, ḋ = (P_i − P_j)·(v_i − v_j) / d;
    cap_m (P,): the opening ḋ · T at most that."""
    diff = end_m[:, iu] - end_m[:, ju]                                        # (B, P, 3)
    d = np.linalg.norm(diff, axis=-1)
    rate = (diff * (end_vel_mps[:, iu] - end_vel_mps[:, ju])).sum(axis=-1) / np.maximum(d, 1e-9)
    open_m = rate * lookahead_s
    return d + (open_m if cap_m is None else np.minimum(open_m, cap_m[None, :]))


def cohesion_term(positions_m: FloatArray, per_s: float, shared: NDArray[np.bool_],
                  n_team: int, field_end: ObstacleField, center_end_m: FloatArray, d_inf_m: float,
                  fraction: float, weight: float, lookahead_s: float, abeam: bool,
                  cap: bool = False) -> FloatArray:
    """(B, U) cohesion cost of a batch of rollouts, positions_m (B, U, S+1, 3) (U may be
    fewer than the n_team UAVs: leader first), per_s = substeps / ΔT; shared (P, W) over
    the team's pairs (np.triu_indices(n_team, 1) order): the pair shares obstacle w.
    A pair's spacing estimate is the larger of the look-ahead (lookahead_s > 0; pairs
    sharing some obstacle) and the pass separation (`abeam`); `cap`: the look-ahead's
    opening ḋ·T at most the widest shared obstacle's width."""
    u_r = positions_m.shape[1]
    iu, ju = np.triu_indices(n_team, 1)
    keep = ju < u_r
    iu, ju, sp = iu[keep], ju[keep], shared[keep]
    cap_m = None
    if cap:   # a pair split round an obstacle opens by at most its width (2 × half-axis)
        width = 2.0 * np.max(field_end.axes_m[..., :2], axis=-1)                 # (W,)
        cap_m = np.max(np.where(sp, width[None, :], 0.0), axis=1)                 # (P,)
    end = positions_m[:, :, -1]
    v_end = (end - positions_m[:, :, -2]) * per_s
    sep = (pass_separation(end, v_end, field_end, center_end_m, sp, iu, ju) if abeam
           else np.zeros((end.shape[0], sp.shape[0])))
    if lookahead_s:
        la = lookahead_separation(end, v_end, iu, ju, lookahead_s, cap_m)
        sep = np.maximum(sep, np.where(sp.any(axis=1), la, 0.0))
    return cohesion_cost(sep, ju, u_r, d_inf_m, fraction, weight)


def shared_theta(tune: NDArray[np.bool_]) -> tuple[NDArray[np.intp], ...]:
    """(i, k, owner) of the team-shared θ: UAV i searches obstacle k and an earlier UAV
    `owner` (the first in planning order that searches k) does too; i flies owner's θ."""
    first = np.argmax(tune, axis=0)                                          # (W,)
    later = tune & (np.arange(tune.shape[0])[:, None] > first[None, :])
    i, k = np.nonzero(later)
    return i, k, first[k]
