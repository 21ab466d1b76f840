"""Telemetry of the emulated vehicle: message specs built from autopilot state, and rates.

`build_message(ap, msgid)` returns one `(name, fields)` spec (or None for a message this
emulator cannot produce); `StreamScheduler` holds each streamed message's interval in
mission seconds (SET_MESSAGE_INTERVAL / REQUEST_DATA_STREAM change it) and says which are
due. Frames: LOCAL_POSITION_NED is relative to the vehicle's own EKF origin (its home, the
ground below its start); GLOBAL_POSITION_INT is WGS-84 from the mission ENU frame (exact
closed form of `geodesy.py`; pymap3d for the inverse).
"""

from __future__ import annotations

import math
import time

import pymap3d
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.geodesy import EnuToGeodetic
from sim_vehicle.personality import Mode

M = mavlink
DEFAULT_RATES_HZ = {
    "HEARTBEAT": 1.0, "SYS_STATUS": 1.0, "EXTENDED_SYS_STATE": 2.0, "ATTITUDE": 10.0,
    "LOCAL_POSITION_NED": 10.0, "GLOBAL_POSITION_INT": 10.0, "GPS_RAW_INT": 2.0,
    "HOME_POSITION": 0.5, "BATTERY_STATUS": 1.0, "VFR_HUD": 4.0,
    "POSITION_TARGET_LOCAL_NED": 4.0, "SYSTEM_TIME": 1.0,
}
SENSORS = (M.MAV_SYS_STATUS_SENSOR_3D_GYRO | M.MAV_SYS_STATUS_SENSOR_3D_ACCEL
           | M.MAV_SYS_STATUS_SENSOR_3D_MAG | M.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
           | M.MAV_SYS_STATUS_SENSOR_GPS | M.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION | M.MAV_SYS_STATUS_SENSOR_YAW_POSITION
           | M.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
           | M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS | M.MAV_SYS_STATUS_AHRS
           | M.MAV_SYS_STATUS_SENSOR_BATTERY | M.MAV_SYS_STATUS_PREARM_CHECK)
FAULT_BITS = {"gps": M.MAV_SYS_STATUS_SENSOR_GPS, "gyro": M.MAV_SYS_STATUS_SENSOR_3D_GYRO,
              "accel": M.MAV_SYS_STATUS_SENSOR_3D_ACCEL, "mag": M.MAV_SYS_STATUS_SENSOR_3D_MAG,
              "crashed": M.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS}
CAPABILITIES = (M.MAV_PROTOCOL_CAPABILITY_MAVLINK2 | M.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | M.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
                | M.MAV_PROTOCOL_CAPABILITY_MISSION_INT | M.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT)


def _name_of(msgid: int) -> str | None:
    cls = M.mavlink_map.get(msgid)
    return cls.msgname if cls is not None else None


class StreamScheduler:
    """Intervals (mission s) of the streamed messages and when each is next due."""

    def __init__(self, rates_hz: dict[str, float] | None = None) -> None:
        self.interval_s: dict[str, float] = {}
        self.next_s: dict[str, float] = {}
        for name, hz in (rates_hz or DEFAULT_RATES_HZ).items():
            self.set_rate_by_name(name, hz)

    def set_rate_by_name(self, name: str, rate_hz: float, now_s: float = 0.0) -> None:
        if name not in BUILDERS:
            return  # a stream this vehicle does not emulate (e.g. RAW_IMU of group 1)
        if rate_hz > 0.0 and math.isfinite(rate_hz):
            self.interval_s[name] = 1.0 / rate_hz
            self.next_s[name] = min(self.next_s.get(name, now_s), now_s + 1.0 / rate_hz)
        else:
            self.interval_s.pop(name, None)
            self.next_s.pop(name, None)

    def set_interval(self, msgid: int, interval_us: float) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default."""
        name = _name_of(msgid)
        if name is None or name not in BUILDERS or not math.isfinite(interval_us):
            return False
        if interval_us < 0:
            self.set_rate_by_name(name, 0.0)
        elif interval_us == 0:
            self.set_rate_by_name(name, DEFAULT_RATES_HZ.get(name, 0.0))
        else:
            self.set_rate_by_name(name, 1e6 / interval_us)
        return True

    def due(self, now_s: float) -> list[str]:
        out = []
        for name, t in self.next_s.items():
            if now_s >= t:
                out.append(name)
        for name in out:
            step = self.interval_s[name]
            t = self.next_s[name] + step
            self.next_s[name] = t if t > now_s else now_s + step
        return out


# ---------------------------------------------------------------- frames
def enu_to_geodetic(ap, x_m: float, y_m: float, z_m: float) -> tuple[float, float, float]:
    conv = getattr(ap, "_enu_to_geodetic", None)
    if conv is None:
        conv = ap._enu_to_geodetic = EnuToGeodetic(*ap.cfg.origin)
    return conv(x_m, y_m, z_m)


def geodetic_to_enu(ap, lat_deg: float, lon_deg: float, alt_m: float) -> tuple[float, float, float]:
    lat0, lon0, h0 = ap.cfg.origin
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, lat0, lon0, h0)
    return float(e), float(n), float(u)


def _geo(ap) -> tuple[float, float, float]:
    s = ap.state
    cache = getattr(ap, "_geo_cache", None)
    if cache is not None and cache[0] is s:
        return cache[1]
    geo = enu_to_geodetic(ap, s.x_m, s.y_m, s.z_m)
    ap._geo_cache = (s, geo)
    return geo


def _home_geo(ap) -> tuple[float, float, float]:
    cache = getattr(ap, "_home_geo", None)
    if cache is None:
        cache = enu_to_geodetic(ap, *ap.home_enu_m)
        ap._home_geo = cache
    return cache


def _boot_ms(ap) -> int:
    return int((ap.now_s - ap.boot_s) * 1000.0) & 0xFFFFFFFF


def _yaw_ned_rad(ap) -> float:
    return (math.pi / 2.0 - ap.state.psi_rad + math.pi) % (2.0 * math.pi) - math.pi


def _vel_ned(ap) -> tuple[float, float, float]:
    e, n, u = ap.state.velocity_enu_mps
    return (n, e, -u)


# ---------------------------------------------------------------- builders
def heartbeat(ap) -> tuple:
    base = M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if ap.armed:
        base |= M.MAV_MODE_FLAG_SAFETY_ARMED
    if ap.state.crashed:
        status = M.MAV_STATE_EMERGENCY
    elif ap.failsafe and ap.mode != Mode.OFFBOARD and ap.armed:
        status = M.MAV_STATE_CRITICAL
    else:
        status = M.MAV_STATE_ACTIVE if ap.armed else M.MAV_STATE_STANDBY
    return ("heartbeat", {
        "type": M.MAV_TYPE_FIXED_WING if ap.is_fw else M.MAV_TYPE_QUADROTOR,
        "autopilot": M.MAV_AUTOPILOT_PX4 if ap.is_px4 else M.MAV_AUTOPILOT_ARDUPILOTMEGA,
        "base_mode": base, "custom_mode": ap.custom_mode, "system_status": status,
        "mavlink_version": 3})


def sys_status(ap) -> tuple:
    health = SENSORS
    for f in ap.prearm_failures():
        health &= ~FAULT_BITS.get(f, 0)
    if ap.prearm_failures():
        health &= ~M.MAV_SYS_STATUS_PREARM_CHECK
    return ("sys_status", {
        "onboard_control_sensors_present": SENSORS, "onboard_control_sensors_enabled": SENSORS,
        "onboard_control_sensors_health": health, "load": 200, "voltage_battery": 16200,
        "current_battery": -1, "battery_remaining": 90, "drop_rate_comm": 0, "errors_comm": 0,
        "errors_count1": 0, "errors_count2": 0, "errors_count3": 0, "errors_count4": 0})


def extended_sys_state(ap) -> tuple:
    s = ap.state
    if s.on_ground:
        landed = M.MAV_LANDED_STATE_ON_GROUND
    elif ap.mode == Mode.TAKEOFF:
        landed = M.MAV_LANDED_STATE_TAKEOFF
    elif ap.mode == Mode.LAND:
        landed = M.MAV_LANDED_STATE_LANDING
    else:
        landed = M.MAV_LANDED_STATE_IN_AIR
    return ("extended_sys_state", {"vtol_state": 0, "landed_state": landed})


def attitude(ap) -> tuple:
    s = ap.state
    return ("attitude", {"time_boot_ms": _boot_ms(ap), "roll": 0.0, "pitch": s.gamma_rad,
                         "yaw": _yaw_ned_rad(ap), "rollspeed": 0.0, "pitchspeed": 0.0,
                         "yawspeed": 0.0})


def _enu_rotation(lat_deg: float, lon_deg: float) -> tuple[tuple[float, ...], ...]:
    """Rows: the east, north and up unit vectors at (lat, lon), in ECEF."""
    p, lam = math.radians(lat_deg), math.radians(lon_deg)
    sp, cp, sl, cl = math.sin(p), math.cos(p), math.sin(lam), math.cos(lam)
    return ((-sl, cl, 0.0), (-sp * cl, -sp * sl, cp), (cp * cl, cp * sl, sp))


def _home_frame(ap) -> tuple[tuple[float, ...], ...]:
    """M with home-ENU = M · mission-ENU (both tangent frames, rotated by the curvature
    between the mission origin and the vehicle's home), cached per home."""
    cache = getattr(ap, "_home_frame_cache", None)
    if cache is not None and cache[0] == ap.home_enu_m:
        return cache[1]
    lat0, lon0, _ = ap.cfg.origin
    hlat, hlon, _ = enu_to_geodetic(ap, *ap.home_enu_m)
    r0, rh = _enu_rotation(lat0, lon0), _enu_rotation(hlat, hlon)
    # mission ENU -> ECEF is r0ᵀ; ECEF -> home ENU is rh
    m = tuple(tuple(sum(rh[i][k] * r0[j][k] for k in range(3)) for j in range(3))
              for i in range(3))
    ap._home_frame_cache = (ap.home_enu_m, m)
    return m


def local_position_ned(ap) -> tuple:
    """LOCAL_POSITION_NED in the vehicle's own frame: the tangent plane at its home (its
    EKF origin), as MAVLink defines it — not the mission frame shifted to the home, which
    is off by metres once the home is kilometres from the mission origin."""
    s, h = ap.state, ap.home_enu_m
    m = _home_frame(ap)
    d = (s.x_m - h[0], s.y_m - h[1], s.z_m - h[2])
    e, n, u = (sum(m[i][j] * d[j] for j in range(3)) for i in range(3))
    v = ap.state.velocity_enu_mps
    ve, vn, vu = (sum(m[i][j] * v[j] for j in range(3)) for i in range(3))
    return ("local_position_ned", {"time_boot_ms": _boot_ms(ap), "x": n, "y": e, "z": -u,
                                   "vx": vn, "vy": ve, "vz": -vu})


def global_position_int(ap) -> tuple:
    lat, lon, alt = _geo(ap)
    vn, ve, vd = _vel_ned(ap)
    hdg = int(round(math.degrees(_yaw_ned_rad(ap)) * 100.0)) % 36000
    return ("global_position_int", {
        "time_boot_ms": _boot_ms(ap), "lat": int(round(lat * 1e7)), "lon": int(round(lon * 1e7)),
        "alt": int(round(alt * 1000.0)),
        "relative_alt": int(round((ap.state.z_m - ap.home_enu_m[2]) * 1000.0)),
        "vx": int(round(vn * 100)), "vy": int(round(ve * 100)), "vz": int(round(vd * 100)),
        "hdg": hdg})


def gps_raw_int(ap) -> tuple:
    lat, lon, alt = _geo(ap)
    vn, ve, _ = _vel_ned(ap)
    cog = int(round(math.degrees(math.atan2(ve, vn)) * 100.0)) % 36000
    return ("gps_raw_int", {
        "time_usec": int(ap.now_s * 1e6), "fix_type": 0 if "gps" in ap.faults else 3,
        "lat": int(round(lat * 1e7)), "lon": int(round(lon * 1e7)),
        "alt": int(round(alt * 1000.0)), "eph": 80, "epv": 120,
        "vel": int(round(math.hypot(vn, ve) * 100)), "cog": cog, "satellites_visible": 14})


def home_position(ap) -> tuple:
    lat, lon, alt = _home_geo(ap)
    return ("home_position", {
        "latitude": int(round(lat * 1e7)), "longitude": int(round(lon * 1e7)),
        "altitude": int(round(alt * 1000.0)), "x": 0.0, "y": 0.0, "z": 0.0,
        "q": [1.0, 0.0, 0.0, 0.0], "approach_x": 0.0, "approach_y": 0.0, "approach_z": 0.0,
        "time_usec": int(ap.now_s * 1e6)})


def battery_status(ap) -> tuple:
    return ("battery_status", {
        "id": 0, "battery_function": M.MAV_BATTERY_FUNCTION_ALL, "type": M.MAV_BATTERY_TYPE_LIPO,
        "temperature": 32767, "voltages": [4050] * 4 + [65535] * 6, "current_battery": -1,
        "current_consumed": -1, "energy_consumed": -1, "battery_remaining": 90})


def vfr_hud(ap) -> tuple:
    s = ap.state
    e, n, u = s.velocity_enu_mps
    return ("vfr_hud", {"airspeed": s.v_mps, "groundspeed": math.hypot(e, n),
                        "heading": int(round(math.degrees(_yaw_ned_rad(ap)))) % 360,
                        "throttle": 50 if ap.armed else 0, "alt": _geo(ap)[2], "climb": u})


def position_target_local_ned(ap) -> tuple:
    sp = ap.setpoint_ned_mps if ap.mode == Mode.OFFBOARD and not ap.guided_stopped else None
    vn, ve, vd = sp if sp is not None else (0.0, 0.0, 0.0)
    return ("position_target_local_ned", {
        "time_boot_ms": _boot_ms(ap), "coordinate_frame": M.MAV_FRAME_LOCAL_NED,
        "type_mask": ap.setpoint_type_mask if sp is not None else 0x0DC7, "x": 0.0, "y": 0.0,
        "z": 0.0, "vx": vn, "vy": ve, "vz": vd, "afx": 0.0, "afy": 0.0, "afz": 0.0, "yaw": 0.0,
        "yaw_rate": 0.0})


def system_time(ap) -> tuple:
    return ("system_time", {"time_unix_usec": int(time.time() * 1e6), "time_boot_ms": _boot_ms(ap)})


def autopilot_version(ap) -> tuple:
    caps = CAPABILITIES | (M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE if ap.is_px4
                           else M.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST)
    version = (1 << 24) | (15 << 16) | (0 << 8) | 255 if ap.is_px4 else \
        (4 << 24) | (5 << 16) | (0 << 8) | 255
    return ("autopilot_version", {
        "capabilities": caps, "flight_sw_version": version, "middleware_sw_version": version,
        "os_sw_version": 0, "board_version": 0, "flight_custom_version": [0] * 8,
        "middleware_custom_version": [0] * 8, "os_custom_version": [0] * 8, "vendor_id": 0,
        "product_id": 0, "uid": 0x5349_4D00 + ap.sysid, "uid2": [0] * 18})


BUILDERS = {
    "HEARTBEAT": heartbeat, "SYS_STATUS": sys_status, "EXTENDED_SYS_STATE": extended_sys_state,
    "ATTITUDE": attitude, "LOCAL_POSITION_NED": local_position_ned,
    "GLOBAL_POSITION_INT": global_position_int, "GPS_RAW_INT": gps_raw_int,
    "HOME_POSITION": home_position, "BATTERY_STATUS": battery_status, "VFR_HUD": vfr_hud,
    "POSITION_TARGET_LOCAL_NED": position_target_local_ned, "SYSTEM_TIME": system_time,
    "AUTOPILOT_VERSION": autopilot_version,
}


def build_message(ap, msgid: int) -> tuple | None:
    name = _name_of(msgid)
    builder = BUILDERS.get(name) if name else None
    return builder(ap) if builder is not None else None


def build_by_name(ap, name: str) -> tuple:
    return BUILDERS[name](ap)
