"""The lagged escape guard's bent escapes: the live counterpart of escape_paths' `BENDS`.

Owns `bent_turns` and `bent_paths` (where a vehicle with the lags of a
`VehicleResponse` goes when its commanded heading is ramped a little every tick, at
v_min, level), `bent_candidates` (the commands that continue such a run) and `bent_best`
(the best lagged escape of each candidate that turns off a bent run, scored by the
compiled `kernels_distance.escape_best`). `escape_lagged.lagged_scores` calls them for
the candidates its straight escapes leave without a viable one, where every near
obstacle is static, when the guard asks (`escape_guard.LIVE_BENDS`; docs/iifds.md,
"Bent escapes live").

Why: the lagged guard's escapes run straight at the heading reached and then turn at
ω_max. In a curved gap every such straight meets a wall and the turn does not fit, so
the live guard refuses a passage the flow can fly and holds the UAV circling in front of
it (generated world 164 at 4×: uav1 at v_min for 24–53 s before the gap between random1
and random2, then sent round random1), as the headless guard did before its bent
escapes.

The model: after the candidate's tick, the k-th tick of a bent run commands the
candidate's heading + k · frac · ω_max · tick (frac in `escape_paths.BENDS`: ±¼, ±½),
at v_min, level — a heading ramp, which the vehicle follows at frac · ω_max after its
heading lag settles (radii 229 and 115 m at 30 m/s, as headless). The ramp is built on
the commands sent, not on the heading measured: a first version added the bend to the
measured heading each tick, and then how fast the vehicle turns depends on the latency
(9.5 °/s against 13.6 °/s for ¼ at 0.25 s against 0), which varies live. The command
that continues a sent bent escape is the last command sent plus one step of its ramp
(`bent_candidates`, offered by the guard as candidates), and its escape is the same run
one tick shorter: the static invariant of escape_guard's docstring carries over, as it
does headless. The heading follows the emulator's law (sim_vehicle/dynamics.py, in
`kernels_distance.bent_heads`); the speed slows towards v_min as on the straight escapes
(`escape_lagged.slowing_speed`, the same samples), and the flight-path angle levels off
with τ_γ. The turns off the run are the straight escapes' spiral and circle, rotated to
the heading reached and with the climb left by the levelling.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from companion.planner import kernels_distance

FloatArray = NDArray[np.float64]


def bent_candidates(last_sent: FloatArray | None, fracs: tuple[float, ...], limits: Any,
                    resp: Any) -> FloatArray:
    """The commands (B, 3) that continue a bent run from the last command sent
    (last_sent (3,) ENU; none if None or without a horizontal part): its heading plus
    one step of each ramp, at v_min, level."""
    if last_sent is None or math.hypot(last_sent[0], last_sent[1]) <= 1e-6 or not fracs:
        return np.zeros((0, 3))
    h = math.atan2(last_sent[1], last_sent[0]) + ramp_rad(fracs, limits, resp)
    return np.stack([limits.v_min_mps * np.cos(h), limits.v_min_mps * np.sin(h),
                     np.zeros_like(h)], axis=1)


def ramp_rad(fracs: tuple[float, ...], limits: Any, resp: Any) -> FloatArray:
    """The bent runs' heading ramps (B,): frac · ω_max per second of commanded heading,
    added every tick."""
    return np.array(fracs, dtype=np.float64) * limits.omega_max_rad_s * resp.tick_s


def bent_turns(psi_eff: float, cmd_heads: FloatArray, fracs: tuple[float, ...],
               n_line: int, m_tick: int, limits: Any, resp: Any
               ) -> tuple[FloatArray, NDArray[np.complex128]]:
    """The heading of each candidate's bent runs (`kernels_distance.bent_heads`: from
    psi_eff, the candidate's tick, then its heading ramped by `ramp_rad` a tick): the
    heading turned since the candidate's tick ended at each sample (C, B, n_line + 1),
    and the direction, as exp(iψ) relative to that heading, in which the position moves
    over each sample (C, B, n_line) (the law moves along the heading after each step; a
    sample takes the steps whose middle lies in it, at their mean heading)."""
    steps = max(1, math.ceil(resp.tick_s / resp.substep_s - 1e-9))
    h = resp.tick_s / steps
    n_ticks = math.ceil(n_line / m_tick)
    n_c, n_b = cmd_heads.shape[0], len(fracs)
    heads = np.empty((n_c, n_b, (n_ticks + 1) * steps + 1))
    kernels_distance.kernel("bent_heads")(
        float(psi_eff), np.ascontiguousarray(cmd_heads, dtype=np.float64),
        ramp_rad(fracs, limits, resp), steps, n_ticks, h, resp.tau_psi_s,
        limits.omega_max_rad_s, heads)
    run = heads[..., steps:] - heads[..., steps:steps + 1]          # from the tick's end
    if steps % m_tick == 0:                         # whole steps a sample (the default)
        per = steps // m_tick
        turned = run[..., :n_line * per + 1:per]
        # a sample's steps turn it by a few degrees at most: the unit vector of their
        # mean heading is their mean direction to within 1e-4 of the chord
        mean = run[..., 1:n_line * per + 1].reshape(n_c, n_b, n_line, per).mean(axis=-1)
        return turned, np.exp(1j * mean)
    unit = np.exp(1j * run[..., 1:])                # the direction each step moves in
    per_f = steps / m_tick
    grid = np.arange(run.shape[-1])
    at = np.arange(n_line + 1) * per_f
    turned = np.apply_along_axis(lambda r: np.interp(at, grid, r), -1, run)
    owner = ((np.arange(run.shape[-1] - 1) + 0.5) / per_f).astype(np.int64)
    chord = np.exp(1j * 0.5 * (turned[..., :-1] + turned[..., 1:]))   # a sample < a step
    for k in np.unique(owner[owner < n_line]):
        chord[..., k] = unit[..., owner == k].mean(axis=-1)
    return turned, chord


def bent_paths(pos1: FloatArray, psi1: FloatArray, g1: FloatArray, ds: FloatArray,
               turned: FloatArray, chord: NDArray[np.complex128], m_tick: int, resp: Any,
               lo_z: FloatArray, hi_z: FloatArray
               ) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The bent runs from the candidates' states after their tick (pos1 (C, 3), heading
    psi1, flight-path angle g1 (C,)), sampled as the straight escapes are (ds (C, K)
    the chord lengths, m_tick samples a tick), their headings from `bent_turns`
    (turned (C, B, n + 1), chord (C, B, n)): rows r = c · B + b. Returns the positions
    (R, n + 1, 3), the heading turned off psi1 at each sample (R, n + 1) and the factor
    left of the climb's slope there (R, n + 1), both for the turns off the run."""
    n_c, n_b, n_line = chord.shape
    hs = resp.tick_s / m_tick
    k = np.arange(n_line)
    step = ds[:, None, :n_line] * np.exp(1j * psi1)[:, None, None] * chord    # (C, B, n)
    xy = np.concatenate([np.zeros((n_c, n_b, 1), dtype=np.complex128),
                         np.cumsum(step, axis=2)], axis=2)
    level = np.exp(-np.arange(n_line + 1) * hs / resp.tau_gamma_s)          # (n + 1,)
    slope = np.tan(g1[:, None] * np.exp(-(k + 0.5) * hs / resp.tau_gamma_s)[None])
    dz = np.concatenate([np.zeros((n_c, 1)), np.cumsum(ds[:, :n_line] * slope, axis=1)],
                        axis=1)                                            # (C, n + 1)
    line = np.empty((n_c, n_b, n_line + 1, 3))
    line[..., 0] = pos1[:, 0, None, None] + xy.real
    line[..., 1] = pos1[:, 1, None, None] + xy.imag
    line[..., 2] = np.clip(pos1[:, 2, None, None] + dz[:, None, :], lo_z[:, :, None],
                           hi_z[:, :, None])
    rows = n_c * n_b
    return (line.reshape(rows, n_line + 1, 3), turned.reshape(rows, n_line + 1),
            np.broadcast_to(level, (rows, n_line + 1)).copy())


def bent_best(cs: NDArray[np.int64], chunks: list[NDArray[np.int64]], arrays: dict[str, Any],
              field: kernels_distance.StaticField, thr: float, fracs: tuple[float, ...],
              limits: Any, resp: Any) -> FloatArray:
    """The best bent escape's score of each candidate cs (len(cs),): its B bent runs,
    turning off each at the turn starts of `chunks` (ticks after the candidate's tick,
    scored a chunk at a time until the candidate has a viable one). `arrays` holds the
    straight escapes' samples of `escape_lagged.lagged_scores` (pos1, psi1, g1, spd, ds,
    cos_hd, sin_hd, tan_turn, lo_z, hi_z, lip, n_line, m_tick, omega, hs, circ_cos,
    circ_sin), the heading when a command sent now takes effect (psi_eff), the
    candidates' heading commands (cmd_heads) and their straight escapes' scores (best);
    the turns are scored as theirs are (`escape_best`). Returns the better of the
    two."""
    a = arrays
    n_b = len(fracs)
    turned, chord = bent_turns(a["psi_eff"], a["cmd_heads"][cs], fracs, a["n_line"],
                               a["m_tick"], limits, resp)
    line, turned, z_scale = bent_paths(
        a["pos1"][cs], a["psi1"][cs], a["g1"][cs], a["ds"][cs], turned, chord, a["m_tick"],
        resp, a["lo_z"][cs], a["hi_z"][cs])
    rep = np.repeat(cs, n_b)
    lip = a["lip"][rep]
    prefix = np.minimum.accumulate(
        kernels_distance.static_min_distance_m(field, line) - lip[:, None], axis=1)
    # each row starts from its candidate's straight best: an escape that cannot beat it
    # is left at once (the maximum is the same)
    best = np.repeat(np.asarray(a["best"], dtype=np.float64)[cs], n_b)
    rows = np.arange(rep.size)
    kernel = kernels_distance.kernel("escape_best")
    args = (line, a["ds"][rep], a["cos_hd"][:, rep], a["sin_hd"][:, rep],
            a["tan_turn"][rep], a["psi1"][rep], a["spd"][rep], a["lo_z"][rep, 0],
            a["hi_z"][rep, 0], lip, prefix, turned, z_scale, a["omega"], a["hs"],
            thr, False,
            a["circ_cos"], a["circ_sin"], field.kind, field.ref, field.dims, best)
    for js in chunks:
        js = js[js > 0]                 # turning at once is the straight escapes' j = 0
        live = (best.reshape(cs.size, n_b).max(axis=1) < 0.0).repeat(n_b)
        if js.size == 0 or not live.any():
            continue
        kernel(rows[live], js * a["m_tick"], *args)
    return best.reshape(cs.size, n_b).max(axis=1)
