"""The bring-up sequence of one vehicle, with bounded retries and timeouts.

wait HEARTBEAT -> ask for the telemetry streams -> wait health (SYS_STATUS
PREARM_CHECK, else EXTENDED_SYS_STATE) -> on the ground: arm, take off, wait for the
altitude; airborne: take over as it flies -> pre-stream setpoints (PX4 needs a stream
before OFFBOARD) -> switch to OFFBOARD (PX4) / GUIDED (ArduPilot) -> confirm the mode
from HEARTBEAT. A refusal (COMMAND_ACK DENIED/UNSUPPORTED/FAILED) or a timeout raises
VehicleError naming the step and the reason. Every wait is bounded.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from dataclasses import dataclass

from companion.errors import VehicleError
from companion.mavlink import codec as C
from companion.mavlink.frames import VecEnu
from companion.mavlink.link import VehicleLink

log = logging.getLogger(__name__)

MAV_LANDED_STATE_ON_GROUND = 1
MAV_LANDED_STATE_IN_AIR = 2
# message ids asked for at bring-up, with their rate in Hz
STREAMS_HZ = {33: 20.0, 1: 2.0, 245: 2.0, 242: 0.5, 30: 10.0}  # GPI, SYS_STATUS, EXT, HOME, ATT
# ArduPilot REQUEST_DATA_STREAM groups: EXTENDED_STATUS, POSITION, EXTRA1 (attitude)
DATA_STREAMS_HZ = {2: 2, 6: 10, 10: 10}


@dataclass(frozen=True)
class BringUpConfig:
    takeoff_alt_m: float = 30.0  # relative to home
    airborne_min_alt_m: float = 5.0  # without EXTENDED_SYS_STATE: above this = airborne
    heartbeat_timeout_s: float = 10.0
    health_timeout_s: float = 30.0
    takeoff_timeout_s: float = 60.0
    mode_timeout_s: float = 5.0
    command_timeout_s: float = 1.0
    retries: int = 3
    setpoint_rate_hz: float = 10.0
    request_streams: bool = True


@dataclass(frozen=True)
class BringUpResult:
    path: str  # "takeoff" | "takeover"
    mode: str
    # keep_streaming: the pre-stream, still sending, for the caller to cancel once its own
    # setpoint stream has taken over (None otherwise, or for a dialect without velocity
    # setpoints)
    stream: asyncio.Task | None = None


def is_airborne(landed_state: int | None, armed: bool, relative_alt_m: float | None,
                min_alt_m: float) -> bool:
    """In the air: EXTENDED_SYS_STATE says so, or (without it) armed and above min_alt."""
    if landed_state is not None and landed_state != 0:
        return landed_state != MAV_LANDED_STATE_ON_GROUND
    return armed and relative_alt_m is not None and relative_alt_m >= min_alt_m


async def _until(link: VehicleLink, cond, timeout_s: float, step: str, why: str) -> None:
    """Wait until cond() holds, re-checking on every accepted message; bounded."""
    deadline = link.clock.now() + timeout_s
    while not cond():
        left = deadline - link.clock.now()
        if left <= 0:
            raise VehicleError(f"vehicle {link.sysid}: {step}: {why} within {timeout_s:.1f} s")
        with contextlib.suppress(TimeoutError):
            await link.wait_for(lambda _m: True, min(left, 0.5))


async def _stream(link: VehicleLink, v_enu: VecEnu, rate_hz: float) -> None:
    while True:
        link.send_velocity_enu(v_enu)
        await link.clock.sleep(1.0 / rate_hz)


async def bring_up(link: VehicleLink, cfg: BringUpConfig | None = None,
                   initial_velocity_enu: VecEnu | None = None, *,
                   keep_streaming: bool = False) -> BringUpResult:
    """Bring one vehicle under offboard/guided control; VehicleError(step, reason) if not.

    keep_streaming: on success the pre-stream goes on (returned as `BringUpResult.stream`)
    so that no gap opens between the mode switch and the caller's own stream — PX4 leaves
    OFFBOARD after COM_OF_LOSS_T without setpoints (0.1 s of wall time at 10×)."""
    cfg = cfg or BringUpConfig()
    d, sys_, comp = link.dialect, link.sysid, link.compid

    async def cmd(spec: C.Spec, step: str) -> None:
        await link.command(spec, step=step, timeout_s=cfg.command_timeout_s,
                           retries=cfg.retries)

    await _until(link, lambda: "HEARTBEAT" in link.telemetry.last_heard_s,
                 cfg.heartbeat_timeout_s, "wait heartbeat", f"no HEARTBEAT from sysid {sys_}")
    if link.telemetry.autopilot not in (None, d.autopilot):
        raise VehicleError(f"vehicle {sys_}: wait heartbeat: autopilot "
                           f"{link.telemetry.autopilot} does not match dialect {d.name}")
    if cfg.request_streams:
        if d.autopilot == 3:  # older ArduPilot: the legacy stream groups first
            for stream_id, rate in DATA_STREAMS_HZ.items():
                link.send(C.request_data_stream(sys_, comp, rate, stream_id))
        for msg_id, hz in STREAMS_HZ.items():  # best effort: not every vehicle answers
            link.send(C.set_message_interval(sys_, comp, msg_id, 1e6 / hz))
        link.send(C.request_message(sys_, comp, 242))

    def tel():
        return link.telemetry

    def airborne() -> bool:
        t = tel()
        return is_airborne(t.landed_state, t.armed, t.relative_alt_m, cfg.airborne_min_alt_m)

    def healthy() -> bool:
        t = tel()
        if t.position_enu_m is None:
            return False
        if t.prearm_ok is not None:
            return t.prearm_ok or airborne()
        return t.landed_state is not None or airborne()

    await _until(link, healthy, cfg.health_timeout_s, "wait health",
                 "no position with PREARM_CHECK healthy (or EXTENDED_SYS_STATE)")

    if airborne():
        path = "takeover"
    else:
        path = "takeoff"
        if d.name == "ardupilot-copter":
            await cmd(C.set_mode(sys_, comp, d, "GUIDED"), "set GUIDED for takeoff")
        await cmd(C.arm(sys_, comp, True), "arm")
        if d.takeoff_mode is not None and d.name == "ardupilot-plane":
            await cmd(C.set_mode(sys_, comp, d, d.takeoff_mode), "takeoff mode")
        else:
            home = tel().home
            await cmd(C.takeoff(sys_, comp, d, cfg.takeoff_alt_m,
                                None if home is None else home.alt_m), "takeoff")
        target = 0.9 * cfg.takeoff_alt_m

        def took_off() -> bool:
            # altitude reached and, where reported, the takeoff finished (landed_state
            # TAKEOFF -> IN_AIR): a setpoint during the climb would be refused or cut it
            t = tel()
            done = t.landed_state in (None, 0, MAV_LANDED_STATE_IN_AIR)
            return (t.relative_alt_m or 0.0) >= target and done

        await _until(link, took_off, cfg.takeoff_timeout_s, "wait altitude",
                     f"relative altitude did not reach {target:.1f} m with the takeoff "
                     "finished")

    v0 = initial_velocity_enu
    if v0 is None:
        v0 = tel().velocity_enu_mps or VecEnu(0.0, 0.0, 0.0)
        v0 = VecEnu(v0.east, v0.north, 0.0)  # keep the course, hold the altitude
    stream = None
    if d.has_velocity_control:
        stream = asyncio.create_task(_stream(link, v0, cfg.setpoint_rate_hz),
                                     name=f"prestream sys{sys_}")
    up = False
    try:
        await link.clock.sleep(max(d.prestream_s, 0.0))
        await cmd(C.set_mode(sys_, comp, d, d.offboard_mode), f"switch to {d.offboard_mode}")
        want = d.encode_mode(d.offboard_mode)
        await _until(link, lambda: tel().custom_mode == want, cfg.mode_timeout_s,
                     "confirm mode", f"HEARTBEAT did not show {d.offboard_mode}")
        if not d.has_velocity_control:
            link.send_velocity_enu(v0)
        up = True
    finally:
        if stream is not None and not (up and keep_streaming):
            await stop_stream(stream)
    log.info("vehicle %d: up (%s), mode %s", sys_, path, d.offboard_mode)
    return BringUpResult(path, d.offboard_mode, stream if keep_streaming else None)


async def stop_stream(stream: asyncio.Task | None) -> None:
    """Cancel a pre-stream (`BringUpResult.stream`) and wait for it to end."""
    if stream is None:
        return
    stream.cancel()
    with contextlib.suppress(asyncio.CancelledError):
        await stream
