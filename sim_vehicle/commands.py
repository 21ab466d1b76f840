"""Incoming MAVLink handling for the emulated autopilot: commands, setpoints, params.

`dispatch(ap, msg)` returns the replies (message specs) to one decoded message. Every
COMMAND_LONG / COMMAND_INT gets a COMMAND_ACK (UNSUPPORTED for unknown commands);
SET_POSITION_TARGET_LOCAL_NED is accepted only as a finite velocity-only setpoint in
frame LOCAL_NED (1) or BODY_NED (8); anything else is refused and counted, never flown.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.dynamics import wrap_pi
from sim_vehicle.personality import Mode, decode_mode, decode_param_value, encode_param_value
from sim_vehicle.telemetry import build_message

ACCEPTED = mavlink.MAV_RESULT_ACCEPTED
DENIED = mavlink.MAV_RESULT_DENIED
FAILED = mavlink.MAV_RESULT_FAILED
UNSUPPORTED = mavlink.MAV_RESULT_UNSUPPORTED
TEMP_REJECTED = mavlink.MAV_RESULT_TEMPORARILY_REJECTED

VELOCITY_BITS = 0x38  # vx, vy, vz used
IGNORE_POS_ACC = 0x1C7  # position and acceleration ignored
FRAME_LOCAL_NED, FRAME_BODY_NED = 1, 8
STREAMS = {  # ArduPilot REQUEST_DATA_STREAM groups
    1: ("RAW_IMU",), 2: ("SYS_STATUS", "GPS_RAW_INT", "POSITION_TARGET_LOCAL_NED"),
    3: ("SERVO_OUTPUT_RAW",), 6: ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    10: ("ATTITUDE",), 11: ("VFR_HUD",), 12: ("BATTERY_STATUS", "SYSTEM_TIME"),
}


def dispatch(ap, msg) -> list:
    name = msg.get_type()
    handler = _HANDLERS.get(name)
    if handler is None:
        return []
    return handler(ap, msg)


def _log(ap, kind: str, **fields) -> None:
    if ap.log is not None:
        ap.log({"t_s": round(ap.now_s, 4), "sysid": ap.sysid, "kind": kind, **fields})


def _ack(ap, msg, command: int, result: int) -> list:
    if result != ACCEPTED:
        ap.counters.rejected += 1
    return [("command_ack", {"command": command, "result": result, "progress": 0,
                             "result_param2": 0, "target_system": msg.get_srcSystem(),
                             "target_component": msg.get_srcComponent()})]


def _command_long(ap, msg) -> list:
    p = [msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7]
    return _command(ap, msg, msg.command, p)


def _command_int(ap, msg) -> list:
    global_frame = msg.frame in (0, 5, 6, 10, 11)  # MAV_FRAME_GLOBAL*
    x = msg.x / 1e7 if global_frame else float(msg.x)
    y = msg.y / 1e7 if global_frame else float(msg.y)
    p = [msg.param1, msg.param2, msg.param3, msg.param4, x, y, msg.z]
    return _command(ap, msg, msg.command, p, frame=msg.frame)


def _command(ap, msg, command: int, p: list, frame: int | None = None) -> list:
    ap.counters.commands += 1
    ap.command_frame = frame  # COMMAND_INT's frame (None for COMMAND_LONG)
    fn = _COMMANDS.get(command)
    extra: list = []
    if fn is None:
        result = UNSUPPORTED
    elif not all(math.isfinite(v) or math.isnan(v) for v in p):
        result = DENIED  # +-inf is never a valid parameter
    else:
        result, extra = fn(ap, p)
    _log(ap, "command", command=command, params=[None if math.isnan(v) else v for v in p],
         result=result)
    return _ack(ap, msg, command, result) + extra


# ------------------------------------------------------------------ commands
def _arm(ap, p):
    if p[0] >= 0.5:
        fails = ap.prearm_failures()
        if fails:
            ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, f"Preflight Fail: {', '.join(fails)}")
            return DENIED, []
        ap.set_armed(True)
        return ACCEPTED, []
    if ap.airborne and int(p[1]) != 21196:
        ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Disarming denied: not landed")
        return DENIED, []
    ap.set_armed(False)
    return ACCEPTED, []


def _set_mode_custom(ap, base_mode: float, custom: int):
    if not int(base_mode) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
        return DENIED
    mode = decode_mode(ap.autopilot, ap.airframe, custom)
    if mode is None:
        return DENIED
    return _enter_mode(ap, mode)


def _enter_mode(ap, mode: Mode):
    if mode == Mode.OFFBOARD and ap.is_px4:
        # PX4 needs a live setpoint stream; MAVSDK sends one ~20 ms before switching
        if ap.setpoint_age_s() > ap.param("COM_OF_LOSS_T"):
            ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Offboard denied: no setpoints")
            return DENIED
    if mode == Mode.TAKEOFF:
        return _takeoff(ap, [math.nan] * 7)[0]
    if mode in (Mode.RTL, Mode.LAND) and not ap.airborne:
        return DENIED
    ap.set_mode(mode)
    return ACCEPTED


def _do_set_mode(ap, p):
    if ap.is_px4:
        custom = (int(p[1]) << 16) | (int(p[2]) << 24)
    else:
        custom = int(p[1])
    return _set_mode_custom(ap, p[0], custom), []


def _takeoff(ap, p):
    if not ap.armed:
        return TEMP_REJECTED, []
    if ap.airborne and ap.mode != Mode.TAKEOFF:
        return DENIED, []
    if not ap.is_px4 and not ap.is_fw and ap.mode != Mode.OFFBOARD:
        ap.statustext(mavlink.MAV_SEVERITY_CRITICAL, "Takeoff: switch to GUIDED first")
        return FAILED, []
    alt = p[6]
    if math.isnan(alt):
        if ap.is_px4:
            rel = ap.param("MIS_TAKEOFF_ALT")
        elif ap.is_fw:
            rel = ap.param("TKOFF_ALT")  # ArduPlane: metres
        else:
            rel = ap.param("PILOT_TKOFF_ALT") / 100.0
    elif ap.is_px4:  # PX4: param7 is AMSL
        rel = alt - ap.cfg.origin[2]
    else:  # ArduPilot: relative to home
        rel = alt
    if ap.is_fw:
        rel = max(rel, 10.0)
    ap.takeoff_z_m = ap.home_enu_m[2] + max(rel, 1.0)
    s = ap.state
    ap.hold_enu_m = (s.x_m, s.y_m, ap.takeoff_z_m)
    ap.mode = Mode.TAKEOFF
    ap.mode_changed_s = ap.now_s
    ap.heartbeat_now()
    ap.statustext(mavlink.MAV_SEVERITY_INFO, f"Takeoff to {max(rel, 1.0):.1f} m")
    return ACCEPTED, []


def _land(ap, p):
    if not ap.airborne:
        return DENIED, []
    s = ap.state
    ap.set_mode(Mode.LAND)
    ap.hold_enu_m = (s.x_m, s.y_m, 0.0)
    return ACCEPTED, []


def _rtl(ap, p):
    return (_enter_mode(ap, Mode.RTL), [])


def _reposition(ap, p):
    if not ap.armed or not ap.airborne:
        return DENIED, []
    from sim_vehicle.telemetry import geodetic_to_enu

    s = ap.state
    lat = p[4] if not math.isnan(p[4]) else None
    lon = p[5] if not math.isnan(p[5]) else None
    x, y, z = s.x_m, s.y_m, s.z_m
    if lat is not None and lon is not None:
        x, y, _ = geodetic_to_enu(ap, lat, lon, ap.cfg.origin[2])
    if not math.isnan(p[6]):
        z = _altitude_enu_m(ap, p[6])
    if p[0] > 0:
        ap.cruise_mps = _clamp_speed(ap, p[0])
    ap.set_mode(Mode.HOLD)
    ap.hold_enu_m = (x, y, ap._fence_clamp(z) if ap.cfg.limits.fence else z)
    return ACCEPTED, []


RELATIVE_ALT_FRAMES = (3, 6, 10, 11)  # GLOBAL_RELATIVE_ALT(_INT), terrain: from home


def _altitude_enu_m(ap, alt_m: float) -> float:
    """Mission ENU z of a command altitude: AMSL unless COMMAND_INT's frame says relative."""
    if ap.command_frame in RELATIVE_ALT_FRAMES:
        return ap.home_enu_m[2] + alt_m
    return alt_m - ap.cfg.origin[2]


def _clamp_speed(ap, v: float) -> float:
    return max(ap.dyn.v_min_mps, min(ap.dyn.v_max_mps, v))


def _change_speed(ap, p):
    if p[1] <= 0 or math.isnan(p[1]):
        return ACCEPTED, []  # -1: no change
    ap.cruise_mps = _clamp_speed(ap, p[1])
    return ACCEPTED, []


def _set_message_interval(ap, p):
    ok = ap.streams.set_interval(int(p[0]), p[1])
    return (ACCEPTED if ok else DENIED), []


def _request_message(ap, p):
    spec = build_message(ap, int(p[0]))
    if spec is None:
        return DENIED, []
    return ACCEPTED, [spec]


def _capabilities(ap, p):
    return ACCEPTED, [build_message(ap, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)]


def _plane_guided(kind: str):
    def fn(ap, p):
        if ap.is_px4 or not ap.is_fw:
            return UNSUPPORTED, []
        if ap.mode != Mode.OFFBOARD:
            return DENIED, []
        if kind == "speed":
            ap.cruise_mps = _clamp_speed(ap, p[1])
        elif kind == "altitude":
            x, y, _ = ap.hold_enu_m
            ap.hold_enu_m = (x, y, _altitude_enu_m(ap, p[6]))
        else:  # heading: compass degrees -> ENU psi
            ap.plane_heading_rad = wrap_pi(math.radians(90.0 - p[1]))
        return ACCEPTED, []

    return fn


_COMMANDS = {
    400: _arm, 176: _do_set_mode, 22: _takeoff, 21: _land, 20: _rtl, 192: _reposition,
    178: _change_speed, 511: _set_message_interval, 512: _request_message, 520: _capabilities,
    43000: _plane_guided("speed"), 43001: _plane_guided("altitude"),
    43002: _plane_guided("heading"),
}


# ------------------------------------------------------------------ other messages
def _set_mode(ap, msg) -> list:
    ap.counters.commands += 1
    result = _set_mode_custom(ap, msg.base_mode, msg.custom_mode)
    if result != ACCEPTED:
        ap.counters.rejected += 1
    _log(ap, "set_mode", custom_mode=msg.custom_mode, result=result)
    return [("command_ack", {"command": 11, "result": result, "progress": 0, "result_param2": 0,
                             "target_system": msg.get_srcSystem(),
                             "target_component": msg.get_srcComponent()})]


def _setpoint(ap, msg) -> list:
    v = (msg.vx, msg.vy, msg.vz)
    mask = msg.type_mask
    reason = ""
    if msg.coordinate_frame not in (FRAME_LOCAL_NED, FRAME_BODY_NED):
        reason = f"frame {msg.coordinate_frame} not supported"
    elif mask & VELOCITY_BITS or (mask & IGNORE_POS_ACC) != IGNORE_POS_ACC:
        reason = f"type_mask 0x{mask:04X} is not velocity-only"
    elif not all(math.isfinite(c) for c in v):
        reason = "non-finite velocity"
    elif not ap.is_px4 and ap.is_fw:
        reason = "ArduPlane has no local velocity control"
    elif not ap.is_px4 and ap.mode != Mode.OFFBOARD:
        reason = "not in GUIDED"
    _log(ap, "setpoint", frame=msg.coordinate_frame, type_mask=mask,
         v_ned_mps=[c if math.isfinite(c) else str(c) for c in v], rejected=reason or None)
    if reason:
        ap.counters.setpoints_rejected += 1
        ap.counters.rejected += 1
        return []
    if msg.coordinate_frame == FRAME_BODY_NED:
        yaw = math.pi / 2.0 - ap.state.psi_rad  # compass yaw
        n = v[0] * math.cos(yaw) - v[1] * math.sin(yaw)
        e = v[0] * math.sin(yaw) + v[1] * math.cos(yaw)
        v = (n, e, v[2])
    ap.counters.setpoints += 1
    ap.setpoint_ned_mps = (float(v[0]), float(v[1]), float(v[2]))
    ap.setpoint_type_mask = mask
    ap.setpoint_s = ap.now_s
    ap.guided_stopped = False
    ap.record_setpoint_rate(ap.now_s)
    return []


def _unsupported_setpoint(ap, msg) -> list:
    """Position / attitude targets this emulator does not fly: refused and counted."""
    ap.counters.setpoints_rejected += 1
    ap.counters.rejected += 1
    _log(ap, "setpoint", message=msg.get_type(), rejected="not supported")
    return []


def _param_value(ap, name: str) -> tuple:
    t, value = ap.params[name]
    return ("param_value", {"param_id": name.encode(), "param_type": t,
                            "param_value": encode_param_value(ap.autopilot, t, value),
                            "param_count": len(ap.param_order),
                            "param_index": ap.param_order.index(name)})


def _param_request_list(ap, msg) -> list:
    return [_param_value(ap, n) for n in ap.param_order]


def _param_request_read(ap, msg) -> list:
    if msg.param_index >= 0:
        if msg.param_index < len(ap.param_order):
            return [_param_value(ap, ap.param_order[msg.param_index])]
        return []
    name = _param_id(msg)
    return [_param_value(ap, name)] if name in ap.params else []


def _param_id(msg) -> str:
    pid = msg.param_id
    if isinstance(pid, bytes):
        pid = pid.decode("ascii", "replace")
    return pid.rstrip("\x00")


def _param_set(ap, msg) -> list:
    name = _param_id(msg)
    _log(ap, "param_set", param_id=name, value=msg.param_value)
    if name not in ap.params or not math.isfinite(msg.param_value):
        ap.counters.rejected += 1
        ap.statustext(mavlink.MAV_SEVERITY_WARNING, f"Param set rejected: {name}"[:50])
        return []
    t = ap.params[name][0]
    ap.params[name][1] = decode_param_value(ap.autopilot, t, msg.param_value)
    return [_param_value(ap, name)]


def _mission_request_list(ap, msg) -> list:
    return [("mission_count", {"target_system": msg.get_srcSystem(),
                               "target_component": msg.get_srcComponent(), "count": 0,
                               "mission_type": getattr(msg, "mission_type", 0)})]


def _mission_ack(ap, msg, kind: int) -> list:
    return [("mission_ack", {"target_system": msg.get_srcSystem(),
                             "target_component": msg.get_srcComponent(), "type": kind,
                             "mission_type": getattr(msg, "mission_type", 0)})]


def _request_data_stream(ap, msg) -> list:
    if ap.is_px4:
        return []
    names = sum(STREAMS.values(), ()) if msg.req_stream_id == 0 else \
        STREAMS.get(msg.req_stream_id, ())
    for n in names:
        rate = msg.req_message_rate if msg.start_stop else 0
        ap.streams.set_rate_by_name(n, float(rate))
    return []


def _timesync(ap, msg) -> list:
    if msg.tc1 != 0:
        return []
    return [("timesync", {"tc1": int(ap.now_s * 1e9), "ts1": msg.ts1})]  # mission time


_HANDLERS = {
    "COMMAND_LONG": _command_long,
    "COMMAND_INT": _command_int,
    "SET_MODE": _set_mode,
    "SET_POSITION_TARGET_LOCAL_NED": _setpoint,
    "SET_POSITION_TARGET_GLOBAL_INT": _unsupported_setpoint,
    "SET_ATTITUDE_TARGET": _unsupported_setpoint,
    "PARAM_REQUEST_LIST": _param_request_list,
    "PARAM_REQUEST_READ": _param_request_read,
    "PARAM_SET": _param_set,
    "MISSION_REQUEST_LIST": _mission_request_list,
    "MISSION_CLEAR_ALL": lambda ap, m: _mission_ack(ap, m, mavlink.MAV_MISSION_ACCEPTED),
    "MISSION_COUNT": lambda ap, m: _mission_ack(ap, m, mavlink.MAV_MISSION_UNSUPPORTED),
    "REQUEST_DATA_STREAM": _request_data_stream,
    "TIMESYNC": _timesync,
}
