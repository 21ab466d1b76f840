"""Run metrics: the figures of `spec/run-output.md` computed from recorded arrays.

Owns the in-memory model of a run (`UavTrack`, `TargetTrack`, `ObstacleTrack`,
`RunData`), the per-sample derived columns of trajectory.csv (horizontal speed, heading,
flight-path angle, turn rate), the eq. (3) sample check, clearance to the true obstacle
surfaces, the smoothness indices GS/LS (paper/NOTES.md), UAV spacing and the tracking
errors. Pure: no clock, no I/O; every function takes arrays and the Scenario.

Samples need not be uniform nor shared between UAVs (a live run records at telemetry
rate): quantities that compare two series (spacing, obstacles, tracking) interpolate the
other series linearly onto the first UAV's sample times; a simulation shares one time
grid, so nothing is interpolated there.

Tolerance: a limit counts as broken when the sample exceeds it by more than
`TOL_REL` = 1e-6 relative to the limit (with a floor of 1e-6 absolute), so a vehicle
flying exactly on a limit (the planner saturates there) is not flagged for rounding.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

TOL_REL = 1e-6
SETTLE_FRACTION = 0.10  # "within 10 % of R and H" (spec/run-output.md)


@dataclass(frozen=True)
class UavTrack:
    """One UAV's samples: t_s (S,), position_m (S, 3), velocity_mps (S, 3) ENU,
    planning_ms (S,) with NaN where the sample was not produced by a planner step."""

    t_s: np.ndarray
    position_m: np.ndarray
    velocity_mps: np.ndarray
    planning_ms: np.ndarray


@dataclass(frozen=True)
class TargetTrack:
    """Target samples: t_s (S,), true_m (S, 3) NaN where unknown, estimate_m (S, 3)
    NaN where the team had no estimate."""

    t_s: np.ndarray
    true_m: np.ndarray
    estimate_m: np.ndarray


@dataclass(frozen=True)
class ObstacleTrack:
    """An obstacle's reference point (`center` or `base`): t_s (S,), position_m (S, 3)."""

    t_s: np.ndarray
    position_m: np.ndarray


@dataclass(frozen=True)
class Quantisation:
    """The resolution of recorded telemetry: a live run's samples are MAVLink integers
    (GLOBAL_POSITION_INT: velocity in cm/s, time_boot_ms in ms), and a rate computed from
    them carries that rounding. A sample breaks a limit of eq. (3) only by more than the
    rounding can explain (`eq3_measurement_bound`); a simulation has none."""

    velocity_mps: float = 0.0
    time_s: float = 0.0
    altitude_m: float = 0.0


#: GLOBAL_POSITION_INT: vx/vy/vz int16 cm/s, time_boot_ms uint32 ms, alt int32 mm.
MAVLINK_TELEMETRY = Quantisation(velocity_mps=0.01, time_s=0.001, altitude_m=0.001)


@dataclass(frozen=True)
class RunData:
    """Everything a run folder holds, in memory. `uavs` keeps the scenario's order.
    `quantisation`: the telemetry resolution of a live run (None for a simulation).
    `guard`: what the escape guard did (`GuardLog.summary`), None when it was off or the
    run was read back from its folder."""

    scenario: Any
    uavs: Mapping[str, UavTrack]
    target: TargetTrack
    obstacles: Mapping[str, ObstacleTrack] = field(default_factory=dict)
    quantisation: Quantisation | None = None
    guard: Mapping[str, Mapping[str, Any]] | None = None


def wrap_pi(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to [−π, π)."""
    return (np.asarray(angle_rad) + np.pi) % (2.0 * np.pi) - np.pi


def derived_columns(track: UavTrack) -> dict[str, np.ndarray]:
    """The trajectory.csv columns computed from a track, each (S,).

    `speed_h` = ‖v_xy‖, `heading_deg` = atan2(vy, vx), `gamma_deg` = atan2(vz, ‖v_xy‖)
    (the velocity's flight-path angle), `turn_rate_dps` = wrapped heading change from the
    previous sample over the sample interval (NaN on the first sample).
    """
    v = np.asarray(track.velocity_mps, dtype=float)
    speed_h = np.hypot(v[:, 0], v[:, 1])
    heading_rad = np.arctan2(v[:, 1], v[:, 0])
    gamma_rad = np.arctan2(v[:, 2], speed_h)
    turn = np.full(len(speed_h), np.nan)
    if len(speed_h) > 1:
        dt = np.diff(np.asarray(track.t_s, dtype=float))
        dpsi = wrap_pi(np.diff(heading_rad))
        with np.errstate(divide="ignore", invalid="ignore"):
            turn[1:] = np.where(dt > 0, np.degrees(dpsi) / np.where(dt > 0, dt, 1.0), np.nan)
    return {
        "speed_h": speed_h,
        "heading_deg": np.degrees(heading_rad),
        "gamma_deg": np.degrees(gamma_rad),
        "turn_rate_dps": turn,
    }


def _tol(limit: float) -> float:
    return max(TOL_REL * abs(limit), 1e-6)


def eq3_excess(track: UavTrack, limits: Any) -> dict[str, np.ndarray]:
    """Per-sample excess over each eq. (3) limit (≤ 0 where the limit holds), (S,) each.

    Keys name the breach: 'speed_h < v_min', 'speed_h > v_max', 'gamma < gamma_min',
    'gamma > gamma_max', '|turn_rate| > omega_max', 'z < h_min', 'z > h_max'; units are
    the quantity's (m/s, deg, deg/s, m). The turn check is |ψ_k − ψ_{k−1}| ≤ ω_max Δt_k,
    expressed as a rate.
    """
    d = derived_columns(track)
    z = np.asarray(track.position_m, dtype=float)[:, 2]
    turn = np.nan_to_num(np.abs(d["turn_rate_dps"]), nan=0.0)
    return {
        "speed_h < v_min": limits.v_min_mps - d["speed_h"],
        "speed_h > v_max": d["speed_h"] - limits.v_max_mps,
        "gamma < gamma_min": limits.gamma_min_deg - d["gamma_deg"],
        "gamma > gamma_max": d["gamma_deg"] - limits.gamma_max_deg,
        "|turn_rate| > omega_max": turn - limits.omega_max_dps,
        "z < h_min": limits.h_min_m - z,
        "z > h_max": z - limits.h_max_m,
    }


def eq3_measurement_bound(track: UavTrack, q: Quantisation | None) -> dict[str, np.ndarray]:
    """Per-sample bound on how far rounding alone can move each eq. (3) quantity, (S,)
    each, keyed as `eq3_excess`. Velocity components off by up to one quantum each move
    the horizontal speed by ≤ √2·q_v, γ and ψ by ≤ 2·q_v/v_h rad, and a turn rate over
    Δt by ≤ (2·δψ)/Δt + |ψ̇|·2·q_t/Δt (two stamps, each off by one time quantum)."""
    n = len(np.asarray(track.t_s))
    zero = np.zeros(n)
    if q is None:
        return dict.fromkeys(_EQ3_LIMIT_ATTR, zero)
    d = derived_columns(track)
    vh = np.maximum(d["speed_h"], 1e-3)
    dv = math.sqrt(2.0) * q.velocity_mps
    dang = np.minimum(2.0 * q.velocity_mps / vh, np.pi)  # rad
    turn = zero.copy()
    if n > 1:
        dt = np.maximum(np.diff(np.asarray(track.t_s, dtype=float)), 1e-9)
        rate = np.nan_to_num(np.abs(d["turn_rate_dps"][1:]), nan=0.0)
        turn[1:] = np.degrees(2.0 * dang[1:] / dt) + rate * 2.0 * q.time_s / dt
    gam = np.degrees(dang)
    return {"speed_h < v_min": zero + dv, "speed_h > v_max": zero + dv,
            "gamma < gamma_min": gam, "gamma > gamma_max": gam,
            "|turn_rate| > omega_max": turn,
            "z < h_min": zero + q.altitude_m, "z > h_max": zero + q.altitude_m}


_EQ3_LIMIT_ATTR = {
    "speed_h < v_min": "v_min_mps",
    "speed_h > v_max": "v_max_mps",
    "gamma < gamma_min": "gamma_min_deg",
    "gamma > gamma_max": "gamma_max_deg",
    "|turn_rate| > omega_max": "omega_max_dps",
    "z < h_min": "h_min_m",
    "z > h_max": "h_max_m",
}


def violation_spans(t_s: np.ndarray, excess: np.ndarray, tol: float, what: str) -> list[dict]:
    """Group consecutive samples with excess > tol into breaches.

    Each breach: {"what", "t_start_s", "t_end_s", "samples", "t_worst_s", "by"} where
    `by` is the largest excess (in the quantity's unit).
    """
    bad = np.asarray(excess) > tol
    if not bad.any():
        return []
    idx = np.flatnonzero(bad)
    breaks = np.flatnonzero(np.diff(idx) > 1)
    starts = np.concatenate(([idx[0]], idx[breaks + 1]))
    ends = np.concatenate((idx[breaks], [idx[-1]]))
    out = []
    for a, b in zip(starts, ends, strict=True):
        seg = excess[a : b + 1]
        k = a + int(np.argmax(seg))
        out.append({
            "what": what,
            "t_start_s": float(t_s[a]),
            "t_end_s": float(t_s[b]),
            "samples": int(b - a + 1),
            "t_worst_s": float(t_s[k]),
            "by": round(float(excess[k]), 6),
        })
    return out


def smoothness_deg(position_m: np.ndarray) -> tuple[float, float]:
    """(GS, LS) in degrees: max and mean angle between consecutive displacements.

    d_k = P_{k+1} − P_k, δ_k = ∠(d_{k−1}, d_k) (paper/NOTES.md); zero-length steps are
    skipped. NaN when fewer than two non-zero steps.
    """
    d = np.diff(np.asarray(position_m, dtype=float), axis=0)
    n = np.linalg.norm(d, axis=1)
    d = d[n > 1e-9]
    n = n[n > 1e-9]
    if len(d) < 2:
        return math.nan, math.nan
    cos = np.einsum("ij,ij->i", d[:-1], d[1:]) / (n[:-1] * n[1:])
    delta = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    return float(delta.max()), float(delta.mean())


def _on_dt_grid(t_s: np.ndarray, position_m: np.ndarray, dt_s: float) -> np.ndarray:
    """Positions resampled every dt_s when recorded faster (a live run's telemetry), so
    GS/LS measure the change of direction per ΔT as in Table 3; else as recorded."""
    t = np.asarray(t_s, dtype=float)
    if len(t) < 3 or np.median(np.diff(t)) >= 0.9 * dt_s:
        return np.asarray(position_m, dtype=float)
    grid = np.arange(t[0], t[-1] + 1e-9, dt_s)
    return _interp(grid, t, position_m)


def _interp(t_to: np.ndarray, t_from: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Linear interpolation of (S, 3) values onto t_to (exact when the grids agree)."""
    t_from = np.asarray(t_from, dtype=float)
    values = np.asarray(values, dtype=float)
    if len(t_from) == len(t_to) and np.array_equal(t_from, t_to):
        return values.copy()
    out = np.full((len(t_to), values.shape[1]), np.nan)
    ok = np.all(np.isfinite(values), axis=1)
    if ok.sum() == 0:
        return out
    for c in range(values.shape[1]):
        out[:, c] = np.interp(t_to, t_from[ok], values[ok, c], left=np.nan, right=np.nan)
    return out


def obstacle_reference_m(spec: Any, t_s: np.ndarray, recorded: ObstacleTrack | None) -> np.ndarray:
    """Obstacle reference point at t_s (S, 3): the recorded track when there is one
    (interpolated), else the scenario's motion."""
    if recorded is not None and len(recorded.t_s) > 0:
        ref = _interp(t_s, recorded.t_s, recorded.position_m)
        if np.all(np.isfinite(ref)):
            return ref
        missing = ~np.all(np.isfinite(ref), axis=1)
        ref[missing] = np.asarray(spec.motion.position_m(np.asarray(t_s)[missing]), dtype=float)
        return ref
    return np.asarray(spec.motion.position_m(np.asarray(t_s, dtype=float)), dtype=float).reshape(
        len(t_s), 3
    )


def clearance_m(spec: Any, track: UavTrack, recorded: ObstacleTrack | None) -> np.ndarray:
    """Signed distance (S,) of a UAV to an obstacle's true surface, NaN while inactive."""
    from companion.geometry import signed_distance_m

    t = np.asarray(track.t_s, dtype=float)
    pos = np.asarray(track.position_m, dtype=float)
    active = np.array([bool(spec.active(float(tk))) for tk in t], dtype=bool)
    out = np.full(len(t), np.nan)
    if not active.any():
        return out
    ref = obstacle_reference_m(spec, t, recorded)
    k = np.flatnonzero(active)
    # distance depends on p − reference only: one vectorised call for every sample
    out[k] = signed_distance_m(spec, np.zeros(3), pos[k] - ref[k])
    return out


def target_reference_m(target: TargetTrack, t_s: np.ndarray) -> np.ndarray:
    """The target position used for tracking errors (S, 3): truth where recorded, else
    the team's estimate (a live run has no truth)."""
    true = _interp(t_s, target.t_s, target.true_m)
    est = _interp(t_s, target.t_s, target.estimate_m)
    return np.where(np.isfinite(true), true, est)


def tracking_series(sc: Any, uavs: Mapping[str, UavTrack], target: TargetTrack) -> dict:
    """Tracking quantities on the first UAV's time grid.

    Returns {"t_s" (S,), "ids", "radius_m" (S, N) horizontal distance to the target,
    "height_m" (S, N) height above it, "phase_rad" (S, N) atan2 phase around it,
    "phase_error_rad" (S, N−1) wrap(φ_{i+1} − φ_i − 2π/N)}.
    """
    ids = list(uavs)
    t = np.asarray(uavs[ids[0]].t_s, dtype=float)
    tgt = target_reference_m(target, t)
    pos = np.stack([_interp(t, uavs[i].t_s, uavs[i].position_m) for i in ids], axis=1)
    rel = pos - tgt[:, None, :]
    radius = np.hypot(rel[..., 0], rel[..., 1])
    phase = np.arctan2(rel[..., 1], rel[..., 0])
    n = len(ids)
    perr = wrap_pi(np.diff(phase, axis=1) - 2.0 * np.pi / n) if n > 1 else np.zeros((len(t), 0))
    return {"t_s": t, "ids": ids, "radius_m": radius, "height_m": rel[..., 2],
            "phase_rad": phase, "phase_error_rad": perr}


def settle_index(series: dict, radius_m: float, height_m: float) -> int | None:
    """First sample index from which every UAV stays within 10 % of R and H, or None."""
    ok = (np.abs(series["radius_m"] - radius_m) <= SETTLE_FRACTION * radius_m) & (
        np.abs(series["height_m"] - height_m) <= SETTLE_FRACTION * height_m
    )
    all_ok = np.all(ok, axis=1)
    if len(all_ok) == 0 or not all_ok[-1]:
        return None
    bad = np.flatnonzero(~all_ok)
    return 0 if len(bad) == 0 else int(bad[-1] + 1)


def _rms(x: np.ndarray) -> float | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return float(np.sqrt(np.mean(x**2))) if x.size else None


def estimate_error(target: TargetTrack) -> dict | None:
    """How far the team's target estimate was from the truth (m): {"final", "max"} over
    the samples holding both, None if none does (a live run has no truth). A final error
    beyond the detection radius means the team was not watching the target at the end:
    lost, or never found (docs/estimation.md)."""
    err = np.linalg.norm(np.asarray(target.estimate_m, dtype=float)
                         - np.asarray(target.true_m, dtype=float), axis=1)
    k = np.flatnonzero(np.isfinite(err))
    if not k.size:
        return None
    return {"final": float(err[k[-1]]), "max": float(err[k].max())}


def tracking_metrics(sc: Any, uavs: Mapping[str, UavTrack], target: TargetTrack) -> dict:
    """RMS radius / height / phase errors after settle_time_s (None if never settled),
    and the target estimate's error (`estimate_error`)."""
    series = tracking_series(sc, uavs, target)
    R = sc.tracking.standoff_radius_m
    H = sc.tracking.height_m
    k = settle_index(series, R, H)
    est = {"estimate_error_m": estimate_error(target)}
    if k is None:
        return {"radius_error_rms_m": None, "height_error_rms_m": None,
                "phase_error_rms_rad": None, "settle_time_s": None} | est
    perr = series["phase_error_rad"][k:]
    return {
        "radius_error_rms_m": _rms(series["radius_m"][k:] - R),
        "height_error_rms_m": _rms(series["height_m"][k:] - H),
        "phase_error_rms_rad": _rms(perr) if perr.size else None,
        "settle_time_s": float(series["t_s"][k]),
    } | est


def spacing(uavs: Mapping[str, UavTrack]) -> dict[str, np.ndarray]:
    """Distance per pair 'a-b' (a listed before b) on a's time grid, (S,) each."""
    ids = list(uavs)
    out = {}
    for a_i, a in enumerate(ids):
        ta = np.asarray(uavs[a].t_s, dtype=float)
        for b in ids[a_i + 1 :]:
            pb = _interp(ta, uavs[b].t_s, uavs[b].position_m)
            out[f"{a}-{b}"] = np.linalg.norm(np.asarray(uavs[a].position_m) - pb, axis=1)
    return out


def _range(x: np.ndarray) -> list[float] | None:
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    return [round(float(x.min()), 6), round(float(x.max()), 6)] if x.size else None


def _round(x: float | None, nd: int = 6) -> float | None:
    return None if x is None or not math.isfinite(x) else round(float(x), nd)


def uav_metrics(sc: Any, track: UavTrack, obstacles: Mapping[str, ObstacleTrack],
                quantisation: Quantisation | None = None) -> dict:
    """The per-UAV block of metrics.json (eq. (3) judged net of the telemetry rounding
    when `quantisation` is given: see Quantisation)."""
    t = np.asarray(track.t_s, dtype=float)
    d = derived_columns(track)
    violations: list[dict] = []
    bound = eq3_measurement_bound(track, quantisation)
    for what, excess in eq3_excess(track, sc.limits).items():
        violations += violation_spans(t, excess - bound[what],
                                      _tol(getattr(sc.limits, _EQ3_LIMIT_ATTR[what])), what)
    buffer_m = sc.avoidance.buffer_m
    by_obstacle: dict[str, float | None] = {}
    for spec in sc.obstacles:
        c = clearance_m(spec, track, obstacles.get(spec.id))
        by_obstacle[spec.id] = _round(float(np.nanmin(c))) if np.isfinite(c).any() else None
        excess = np.nan_to_num(buffer_m - c, nan=-np.inf)
        violations += violation_spans(t, excess, _tol(buffer_m), f"clearance({spec.id}) < buffer")
    finite = [v for v in by_obstacle.values() if v is not None]
    gs, ls = smoothness_deg(_on_dt_grid(t, track.position_m, float(sc.dt_s)))
    violations.sort(key=lambda v: (v["t_start_s"], v["what"]))
    return {
        "min_clearance_m": min(finite) if finite else None,
        "min_clearance_by_obstacle_m": by_obstacle,
        "global_smoothness_deg": _round(gs),
        "local_smoothness_deg": _round(ls),
        "gamma_deg": _range(d["gamma_deg"]),
        "turn_rate_dps": _range(d["turn_rate_dps"]),
        "speed_h_mps": _range(d["speed_h"]),
        "altitude_m": _range(np.asarray(track.position_m)[:, 2]),
        "feasible": not violations,
        "violations": violations,
    }


def planning_stats(uavs: Mapping[str, UavTrack]) -> dict[str, float | None]:
    """p50 / p99 / max of the recorded planning_ms (None when nothing was planned)."""
    vals = np.concatenate([np.asarray(u.planning_ms, dtype=float) for u in uavs.values()])
    vals = vals[np.isfinite(vals)]
    if not vals.size:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": _round(float(np.percentile(vals, 50)), 4),
            "p99": _round(float(np.percentile(vals, 99)), 4),
            "max": _round(float(vals.max()), 4)}


def compute_metrics(sc: Any, trajectory: Mapping[str, UavTrack], target: TargetTrack,
                    obstacles: Mapping[str, ObstacleTrack] | None = None,
                    quantisation: Quantisation | None = None) -> dict:
    """metrics.json as a dict (spec/run-output.md), plus two project additions:
    `spacing_violations` (pairs outside [d_safe, d_inf]) and a top-level `feasible`
    (every UAV feasible and no spacing violation)."""
    if not trajectory:
        raise ValueError("compute_metrics: the trajectory has no UAV")
    obstacles = obstacles or {}
    uav = {uid: uav_metrics(sc, tr, obstacles, quantisation) for uid, tr in trajectory.items()}
    d_safe, d_inf = sc.cooperation.d_safe_m, sc.cooperation.d_inf_m
    first = next(iter(trajectory.values()))
    pairs = spacing(trajectory)
    spacing_m = {k: _range(v) for k, v in pairs.items()}
    spacing_violations: list[dict] = []
    for k, v in pairs.items():
        t_pair = trajectory[k.split("-")[0]].t_s  # spacing() is on the pair's first UAV
        spacing_violations += violation_spans(t_pair, np.nan_to_num(d_safe - v, nan=-np.inf),
                                              _tol(d_safe), f"spacing({k}) < d_safe")
        spacing_violations += violation_spans(t_pair, np.nan_to_num(v - d_inf, nan=-np.inf),
                                              _tol(d_inf), f"spacing({k}) > d_inf")
    return {
        "scenario": sc.name,
        "horizon": int(sc.rolling.horizon),
        "dt_s": float(sc.dt_s),
        "samples": int(len(first.t_s)),
        "planning_ms": planning_stats(trajectory),
        "uav": uav,
        "spacing_m": spacing_m,
        "spacing_violations": spacing_violations,
        "tracking": tracking_metrics(sc, trajectory, target),
        "feasible": all(u["feasible"] for u in uav.values()) and not spacing_violations,
    }


def run_metrics(run: RunData) -> dict:
    """compute_metrics on a RunData, with "escape_guard" (run.guard) when it is known."""
    m = compute_metrics(run.scenario, run.uavs, run.target, run.obstacles, run.quantisation)
    if run.guard is not None:
        m["escape_guard"] = {uid: dict(a) for uid, a in run.guard.items()}
    return m
