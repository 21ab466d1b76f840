"""The live status of a run: one row per vehicle (mode, link, distances, setpoint rate).

Owns `VehicleStatus` and the function that fills it from a running `TeamRuntime`; the
board that shows it is in `companion.runtime.launch`.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from companion.geometry import signed_distance_m


@dataclass
class VehicleStatus:
    id: str
    mode: str = "—"
    armed: bool = False
    alive: bool = False
    position_m: tuple[float, float, float] | None = None
    speed_h_mps: float | None = None
    target_distance_m: float | None = None
    nearest_clearance_m: float | None = None
    setpoint_rate_hz: float = 0.0
    setpoint_age_s: float | None = None
    role: str = ""



def vehicle_rows(rt: Any) -> list[VehicleStatus]:
    """One status row per own vehicle of a running TeamRuntime."""

    t = rt.mission_t() if rt.t0 is not None else 0.0
    target_p, _ = rt.world.true_target(t)
    rows = []
    for vid in rt.own:
        link, streamer = rt.links[vid], rt.streamers[vid]
        tel = link.telemetry
        s = VehicleStatus(vid, tel.mode, tel.armed, link.alive,
                          role="leader" if vid == rt.leader else "follower")
        if tel.position_enu_m is not None:
            p = np.array(tuple(tel.position_enu_m))
            s.position_m = (float(p[0]), float(p[1]), float(p[2]))
            s.target_distance_m = float(np.hypot(*(p[:2] - target_p[:2])))
            clear = [float(signed_distance_m(o, np.asarray(o.motion.position_m(t)), p))
                     for o in rt.sc.obstacles if o.active(t)]
            s.nearest_clearance_m = min(clear) if clear else None
        if tel.velocity_enu_mps is not None:
            s.speed_h_mps = math.hypot(tel.velocity_enu_mps.east, tel.velocity_enu_mps.north)
        now = time.monotonic()
        t_prev, n_prev = rt._sent_prev.get(vid, (now, streamer.sent))
        if now > t_prev:
            s.setpoint_rate_hz = (streamer.sent - n_prev) / (now - t_prev) / \
                rt.clock.speed_factor
        rt._sent_prev[vid] = (now, streamer.sent)
        plan = streamer.core.plan
        if plan is not None:
            s.setpoint_age_s = rt.clock.now() - plan.issued_s
        rows.append(s)
    return rows


def _jsonable(obj: Any) -> Any:
    """Counters as JSON: mapping keys to strings (the bus counts drops by tuples)."""
    if isinstance(obj, dict):
        return {k if isinstance(k, str) else " ".join(map(str, k)) if isinstance(k, tuple)
                else str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    return obj


#: a run that planned at less than this fraction of plan_rate_hz is warned of
PLAN_RATE_WARN_FRACTION = 0.8


def run_counters(rt: Any) -> dict[str, Any]:
    """The `live` block of a live run's metrics.json."""
    counters: dict[str, Any] = {"ticks": rt.tick_count,
                                "events": [list(e) for e in rt.events]}
    span = getattr(rt, "tick_span", None)
    if span is not None and span[1] > span[0]:   # plans per mission second, as flown
        counters["plan_rate_hz"] = (rt.tick_count - 1) / (span[1] - span[0])
    for vid, link in rt.links.items():
        counters[vid] = {
            "setpoints_sent": rt.streamers[vid].sent,
            "spoofed": link.counters.spoofed, "not_for_us": link.counters.not_for_us,
            "refused_setpoints": link.counters.refused_setpoints,
            "bad_frames": link.codec.stats.bad_frames,
            "samples": rt.recorder.samples(vid)}
    for vid, bus in rt.buses.items():
        # not dataclasses.asdict: it rebuilds a Counter from its items, mangling the keys
        counters[f"bus {vid}"] = {f.name: _jsonable(dict(v) if isinstance(v, dict) else v)
                                  for f in dataclasses.fields(bus.stats)
                                  for v in (getattr(bus.stats, f.name),)}
    for name in ("planning_ms", "loop_lag_ms"):
        values = getattr(rt, name)
        if values:
            counters[name] = _spread(values)
            del counters[name]["n"]
    for vid, values in rt.latency_ms.items():
        counters[vid]["telemetry_to_setpoint_ms"] = _spread(values)
    for vid, values in rt.telemetry_delay_s.items():
        counters[vid]["telemetry_delay_ms"] = _spread(values, scale=1e3)
    if rt.rolling is not None:
        counters["rolling"] = {"searches": rt.rolling.searches,
                               "failures": rt.rolling.failures}
    if getattr(rt, "plan_worker", None) is not None:
        counters["plan_worker"] = rt.plan_worker.counters()
    return counters


def _spread(values: Any, scale: float = 1.0) -> dict[str, float | int]:
    """p50, p99, max and count of `values` × `scale` (a non-empty sequence)."""
    a = np.asarray(values, dtype=float) * scale
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "n": int(a.size)}


def plan_rate_warning(counters: dict[str, Any], cfg: Any) -> str | None:
    """Why the run's plan rate is worth a warning (below PLAN_RATE_WARN_FRACTION of
    `companion.plan_rate_hz`: the machine did not keep up at this speed factor, and the
    escape guard models a command flown one configured tick), else None."""
    got = counters.get("plan_rate_hz")
    want = cfg.plan_rate_hz
    if got is None or got >= PLAN_RATE_WARN_FRACTION * want:
        return None
    return (f"planned at {got:.1f} Hz of mission time, against companion.plan_rate_hz "
            f"{want:g} Hz: this machine did not keep up at speed factor "
            f"{cfg.speed_factor:g} (each command was flown longer than the escape guard "
            f"models); fly at a lower --speed-factor (metrics.json live.plan_rate_hz)")
