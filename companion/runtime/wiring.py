"""The live run's per-vehicle wiring: a `VehicleLink` and a `SetpointStreamer` for each
vehicle this process flies, and its state-bus node (in-process hub or MQTT), and what
each vehicle publishes on it (`publish_state`, `publish_plan`). Called by
`TeamRuntime` on a running runtime `rt`.
"""

from __future__ import annotations

import math
from typing import Any

from companion.bus import MemoryBus, MqttBus, MqttSettings, PlanMsg, StateMsg, Topics
from companion.mavlink import (
    Codec,
    Geodetic,
    SetpointLimits,
    SetpointStreamer,
    StreamerCore,
    VehicleLink,
    dialect_for,
)


def create_links(rt: Any) -> None:
    """A link and a setpoint streamer per vehicle rt flies (rt.links, rt.streamers); the
    setpoint limits allow the scenario's v_max along its steepest γ, plus 1 m/s."""
    o = rt.sc.origin
    origin = Geodetic(o.lat_deg, o.lon_deg, o.alt_m)
    lim = rt.sc.limits
    limits = SetpointLimits(v_max_mps=lim.v_max_mps / math.cos(math.radians(
        max(abs(lim.gamma_min_deg), abs(lim.gamma_max_deg)))) + 1.0,
        vz_max_mps=lim.v_max_mps * math.tan(math.radians(max(
            abs(lim.gamma_min_deg), abs(lim.gamma_max_deg)))) + 1.0)
    for vid in rt.own:
        v = rt.cfg.vehicle(vid)
        dialect = dialect_for(v.autopilot, "plane" if v.airframe == "fixed-wing"
                              else "copter")
        link = VehicleLink(v.url, vehicle_sysid=v.sysid, vehicle_compid=v.compid,
                           dialect=dialect, origin=origin,
                           codec=Codec(rt.cfg.companion_sysid, rt.cfg.companion_compid),
                           clock=rt.clock, tlog=rt.tlog,
                           timeout_s=rt.cfg.failsafe.link_timeout_s, limits=limits)
        link.add_listener(rt._telemetry_listener(vid, link))
        rt.links[vid] = link
        hold_policy = "zero_velocity" if v.airframe == "multirotor" else "mode"
        rt.streamers[vid] = SetpointStreamer(
            link, StreamerCore(max(10.0, rt.cfg.setpoint_rate_hz), hold_policy),
            on_sent=rt._latency_recorder(vid))


def create_buses(rt: Any) -> None:
    """A bus node per vehicle rt flies (rt.buses): on rt's in-process hub for a memory://
    bus, else an MQTT client of the run config's broker."""
    topics = Topics(rt.cfg.mission or rt.sc.name)
    vehicles = rt.order
    for vid in rt.own:
        if rt.cfg.bus.kind == "memory":
            bus = MemoryBus(rt.hub, vid, topics, clock=rt._bus_clock,
                            vehicles=vehicles)
        else:
            host, port = rt.cfg.bus.host_port
            settings = MqttSettings(host=host, port=port, username=rt.cfg.bus.username,
                                    password=rt.cfg.bus.resolve_password(),
                                    keepalive_s=max(1, int(rt.cfg.bus.keepalive_s)),
                                    tcp_nodelay=rt.cfg.bus.tcp_nodelay)
            bus = MqttBus(vid, topics, settings, clock=rt._bus_clock, vehicles=vehicles)
        rt.buses[vid] = bus


async def publish_state(rt: Any, vid: str, t: float, track: Any) -> None:
    """Publish vehicle vid's state on its bus node (none: nothing): the track's position
    and velocity (ENU) at mission time t, with its mode, arming and whether it is fresh."""
    bus = rt.buses.get(vid)
    if bus is None:
        return
    tel = rt.links[vid].telemetry
    v = track.velocity_enu_mps
    vh = math.hypot(v[0], v[1])
    await bus.publish(StateMsg(
        vid, 0, t, tuple(map(float, track.position_enu_m)), tuple(map(float, v)),
        math.degrees(math.atan2(v[1], v[0])), math.degrees(math.atan2(v[2], vh)),
        tel.mode, tel.armed, t - track.t_s <= rt.cfg.failsafe.link_timeout_s,
        max(0.0, t - track.t_s)))


async def publish_plan(rt: Any, vid: str, t: float, track: Any, ubar: Any) -> None:
    """Publish vehicle vid's planned ū (ENU, m/s) from the track's position at time t."""
    bus = rt.buses.get(vid)
    if bus is not None:
        await bus.publish(PlanMsg(vid, 0, t, tuple(map(float, track.position_enu_m)),
                                  tuple(map(float, ubar)), float(rt.sc.dt_s)))
