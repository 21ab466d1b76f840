"""PX4 and ArduPilot personalities: mode encoding and parameters (pure tables).

Internal modes (`Mode`) are what the autopilot does; each personality encodes them on the
wire (spec/mavlink.md): PX4 custom_mode = main << 16 | sub << 24; ArduPilot custom_mode is
the Copter / Plane mode number. Parameters keep each autopilot's float encoding: PX4
packs an INT32 bitwise into the float field, ArduPilot casts the integer to float.
"""

from __future__ import annotations

import enum
import struct

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.config import PX4
from sim_vehicle.dynamics import FIXED_WING


class Mode(enum.Enum):
    HOLD = "hold"  # PX4 AUTO.LOITER, ArduPilot LOITER (fixed-wing: loiter circle)
    POSCTL = "posctl"  # PX4 POSCTL, ArduPilot STABILIZE/ALT_HOLD: no RC here, acts as hold
    TAKEOFF = "takeoff"
    OFFBOARD = "offboard"  # PX4 OFFBOARD / ArduPilot GUIDED (external velocity setpoints)
    RTL = "rtl"
    LAND = "land"
    MISSION = "mission"  # AUTO with an empty mission: acts as hold


PX4_MODES: dict[tuple[int, int], Mode] = {
    (3, 0): Mode.POSCTL, (4, 2): Mode.TAKEOFF, (4, 3): Mode.HOLD, (4, 4): Mode.MISSION,
    (4, 5): Mode.RTL, (4, 6): Mode.LAND, (6, 0): Mode.OFFBOARD,
}
_PX4_ENCODE = {m: ms for ms, m in PX4_MODES.items()}

COPTER_MODES: dict[int, Mode] = {
    0: Mode.POSCTL, 2: Mode.POSCTL, 3: Mode.MISSION, 4: Mode.OFFBOARD, 5: Mode.HOLD,
    6: Mode.RTL, 9: Mode.LAND, 17: Mode.HOLD,
}
_COPTER_ENCODE = {Mode.POSCTL: 0, Mode.MISSION: 3, Mode.OFFBOARD: 4, Mode.HOLD: 5, Mode.RTL: 6,
                  Mode.LAND: 9, Mode.TAKEOFF: 4}  # Copter takes off inside GUIDED
PLANE_MODES: dict[int, Mode] = {
    0: Mode.POSCTL, 1: Mode.HOLD, 5: Mode.POSCTL, 10: Mode.MISSION, 11: Mode.RTL,
    12: Mode.HOLD, 13: Mode.TAKEOFF, 15: Mode.OFFBOARD,
}
_PLANE_ENCODE = {Mode.POSCTL: 5, Mode.HOLD: 12, Mode.MISSION: 10, Mode.RTL: 11,
                 Mode.TAKEOFF: 13, Mode.OFFBOARD: 15, Mode.LAND: 10}  # Plane lands in AUTO

PX4_MODE_NAMES = {Mode.HOLD: "AUTO.LOITER", Mode.POSCTL: "POSCTL", Mode.TAKEOFF: "AUTO.TAKEOFF",
                  Mode.OFFBOARD: "OFFBOARD", Mode.RTL: "AUTO.RTL", Mode.LAND: "AUTO.LAND",
                  Mode.MISSION: "AUTO.MISSION"}
APM_MODE_NAMES = {Mode.HOLD: "LOITER", Mode.POSCTL: "STABILIZE", Mode.TAKEOFF: "TAKEOFF",
                  Mode.OFFBOARD: "GUIDED", Mode.RTL: "RTL", Mode.LAND: "LAND",
                  Mode.MISSION: "AUTO"}


def encode_mode(autopilot: str, airframe: str, mode: Mode) -> int:
    """custom_mode on the wire."""
    if autopilot == PX4:
        main, sub = _PX4_ENCODE[mode]
        return (main << 16) | (sub << 24)
    table = _PLANE_ENCODE if airframe == FIXED_WING else _COPTER_ENCODE
    return table[mode]


def decode_mode(autopilot: str, airframe: str, custom_mode: int) -> Mode | None:
    """Internal mode of a wire custom_mode, None if this personality has no such mode."""
    if autopilot == PX4:
        return PX4_MODES.get(((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF))
    table = PLANE_MODES if airframe == FIXED_WING else COPTER_MODES
    return table.get(int(custom_mode))


def mode_name(autopilot: str, mode: Mode) -> str:
    return (PX4_MODE_NAMES if autopilot == PX4 else APM_MODE_NAMES)[mode]


# ---------------------------------------------------------------- parameters
REAL32 = mavlink.MAV_PARAM_TYPE_REAL32
INT32 = mavlink.MAV_PARAM_TYPE_INT32
INT8 = mavlink.MAV_PARAM_TYPE_INT8


def px4_params(airframe: str, sysid: int) -> dict[str, tuple[int, float]]:
    fw = airframe == FIXED_WING
    return {
        "COM_OF_LOSS_T": (REAL32, 1.0),
        "COM_OBL_RC_ACT": (INT32, 0),  # 0 position mode: with no RC, PX4 holds
        "COM_DISARM_LAND": (REAL32, 2.0),
        "COM_DISARM_PRFLT": (REAL32, 10.0),
        "MIS_TAKEOFF_ALT": (REAL32, 30.0 if fw else 2.5),
        "MPC_LAND_SPEED": (REAL32, 1.0),
        "MPC_XY_CRUISE": (REAL32, 5.0),
        "FW_AIRSPD_TRIM": (REAL32, 50.0),
        "NAV_LOITER_RAD": (REAL32, 80.0),
        "RTL_RETURN_ALT": (REAL32, 60.0),
        "GF_ACTION": (INT32, 1 if not fw else 1),  # 1 warning+hold in this emulator
        "MAV_SYS_ID": (INT32, sysid),
        "MAV_TYPE": (INT32, 1 if fw else 2),
        "SYS_AUTOSTART": (INT32, 1100 if fw else 10016),
        "SYS_HITL": (INT32, 0),
        "CAL_ACC0_ID": (INT32, 1310988),
        "CAL_GYRO0_ID": (INT32, 1310988),
        "CAL_MAG0_ID": (INT32, 197388),
    }


def ardupilot_params(airframe: str, sysid: int) -> dict[str, tuple[int, float]]:
    return {
        "GUID_TIMEOUT": (REAL32, 3.0),
        "SYSID_THISMAV": (INT32, sysid),
        "WPNAV_SPEED": (REAL32, 500.0),  # cm/s
        "RTL_ALT": (REAL32, 1500.0),  # cm
        "LAND_SPEED": (REAL32, 100.0),  # cm/s
        "PILOT_TKOFF_ALT": (REAL32, 250.0),  # cm
        "FENCE_ENABLE": (INT8, 0),
        "FENCE_ACTION": (INT8, 1),
        "ARMING_CHECK": (INT32, 1),
        "DISARM_DELAY": (INT8, 2),
        "TRIM_ARSPD_CM": (INT32, 5000),
        "TKOFF_ALT": (REAL32, 50.0),  # ArduPlane takeoff altitude, m
        "FRAME_CLASS": (INT8, 0 if airframe == FIXED_WING else 1),
    }


def encode_param_value(autopilot: str, param_type: int, value: float) -> float:
    """The float that goes in PARAM_VALUE.param_value for `value`."""
    if param_type == REAL32:
        return float(value)
    if autopilot == PX4:  # bitwise: the int32's bytes reinterpreted as a float
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return float(int(value))


def decode_param_value(autopilot: str, param_type: int, wire_value: float) -> float:
    """The parameter value carried by a PARAM_SET's float (inverse of encode)."""
    if param_type == REAL32:
        return float(wire_value)
    if autopilot == PX4:
        return float(struct.unpack("<i", struct.pack("<f", wire_value))[0])
    return float(int(round(wire_value)))
