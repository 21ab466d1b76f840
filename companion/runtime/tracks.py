"""The team's tracks in a live run: each vehicle's newest state, fresh or lost.

Owns `Track` (a vehicle's latest state in mission time, what failsafe.Track describes)
and `vehicle_tracks(rt, t)`: from the links' telemetry (stamped when the vehicle took
the sample) and, in a distributed run, the peers' bus states, which vehicles the
planner flies with (fresh) and which the failsafes turn into obstacles (lost).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np


@dataclass(frozen=True)
class Track:
    """A vehicle's latest state in mission time (what failsafe.Track describes)."""

    t_s: float
    position_enu_m: np.ndarray
    velocity_enu_mps: np.ndarray


def vehicle_tracks(rt: Any, t: float) -> tuple[dict[str, Track], dict[str, Track]]:
    """(fresh, lost) tracks of every vehicle this process knows, in mission time."""
    fresh: dict[str, Track] = {}
    lost: dict[str, Track] = {}
    for vid, link in rt.links.items():
        tel = link.telemetry
        if tel.position_enu_m is None or tel.velocity_enu_mps is None:
            continue
        # stamped when the vehicle took it, not when it reached us (docs/runtime.md,
        # "Telemetry age"): a late sample is extrapolated over its real age
        heard = (tel.position_sample_s if tel.position_sample_s is not None
                 else tel.last_heard_s.get("GLOBAL_POSITION_INT", -math.inf))
        track = Track(heard - (rt.t0 or 0.0), np.array(tuple(tel.position_enu_m)),
                      np.array(tuple(tel.velocity_enu_mps)))
        # the planner needs positions: a vehicle is lost when its position stream is
        # older than the link timeout (heartbeat liveness is shown, not acted on)
        ok = t - track.t_s <= rt.cfg.failsafe.link_timeout_s
        (fresh if ok else lost)[vid] = track
    if rt.distributed:
        receiver = rt.buses[rt.own[0]].receiver
        for vid, msg in receiver.states.items():
            if vid in fresh or vid in lost:
                continue
            track = Track(msg.t_s, np.asarray(msg.position_enu_m, dtype=float),
                          np.asarray(msg.velocity_enu_mps, dtype=float))
            stale = t - msg.t_s > rt.fs.peer_timeout_s or not msg.link_ok
            (lost if stale else fresh)[vid] = track
    return fresh, lost
