"""Events of a live run: operator commands from the bus, vehicles lost and recovered,
leadership changes, positions arriving late. Each acts on a running `TeamRuntime` and
records what happened (`rt.events`, logged) so the run folder's metrics tell it
afterwards.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from companion.mavlink import codec as C

log = logging.getLogger("companion.runtime.team")
#: a position arriving this late (mission s) is warned of (`note_delays`)
LATE_WARN_S = 0.5


def operator_commands(rt: Any, t: float) -> None:
    """Act once on each operator command of the bus (`swarm/<mission>/command`):
    hold — stop sending plans (the streamer holds); resume — plan again; return /
    land — RTL / LAND commanded, and the vehicle is no longer planned."""
    if not rt.buses:
        return
    receiver = rt.buses[rt.own[0]].receiver
    for cmd in receiver.live_commands(t):
        if cmd.id in rt.commands_done:
            continue
        rt.commands_done.add(cmd.id)
        targets = [v for v in rt.own if not cmd.vehicles or v in cmd.vehicles]
        if not targets:
            continue
        rt.events.append((t, f"command {cmd.action}", ",".join(targets)))
        log.warning("t=%.1f s: operator %s: %s %s", t, cmd.sender, cmd.action, targets)
        for vid in targets:
            if cmd.action == "resume":
                rt.operator_hold.discard(vid)
                continue
            rt.operator_hold.add(vid)
            link = rt.links[vid]
            if cmd.action in ("return", "land"):
                spec = (C.rtl if cmd.action == "return" else C.land)(link.sysid, link.compid)
                task = asyncio.ensure_future(link.command(spec, step=cmd.action))
                task.add_done_callback(lambda f: f.cancelled() or f.exception())


def note_losses(rt: Any, t: float, fresh: dict[str, Any], lost: dict[str, Any]) -> None:
    """Log and count each vehicle's loss and recovery, and leadership changes."""
    for vid in lost:
        if vid not in rt.lost_at:
            rt.lost_at[vid] = t
            rt.events.append((t, "lost", vid))
            log.warning("t=%.1f s: %s lost (last state %.1f s old): avoided as an "
                        "obstacle at its last track", t, vid, t - lost[vid].t_s)
    for vid in list(rt.lost_at):
        if vid in fresh:
            del rt.lost_at[vid]
            rt.events.append((t, "recovered", vid))
            log.warning("t=%.1f s: %s back in the team", t, vid)
    leader = next((v for v in rt.order if v in fresh), None)
    if leader != rt.leader:
        if rt.leader is not None:
            rt.events.append((t, "leader", leader or "-"))
            log.warning("t=%.1f s: %s leads now", t, leader)
        rt.leader = leader


def note_modes(rt: Any, t: float) -> None:
    """Record each vehicle of ours leaving OFFBOARD/GUIDED by someone else's hand — an
    autopilot failsafe (PX4's offboard loss, a geofence), a pilot — once per departure,
    and its return: its setpoints are then ignored, and the run folder must say so. Our
    own hold (the streamer's stale-plan rule) is not a departure."""
    for vid in rt.own:
        link = rt.links[vid]
        mode, d = link.telemetry.mode, link.dialect
        if mode in (None, "UNKNOWN") or vid in rt.operator_hold:  # an operator's command
            continue
        ours = mode == d.offboard_mode or (mode == d.hold_mode and
                                           rt.streamers[vid].in_own_hold)
        if not ours and vid not in rt.mode_lost:
            rt.mode_lost.add(vid)
            rt.events.append((t, f"mode {mode}", vid))
            log.warning("t=%.1f s: %s in %s, not set by the companion (an autopilot "
                        "failsafe or a pilot): its setpoints are ignored", t, vid, mode)
        elif ours and vid in rt.mode_lost and mode == d.offboard_mode:
            rt.mode_lost.discard(vid)
            rt.events.append((t, f"mode {mode}", vid))
            log.warning("t=%.1f s: %s back in %s", t, vid, mode)


def note_delays(rt: Any, t: float) -> None:
    """Record (`rt.telemetry_delay_s`) how late each own vehicle's newest position
    arrived after it was taken (`VehicleTelemetry.position_sample_s`); warn once per
    vehicle when over LATE_WARN_S: the process is not keeping up with its vehicles."""
    for vid in rt.own:
        tel = rt.links[vid].telemetry
        heard = tel.last_heard_s.get("GLOBAL_POSITION_INT")
        if heard is None or tel.position_sample_s is None:
            continue
        delay = heard - tel.position_sample_s
        rt.telemetry_delay_s.setdefault(vid, []).append(delay)
        if delay > LATE_WARN_S and vid not in rt._late_warned:
            rt._late_warned.add(vid)
            log.warning("t=%.1f s: %s's position arrived %.2f s after it was taken: the "
                        "companion is not keeping up (planned from its real age; at "
                        "--speed-factor %g try a lower one)", t, vid, delay,
                        rt.cfg.speed_factor)
