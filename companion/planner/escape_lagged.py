"""The escape guard's vehicle model for live runs: escapes flown with the vehicle's lag.

Owns `VehicleResponse` (how a vehicle follows a velocity setpoint) and `lagged_scores`,
the escape guard's score of a candidate command when the vehicle does not fly it at
once (`guard_commands(..., response=...)`; docs/iifds.md, "The escape guard live").

Why: the headless simulation flies each command at once (the eq. (3) limits only), and
the guard's analytic escapes (escape_guard.py) are exact there. A real airframe, or the
bundled emulator (sim_vehicle/dynamics.py), follows a setpoint with first-order lags and
an acceleration limit; live, the planner runs every tick (1 / plan_rate_hz) and a command
is flown only until the next one. At 70 m/s a UAV told to slow to v_min still needs
8 s at 5 m/s² to get there, so its escape turn is far wider than the v_min circle the
analytic escape assumes; measured, the guard with instant escapes let a lagging emulator
through a cylinder (docs/runtime.md, "Known limits").

The model is the emulator's law for a fixed wing (sim_vehicle/dynamics.py: speed toward
its command at (v_cmd − v)/τ_v, limited to ±accel_max; heading rate (ψ_cmd − ψ)/τ_ψ
limited to ±ω_max; γ toward its command with τ_γ). A candidate c is flown for one tick
(integrated at `substep_s`, as the emulator does), then escape j: hold the heading reached
(command = the vehicle's own heading, so it flies straight at once) and command v_min for
j ticks, then turn left or right at ω_eff, still slowing to v_min, for the slowing and one
full lap more (plus a tick). The turn command is the eq. (3) filter's extreme, ψ ± ω_max·ΔT
re-issued every tick, so the heading error stays ≥ ω_max·τ_ψ and the turn is at the full
ω_max when ΔT ≥ τ_ψ + tick (else at the fraction (ΔT − tick)/τ_ψ, a lower bound). The
straights keep the flight-path angle reached, the height held inside the altitude band;
the turns level off with τ_γ. Escape j + 1 flown one tick is escape j from the next
state, so, as with the instant escapes, a sent command's escape stays a candidate
(`guard_commands` offers "hold the heading at v_min" and the extreme turns). Bent
escapes (the run turning a little every tick) are escape_lagged_bent.py's, scored here
when asked (`bends`; off by default, escape_guard.LIVE_BENDS).

The latency (state measured → command in effect) is flown with the commands already
sent and not yet replaced (`in_flight`, kept by the runtime in a `SentLog`): modelled as
"the vehicle flies on as it is" instead, a sent escape's continuation was judged from a
state a tick's turn short of the real one and lost its viability (measured in
benchmarks/bench_guard.py: 52–61 m against a 60 m buffer on 6 of 8 dense fields; with
the commands in flight ≥ 64.6 m on all 8).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from companion.planner import escape_lagged_bent, kernels_distance

FloatArray = NDArray[np.float64]

#: turn starts tried after 0 … MAX_TURN_STARTS ticks of straight flight
MAX_TURN_STARTS = 80
#: the turn is sampled as a spiral until the speed is within this of v_min, then as the
#: circle it has become (m/s)
SETTLED_MPS = 0.05
#: samples round that circle, at fixed angles about its centre
N_CIRCLE = 48
_ANGLES = 2.0 * math.pi * np.arange(N_CIRCLE) / N_CIRCLE
_COS, _SIN = np.cos(_ANGLES), np.sin(_ANGLES)
#: the guard's first pass scores the candidates on the turn starts below this only
SHALLOW_STARTS = 9
#: escape turn starts are scored in these chunks (as escape_paths._CHUNKS)
_CHUNKS = (0, 1, 9, 41)


@dataclass(frozen=True, slots=True)
class VehicleResponse:
    """How a vehicle follows a velocity setpoint (first-order lags with limits).

    Defaults: the bundled emulator's fixed wing (sim_vehicle/dynamics.DynamicsParams) at
    the runtime's default plan rate (10 Hz). For a real airframe, fit these to a logged
    step response (run config `[response]`, docs/runtime.md).
    """

    tick_s: float = 0.1           # a command is flown this long before the next replaces it
    accel_max_mps2: float = 5.0   # |dv/dt| limit on the horizontal speed
    tau_v_s: float = 1.0          # speed lag
    tau_psi_s: float = 0.5        # heading lag (rate = error / τ_ψ, ≤ ω_max)
    tau_gamma_s: float = 0.5      # flight-path-angle lag
    latency_s: float = 0.01       # state measured → command in effect (planning, link)
    substep_s: float = 0.02       # integration step of the candidate's tick (emulator: 50 Hz)
    sample_s: float = 0.1         # escape sampling (the lip grows with it)

    def __post_init__(self) -> None:
        for name in ("tick_s", "accel_max_mps2", "tau_v_s", "tau_psi_s", "tau_gamma_s",
                     "latency_s", "substep_s", "sample_s"):
            value = getattr(self, name)
            zero_ok = name == "latency_s"
            if not (isinstance(value, (int, float)) and math.isfinite(value)
                    and (value >= 0 if zero_ok else value > 0)):
                raise ValueError(f"VehicleResponse.{name} must be a finite number "
                                 f"{'≥' if zero_ok else '>'} 0, got {value!r}")

    def turn_rate_rad_s(self, omega_max_rad_s: float, dt_s: float) -> float:
        """The escape turn's rate when the extreme command ψ ± ω_max·dt is re-sent each
        tick: ω_max if the heading error stays ≥ ω_max·τ_ψ over a tick, else the least
        rate over the tick."""
        frac = (dt_s - self.tick_s) / self.tau_psi_s
        if frac <= 0.05:
            raise ValueError(f"the escape guard's vehicle model needs the planning step "
                             f"ΔT ({dt_s:g} s) longer than a tick ({self.tick_s:g} s) plus "
                             f"a twentieth of τ_ψ ({self.tau_psi_s:g} s): a turn command "
                             f"would be spent before the vehicle turns")
        return omega_max_rad_s * min(1.0, frac)


def live_latency_s(base_s: float, recent_ms: Sequence[float], speed_factor: float,
                   quantile: float = 0.9) -> float:
    """The latency (mission s) the guard models for a live plan: the link and autopilot
    part `base_s` (already in mission s) plus the companion's own delay, telemetry
    arrival → setpoint sent (`recent_ms`, wall ms, the last plans'), at its `quantile`,
    times the speed factor; base_s alone before any plan was timed."""
    if not recent_ms:
        return base_s
    return base_s + float(np.quantile(np.asarray(recent_ms, dtype=np.float64), quantile)
                          ) * 1e-3 * speed_factor


class SentLog:
    """The commands sent to each vehicle recently, for the guard's `in_flight` (a live
    runtime's bookkeeping; times are the caller's mission seconds)."""

    def __init__(self, keep: int = 16) -> None:
        self._keep = keep
        self._sent: dict[str, list[tuple[float, FloatArray]]] = {}

    def note(self, key: str, t_s: float, cmd_mps: ArrayLike) -> None:
        """cmd_mps (3,) ENU was sent to `key` at t_s (not earlier than its last)."""
        log = self._sent.setdefault(key, [])
        if log and t_s < log[-1][0]:
            raise ValueError(f"SentLog.note: {key}: t_s {t_s!r} before the last command's "
                             f"{log[-1][0]!r}")
        log.append((float(t_s), np.array(cmd_mps, dtype=np.float64).reshape(3)))
        del log[:-self._keep]

    def rows(self, key: str, t_s: float, window_s: float) -> FloatArray | None:
        """(K, 4) [age_s, vx, vy, vz] of the commands to `key` sent within window_s
        before t_s, plus the one before them (it may still be in effect), newest last;
        None if none was."""
        log = self._sent.get(key)
        if not log:
            return None
        recent = [k for k, (t, _) in enumerate(log) if t_s - t <= window_s]
        first = max((recent[0] - 1) if recent else len(log) - 1, 0)
        return np.array([[max(t_s - t, 0.0), *c] for t, c in log[first:]])


def _wrap(a: FloatArray) -> FloatArray:
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


def _law(pos: FloatArray, spd: FloatArray, psi: FloatArray, gam: FloatArray,
         cmd: FloatArray, duration_s: float, limits: Any, resp: VehicleResponse) -> None:
    """Fly commands cmd (C, 3) for duration_s from the states (C,) in place: the
    emulator's law (sim_vehicle.dynamics.step, airborne fixed wing, no wind) in Euler
    steps of at most substep_s; compiled (`kernels_distance.lagged_law`: the loops of
    `_law_numpy` per state, 9 % of a live 10× loop's time in numpy, measured)."""
    steps = max(1, math.ceil(duration_s / resp.substep_s - 1e-9))
    h = duration_s / steps
    kernels_distance.kernel("lagged_law")(
        pos, spd, psi, gam, np.ascontiguousarray(cmd, dtype=np.float64), h, steps,
        limits.v_min_mps, limits.v_max_mps, resp.accel_max_mps2, limits.omega_max_rad_s,
        limits.gamma_min_rad, limits.gamma_max_rad, resp.tau_v_s, resp.tau_psi_s,
        min(1.0, h / resp.tau_gamma_s))


def _law_numpy(pos: FloatArray, spd: FloatArray, psi: FloatArray, gam: FloatArray,
               cmd: FloatArray, duration_s: float, limits: Any, resp: VehicleResponse
               ) -> None:
    """`_law` in numpy, over all states at once (the reference the kernel is tested
    against)."""
    steps = max(1, math.ceil(duration_s / resp.substep_s - 1e-9))
    h = duration_s / steps
    a, w = resp.accel_max_mps2, limits.omega_max_rad_s
    ch = np.hypot(cmd[:, 0], cmd[:, 1])
    v_cmd = np.clip(ch, limits.v_min_mps, limits.v_max_mps)
    psi_cmd = np.where(ch > 1e-6, np.arctan2(cmd[:, 1], cmd[:, 0]), psi)
    for _ in range(steps):
        spd[:] = np.clip(spd + np.clip((v_cmd - spd) / resp.tau_v_s, -a, a) * h,
                         limits.v_min_mps, limits.v_max_mps)
        psi[:] = _wrap(psi + np.clip(_wrap(psi_cmd - psi) / resp.tau_psi_s, -w, w) * h)
        g_cmd = np.clip(np.arctan2(cmd[:, 2], np.maximum(spd, 1e-6)), limits.gamma_min_rad,
                        limits.gamma_max_rad)
        gam[:] = np.clip(gam + (g_cmd - gam) * min(1.0, h / resp.tau_gamma_s),
                         limits.gamma_min_rad, limits.gamma_max_rad)
        pos[:, 0] += spd * np.cos(psi) * h
        pos[:, 1] += spd * np.sin(psi) * h
        pos[:, 2] += spd * np.tan(gam) * h


def in_flight_segments(in_flight: FloatArray | None, latency_s: float
                       ) -> list[tuple[float, FloatArray]]:
    """The latency window [0, latency_s] from now as (duration_s, command (3,)) segments,
    oldest first: in_flight (K, 4) rows [age_s, vx, vy, vz] ENU, the commands sent
    age_s ago (newest last), each in effect from latency_s − age_s until the next one's
    start. Uncovered time before the oldest is returned as a segment with command None
    (the vehicle flies on as it is)."""
    if latency_s <= 0.0:
        return []
    rows = np.zeros((0, 4)) if in_flight is None else np.asarray(in_flight, dtype=np.float64)
    if rows.ndim != 2 or rows.shape[1] != 4 or not np.all(np.isfinite(rows)):
        raise ValueError(f"in_flight: need finite (K, 4) rows [age_s, vx, vy, vz], got "
                         f"shape {rows.shape}")
    if np.any(np.diff(rows[:, 0]) > 0.0) or np.any(rows[:, 0] < 0.0):
        raise ValueError("in_flight: ages must be ≥ 0 and not increasing (newest last)")
    starts = np.clip(latency_s - rows[:, 0], 0.0, latency_s)
    ends = np.append(starts[1:], latency_s)
    segs: list[tuple[float, Any]] = []
    first = float(starts[0]) if rows.shape[0] else latency_s
    if first > 0.0:
        segs.append((first, None))
    for k in range(rows.shape[0]):
        if ends[k] - starts[k] > 1e-9:
            segs.append((float(ends[k] - starts[k]), rows[k, 1:]))
    return segs


def latency_state(p: FloatArray, v: FloatArray, limits: Any, resp: VehicleResponse,
                  in_flight: FloatArray | None = None
                  ) -> tuple[FloatArray, float, float, float]:
    """The vehicle when a command sent now takes effect, from the state p (3,), v (3,)
    ENU: latency_s of the commands already sent (`in_flight`, see `in_flight_segments`;
    without them, or before the oldest, the vehicle flies on as it is: its own velocity
    held). Returns position (3,), horizontal speed, heading, flight-path angle."""
    vh0 = math.hypot(v[0], v[1])
    spd = min(max(vh0, limits.v_min_mps), limits.v_max_mps)
    psi = math.atan2(v[1], v[0])
    gam = math.atan2(v[2], max(vh0, 1e-6))
    pos = np.array([[float(c) for c in p]])
    st = np.array([spd]), np.array([psi]), np.array([gam])
    for duration, sent in in_flight_segments(in_flight, resp.latency_s):
        if sent is None:                  # the vehicle's own motion, straight on
            pos[0] += np.asarray(v, dtype=np.float64)[:3] * duration
            continue
        _law(pos, *st, np.asarray(sent, dtype=np.float64).reshape(1, 3), duration, limits,
             resp)
    x, y, z = (float(c) for c in pos[0])
    spd, psi, gam = (float(a[0]) for a in st)
    return np.array([x, y, z]), spd, psi, gam


def fly_tick(p: FloatArray, v: FloatArray, cmd: FloatArray, limits: Any,
             resp: VehicleResponse, in_flight: FloatArray | None = None,
             start: tuple[FloatArray, float, float, float] | None = None
             ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """`latency_state` (or `start`, its result computed once), then one tick of commands
    cmd (C, 3); the emulator's Euler steps (airborne fixed wing, no wind).
    Returns position (C, 3), horizontal speed, heading and flight-path angle (C,)."""
    n = cmd.shape[0]
    p0, s0, h0, g0 = latency_state(p, v, limits, resp, in_flight) if start is None else start
    pos = np.repeat(np.asarray(p0, dtype=np.float64).reshape(1, 3), n, axis=0)
    spd, psi, gam = np.full(n, s0), np.full(n, h0), np.full(n, g0)
    _law(pos, spd, psi, gam, cmd, resp.tick_s, limits, resp)
    return pos, spd, psi, gam


def slowing_speed(v0: ArrayLike, t_s: FloatArray, v_min: float, resp: VehicleResponse
                  ) -> FloatArray:
    """Horizontal speed at times t_s after v_min is commanded at speed v0 ≥ v_min (scalar,
    or (C, 1) against t_s (K,) for (C, K)): the emulator's law in continuous time
    (decelerating at accel_max while the lag asks for more, then exponentially with τ_v)."""
    a, tau = resp.accel_max_mps2, resp.tau_v_s
    e0 = np.maximum(np.asarray(v0, dtype=np.float64) - v_min, 0.0)
    t1 = np.maximum(e0 - a * tau, 0.0) / a          # end of the accel-limited part
    e1 = np.minimum(e0, a * tau)
    e = np.where(t_s < t1, e0 - a * t_s, e1 * np.exp(-np.maximum(t_s - t1, 0.0) / tau))
    return v_min + e


def _slowing_time_s(v0: float, v_min: float, resp: VehicleResponse) -> float:
    """Time until the speed is within SETTLED_MPS of v_min (the turn is a circle then)."""
    a, tau = resp.accel_max_mps2, resp.tau_v_s
    e0 = max(v0 - v_min, 0.0)
    t1 = max(e0 - a * tau, 0.0) / a
    return t1 + tau * math.log(max(min(e0, a * tau) / SETTLED_MPS, 1.0))


def escape_reach_m(v0: float, dt_s: float, limits: Any, resp: VehicleResponse) -> float:
    """A bound on how far from the tick's end any escape gets (the straights of up to
    MAX_TURN_STARTS ticks, then a turn whose speed never exceeds v0)."""
    omega = resp.turn_rate_rad_s(limits.omega_max_rad_s, dt_s)
    vmax = max(v0, limits.v_min_mps)
    gmax = max(abs(limits.gamma_min_rad), abs(limits.gamma_max_rad))
    return (MAX_TURN_STARTS * resp.tick_s * vmax + 2.0 * vmax / omega) / math.cos(gmax)


def escape_duration_s(v0: float, dt_s: float, limits: Any, resp: VehicleResponse) -> float:
    """A bound on the time (from now) by which every escape of a candidate has been
    sampled: the tick, the longest straight, the slowing from v0 and one lap more."""
    omega = resp.turn_rate_rad_s(limits.omega_max_rad_s, dt_s)
    return ((MAX_TURN_STARTS + 2) * resp.tick_s + resp.latency_s + 2.0 * math.pi / omega
            + 4.0 * resp.tau_gamma_s
            + _slowing_time_s(max(v0, limits.v_min_mps), limits.v_min_mps, resp))


def lagged_scores(p: FloatArray, v_now: FloatArray, cands: FloatArray, dt_s: float,
                  limits: Any, near: Sequence[Any], thr: float,
                  distances: Any, resp: VehicleResponse,
                  starts: int = MAX_TURN_STARTS + 1, stride: int = 1,
                  field: kernels_distance.StaticField | None = None,
                  shallow_best: FloatArray | None = None,
                  start: tuple[FloatArray, float, float, float] | None = None,
                  bends: tuple[float, ...] = (),
                  bent_rows: NDArray[np.bool_] | None = None) -> FloatArray:
    """Per candidate (C,), its best lagged escape's worst margin (true distance − thr,
    less the sampling lip); ≥ 0 is viable.

    `distances(near, points, times)` is the least signed true-surface distance over near
    (escape_paths._min_distances). Each escape turn is sampled every sample_s while the UAV
    still slows and its flight-path angle levels off, then at N_CIRCLE fixed angles round
    the circle it then flies (so the continuation of an escape, one tick later, is judged on
    the same circle). Escapes are scored in chunks of turn starts; a candidate leaves the
    chunks once it has a viable escape or its straight has come nearer than thr (with bends,
    than thr plus its best escape's score: a candidate with no viable escape then keeps the
    best it has, not only the turn at once, for the guard's least-bad choice, so that a bent
    escape's continuation that falls a little short is still preferred). starts: only the
    turn starts 0 … starts − 1 (the guard's shallow first pass); stride: beyond
    SHALLOW_STARTS, only every stride-th turn start (the guard's deep pass over all
    candidates, which is the costly one when nothing is viable). field: near packed
    (`kernels_distance.pack`, static spheres, boxes and cylinders only): then the turns are
    scored by the compiled `kernels_distance.escape_best` (the same samples, each escape
    left once it cannot beat its candidate's best), `distances` unused. shallow_best: these
    candidates' scores from a pass with starts ≤ SHALLOW_STARTS; those turn starts are not
    scored again (the result is the same). start: the vehicle when the command takes effect,
    `latency_state` of the commands in flight (default: none in flight; `fly_tick`). bends
    (with field): the candidates the straight escapes leave without a viable one are scored
    on bent escapes too, their heading ramped by these fractions of ω_max a second
    (escape_lagged_bent.py), on the same turn starts. Only the candidates before the first
    one the straight escapes make viable (in the order given) are scored on bent escapes:
    the guard takes the first viable candidate, so the later ones' scores stay their
    straight ones; bent_rows (C,) bool: only those candidates may be (the guard's bound
    on their cost).
    """
    n_c = cands.shape[0]
    skip_short = not bends          # with the bends, a candidate keeps its best escape
    if start is None:
        start = latency_state(p, v_now, limits, resp)
    pos1, v1, psi1, g1 = fly_tick(p, v_now, cands, limits, resp, start=start)
    omega = resp.turn_rate_rad_s(limits.omega_max_rad_s, dt_s)
    v_min = limits.v_min_mps
    m_tick = max(1, math.ceil(resp.tick_s / resp.sample_s - 1e-9))
    hs = resp.tick_s / m_tick
    n_j = max(1, min(int(starts), MAX_TURN_STARTS + 1))
    n_line = (n_j - 1) * m_tick
    # the spiral: until settled (from the earliest turn start) and γ ≈ level
    n_turn = max(math.ceil((_slowing_time_s(float(v1.max()), v_min, resp)
                            + 4.0 * resp.tau_gamma_s) / hs), 1)
    k = np.arange(n_line + n_turn)
    spd = slowing_speed(v1[:, None], (k + 0.5) * hs, v_min, resp)         # (C, K)
    ds = spd * hs
    s_cum = np.concatenate([np.zeros((n_c, 1)), np.cumsum(ds[:, :n_line], axis=1)], axis=1)
    tan_g = np.tan(g1)
    lo_z = np.minimum(limits.h_min_m, pos1[:, 2])[:, None]
    hi_z = np.maximum(limits.h_max_m, pos1[:, 2])[:, None]
    line = np.empty((n_c, n_line + 1, 3))
    line[..., 0] = pos1[:, 0:1] + s_cum * np.cos(psi1)[:, None]
    line[..., 1] = pos1[:, 1:2] + s_cum * np.sin(psi1)[:, None]
    line[..., 2] = np.clip(pos1[:, 2:3] + tan_g[:, None] * s_cum, lo_z, hi_z)
    t_line = resp.latency_s + resp.tick_s + hs * np.arange(n_line + 1)
    i = np.arange(n_turn)
    g_turn = g1[:, None] * np.exp(-(i + 0.5) * hs / resp.tau_gamma_s)     # (C, L)
    g_end = np.abs(g1) * math.exp(-n_turn * hs / resp.tau_gamma_s)
    # the circle's samples: the chord between two, its residual slowing and climb
    r_c = (v_min + SETTLED_MPS) / omega
    lip_c = (r_c * math.sin(math.pi / N_CIRCLE) + SETTLED_MPS / omega
             + np.tan(g_end) * 2.0 * math.pi * r_c)
    lip = np.maximum(0.5 * ds.max(axis=1) / np.cos(g1) + 0.5, lip_c)     # (C,)
    if field is not None:
        d_line = kernels_distance.static_min_distance_m(field, line) - lip[:, None]
    else:
        d_line = distances(near, line, np.broadcast_to(t_line, line.shape[:-1])) - lip[:, None]
    prefix = np.minimum.accumulate(d_line, axis=1)                         # (C, n_line + 1)
    best = (np.full(n_c, -np.inf) if shallow_best is None
            else np.array(shallow_best, dtype=np.float64, copy=True))
    live = best < 0.0
    ang = omega * (i + 0.5) * hs
    tan_turn = np.tan(g_turn)
    if field is not None:
        hd = psi1[None, :, None] + np.array([1.0, -1.0])[:, None, None] * ang[None, None, :]
        cos_hd, sin_hd = np.cos(hd), np.sin(hd)                          # (2, C, L)
        escape_best = kernels_distance.kernel("escape_best")
        straight_turned = np.zeros((n_c, n_line + 1))
        straight_level = np.ones((n_c, n_line + 1))
    chunks = []
    for lo, hi in zip(_CHUNKS, _CHUNKS[1:] + (n_j,), strict=True):
        hi = min(hi, n_j)
        if lo >= hi:
            break
        js = np.arange(lo, hi)
        js = js[((js < SHALLOW_STARTS) & (shallow_best is None))
                | ((js >= SHALLOW_STARTS) & ((js - SHALLOW_STARTS) % stride == 0))]
        chunks.append(js)
        if not live.any():
            continue
        cs = np.flatnonzero(live)
        if js.size == 0:
            continue
        m = js * m_tick
        if field is not None:
            escape_best(cs, m, line, ds, cos_hd, sin_hd, tan_turn, psi1, spd, lo_z[:, 0],
                        hi_z[:, 0], lip, prefix, straight_turned, straight_level, omega,
                        hs, thr, skip_short, _COS, _SIN, field.kind, field.ref, field.dims,
                        best)
        else:
            ok = (prefix[cs][:, m] >= thr) | (m == 0)[None, :] | (not skip_short)
            got = _turn_scores(m, line[cs], t_line, ds[cs], spd[cs], ang, tan_turn[cs],
                               psi1[cs], omega, hs, lo_z[cs], hi_z[cs], near, distances,
                               lip[cs])                                # (Ca, J)
            score = np.where(ok, np.minimum(prefix[cs][:, m], got) - thr, -np.inf)
            best[cs] = np.maximum(best[cs], score.max(axis=1))
        # left once viable, or once its straight came nearer than thr (with the bends:
        # than thr plus its best escape's score, which it may still raise)
        end = prefix[:, min(hi, n_j - 1) * m_tick] - thr
        live &= (best < 0.0) & ((end >= 0.0) if skip_short else (end > best))
    # the bends: for the candidates before the first viable one (the guard takes the
    # first viable candidate in the order it gives them, `escape_candidates.lagged_pick`)
    first = int(np.argmax(best >= 0.0)) if np.any(best >= 0.0) else n_c
    cs = np.arange(first)
    if bent_rows is not None:
        cs = cs[np.asarray(bent_rows, dtype=bool)[:first]]
    if bends and field is not None and n_line > 0 and cs.size:
        arrays = {"pos1": pos1, "psi1": psi1, "g1": g1, "spd": spd, "ds": ds,
                  "cos_hd": cos_hd, "sin_hd": sin_hd, "tan_turn": tan_turn, "lo_z": lo_z,
                  "hi_z": hi_z, "lip": lip, "n_line": n_line, "m_tick": m_tick,
                  "omega": omega, "hs": hs, "circ_cos": _COS, "circ_sin": _SIN,
                  "cmd_heads": np.where(np.hypot(cands[:, 0], cands[:, 1]) > 1e-6,
                                        np.arctan2(cands[:, 1], cands[:, 0]), psi1),
                  "psi_eff": start[2], "best": best}
        best[cs] = escape_lagged_bent.bent_best(cs, chunks, arrays, field, thr, bends,
                                                limits, resp)
    return best


def _turn_scores(m: NDArray[np.int64], line: FloatArray, t_line: FloatArray,
                 ds: FloatArray, spd: FloatArray, ang: FloatArray, tan_turn: FloatArray,
                 psi1: FloatArray, omega: float, hs: float, lo_z: FloatArray,
                 hi_z: FloatArray, near: Sequence[Any], distances: Any,
                 lip: FloatArray) -> FloatArray:
    """(Ca, J): per candidate (its line (Ca, n + 1, 3), speeds (Ca, K), …), the least
    distance less lip over the better turn (left or right) of the escapes turning at
    sample indices m (J,) of the straight."""
    n_turn = ang.shape[0]
    n_c = line.shape[0]
    idx = m[:, None] + np.arange(n_turn)[None, :]                          # (J, L)
    seg = ds[:, idx]                                                       # (Ca, J, L)
    z = np.clip(line[:, m, 2][..., None] + np.cumsum(seg * tan_turn[:, None, :], axis=2),
                lo_z[..., None], hi_z[..., None])
    t0 = t_line[m]
    pts = np.empty((n_c, m.size, 2, n_turn + N_CIRCLE, 3))
    times = np.empty((n_c, m.size, 2, n_turn + N_CIRCLE))
    times[..., :n_turn] = (t0[:, None] + (np.arange(n_turn) + 1) * hs)[None, :, None, :]
    r = spd[:, m + n_turn - 1] / omega                                     # (Ca, J)
    for s, sign in enumerate((1.0, -1.0)):
        hd = psi1[:, None] + sign * ang[None, :]                          # (Ca, L)
        xs = line[:, m, 0][..., None] + np.cumsum(seg * np.cos(hd)[:, None, :], axis=2)
        ys = line[:, m, 1][..., None] + np.cumsum(seg * np.sin(hd)[:, None, :], axis=2)
        pts[:, :, s, :n_turn, 0], pts[:, :, s, :n_turn, 1] = xs, ys
        pts[:, :, s, :n_turn, 2] = z
        pts[:, :, s, n_turn:, 2] = z[..., -1:]
        psi_end = psi1 + sign * omega * n_turn * hs                     # heading at the end
        cx = xs[..., -1] - sign * r * np.sin(psi_end)[:, None]
        cy = ys[..., -1] + sign * r * np.cos(psi_end)[:, None]
        pts[:, :, s, n_turn:, 0] = cx[..., None] + r[..., None] * np.cos(_ANGLES)
        pts[:, :, s, n_turn:, 1] = cy[..., None] + r[..., None] * np.sin(_ANGLES)
        phi0 = psi_end - sign * 0.5 * math.pi                    # the end point's angle
        turned = np.mod(sign * (_ANGLES[None, :] - phi0[:, None]), 2.0 * math.pi)
        times[:, :, s, n_turn:] = ((t0 + n_turn * hs)[None, :, None]
                                   + turned[:, None, :] / omega)
    d = distances(near, pts, times).min(axis=3) - lip[:, None, None]       # (Ca, J, 2)
    return d.max(axis=2)
