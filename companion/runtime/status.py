"""The live status of a run: one row per vehicle (mode, link, distances, setpoint rate).

Owns `VehicleStatus` and the function that fills it from a running `TeamRuntime`; the
board that shows it is in `companion.runtime.launch`.
"""

from __future__ import annotations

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

