"""Autopilot dialects: what differs between PX4 and ArduPilot on the wire.

Owns mode numbers (custom_mode encode/decode), which mode is offboard/guided, hold,
RTL, land and takeoff, how a mode change is commanded (DO_SET_MODE parameters),
parameter value encodings, the setpoint pre-stream before offboard, and how an ENU
velocity becomes commands for a vehicle without local velocity control (ArduPlane).

Sources: PX4 `px4_custom_mode.h` (custom_mode = main << 16 | sub << 24; main: MANUAL 1,
ALTCTL 2, POSCTL 3, AUTO 4, ACRO 5, OFFBOARD 6, STABILIZED 7; AUTO sub: READY 1,
TAKEOFF 2, LOITER 3, MISSION 4, RTL 5, LAND 6); PX4 offboard docs (a setpoint stream
> 2 Hz must exist before OFFBOARD is engaged; COM_OF_LOSS_T); ArduPilot Copter/Plane
mode tables (Copter GUIDED 4, LOITER 5, RTL 6, LAND 9; Plane AUTO 10, RTL 11,
LOITER 12, TAKEOFF 13, GUIDED 15); MAVLink parameter protocol (PX4 packs integers
bytewise into the float, ArduPilot casts them, PARAM_VALUE's "C-cast" encoding).
All pure: no I/O, no clock.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field

# MAVLink enum values used here (common.xml).
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
VELOCITY_TYPE_MASK = 0x0DC7  # ignore pos, accel, yaw, yaw rate: velocity only

# MAV_PARAM_TYPE -> (struct format, is_integer)
_PARAM_FORMATS: dict[int, str] = {
    1: "<B", 2: "<b", 3: "<H", 4: "<h", 5: "<I", 6: "<i", 9: "<f",
}
MAV_PARAM_TYPE_REAL32 = 9
MAV_PARAM_TYPE_INT32 = 6

PX4_MAIN = {"MANUAL": 1, "ALTCTL": 2, "POSCTL": 3, "AUTO": 4, "ACRO": 5, "OFFBOARD": 6,
            "STABILIZED": 7, "RATTITUDE": 8}
PX4_AUTO_SUB = {"READY": 1, "TAKEOFF": 2, "LOITER": 3, "MISSION": 4, "RTL": 5, "LAND": 6,
                "FOLLOW_TARGET": 8, "PRECLAND": 9}

COPTER_MODES = {"STABILIZE": 0, "ACRO": 1, "ALT_HOLD": 2, "AUTO": 3, "GUIDED": 4,
                "LOITER": 5, "RTL": 6, "CIRCLE": 7, "LAND": 9, "BRAKE": 17}
PLANE_MODES = {"MANUAL": 0, "CIRCLE": 1, "STABILIZE": 2, "FBWA": 5, "FBWB": 6,
               "CRUISE": 7, "AUTO": 10, "RTL": 11, "LOITER": 12, "TAKEOFF": 13,
               "GUIDED": 15, "QLAND": 20}


class DialectError(ValueError):
    """A mode or parameter that this autopilot dialect cannot express."""


@dataclass(frozen=True)
class ModeCommand:
    """DO_SET_MODE (176) parameters 1-3 for a mode, and the custom_mode to confirm."""

    name: str
    base_mode: int
    custom_mode: int
    param2: float
    param3: float


@dataclass(frozen=True)
class Dialect:
    """What one autopilot family needs; subclasses fill the tables."""

    name: str
    autopilot: int
    offboard_mode: str
    hold_mode: str
    rtl_mode: str
    land_mode: str
    takeoff_mode: str | None
    has_velocity_control: bool = True
    velocity_type_mask: int = VELOCITY_TYPE_MASK
    prestream_s: float = 0.0
    modes: dict[str, int] = field(default_factory=dict)

    # ---- modes -----------------------------------------------------------------
    def mode_command(self, mode: str) -> ModeCommand:
        number = self.modes.get(mode)
        if number is None:
            raise DialectError(
                f"{self.name}: unknown mode {mode!r}; known: {', '.join(sorted(self.modes))}"
            )
        return ModeCommand(mode, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, number, float(number), 0.0)

    def encode_mode(self, mode: str) -> int:
        return self.mode_command(mode).custom_mode

    def decode_mode(self, custom_mode: int) -> str:
        for name, number in self.modes.items():
            if number == custom_mode:
                return name
        return f"UNKNOWN({custom_mode})"

    # ---- parameters ------------------------------------------------------------
    def encode_param(self, value: float, param_type: int) -> float:
        """The float to put in PARAM_SET.param_value for `value` of `param_type`."""
        _param_format(param_type, self.name)
        if param_type == MAV_PARAM_TYPE_REAL32:
            return float(value)
        if not float(value).is_integer():
            raise DialectError(f"{self.name}: {value!r} is not an integer for type {param_type}")
        return float(int(value))

    def decode_param(self, param_value: float, param_type: int) -> float | int:
        """PARAM_VALUE.param_value -> the parameter's value."""
        _param_format(param_type, self.name)
        if param_type == MAV_PARAM_TYPE_REAL32:
            return float(param_value)
        return int(param_value)

    # ---- vehicles without local velocity control ------------------------------
    def guided_commands(self, v_enu, alt_amsl_m: float, lookahead_s: float = 5.0):
        """(command, params) tuples standing in for a velocity setpoint (ArduPlane)."""
        raise DialectError(f"{self.name} takes velocity setpoints; no guided commands needed")


def _param_format(param_type: int, who: str) -> str:
    fmt = _PARAM_FORMATS.get(param_type)
    if fmt is None:
        raise DialectError(f"{who}: unsupported MAV_PARAM_TYPE {param_type}")
    return fmt


@dataclass(frozen=True)
class Px4Dialect(Dialect):
    """PX4: custom_mode = main << 16 | sub << 24, bytewise parameter encoding."""

    name: str = "px4"
    autopilot: int = MAV_AUTOPILOT_PX4
    offboard_mode: str = "OFFBOARD"
    hold_mode: str = "AUTO.LOITER"
    rtl_mode: str = "AUTO.RTL"
    land_mode: str = "AUTO.LAND"
    takeoff_mode: str | None = "AUTO.TAKEOFF"
    # PX4 refuses OFFBOARD without a setpoint stream (> 2 Hz) and, since v1.14, only
    # accepts it after the stream has lasted more than a second ("proof of life").
    prestream_s: float = 1.2

    def __post_init__(self) -> None:
        table = {name: n << 16 for name, n in PX4_MAIN.items() if name != "AUTO"}
        table.update({f"AUTO.{s}": (4 << 16) | (n << 24) for s, n in PX4_AUTO_SUB.items()})
        object.__setattr__(self, "modes", table)

    def mode_command(self, mode: str) -> ModeCommand:
        custom = self.encode_mode(mode)
        main, sub = (custom >> 16) & 0xFF, (custom >> 24) & 0xFF
        return ModeCommand(mode, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, custom, float(main),
                           float(sub))

    def encode_mode(self, mode: str) -> int:
        number = self.modes.get(mode)
        if number is None:
            raise DialectError(
                f"px4: unknown mode {mode!r}; known: {', '.join(sorted(self.modes))}"
            )
        return number

    def decode_mode(self, custom_mode: int) -> str:
        main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
        if main != 4:
            sub = 0  # PX4 leaves sub undefined outside AUTO
        for name, number in self.modes.items():
            if number == (main << 16 | sub << 24):
                return name
        return f"UNKNOWN(main={main},sub={sub})"

    def encode_param(self, value: float, param_type: int) -> float:
        fmt = _param_format(param_type, self.name)
        if param_type == MAV_PARAM_TYPE_REAL32:
            return float(value)
        if not float(value).is_integer():
            raise DialectError(f"px4: {value!r} is not an integer for type {param_type}")
        try:
            raw = struct.pack(fmt, int(value)).ljust(4, b"\0")
        except struct.error as exc:
            raise DialectError(f"px4: {value!r} out of range for type {param_type}") from exc
        return struct.unpack("<f", raw)[0]

    def decode_param(self, param_value: float, param_type: int) -> float | int:
        fmt = _param_format(param_type, self.name)
        if param_type == MAV_PARAM_TYPE_REAL32:
            return float(param_value)
        raw = struct.pack("<f", param_value)
        return struct.unpack(fmt, raw[: struct.calcsize(fmt)])[0]


@dataclass(frozen=True)
class ArduPilotDialect(Dialect):
    """ArduPilot Copter or Plane: plain mode numbers, parameters cast to float."""

    name: str = "ardupilot-copter"
    autopilot: int = MAV_AUTOPILOT_ARDUPILOTMEGA
    offboard_mode: str = "GUIDED"
    hold_mode: str = "LOITER"
    rtl_mode: str = "RTL"
    land_mode: str = "LAND"
    takeoff_mode: str | None = None  # Copter: NAV_TAKEOFF in GUIDED
    vehicle: str = "copter"

    def __post_init__(self) -> None:
        if self.vehicle not in ("copter", "plane"):
            raise DialectError(f"ardupilot: vehicle must be 'copter' or 'plane', not "
                               f"{self.vehicle!r}")
        if self.vehicle == "plane":
            object.__setattr__(self, "name", "ardupilot-plane")
            object.__setattr__(self, "modes", dict(PLANE_MODES))
            object.__setattr__(self, "has_velocity_control", False)
            object.__setattr__(self, "takeoff_mode", "TAKEOFF")
            # Plane has no LAND mode: landing is RTL with RTL_AUTOLAND, or a mission.
            object.__setattr__(self, "land_mode", "RTL")
        else:
            object.__setattr__(self, "modes", dict(COPTER_MODES))

    def guided_commands(self, v_enu, alt_amsl_m: float, lookahead_s: float = 5.0,
                        turn_accel_mps2: float = 10.0):
        """ArduPlane GUIDED: a velocity becomes speed, course and altitude targets.

        Returns [(command_id, (p1, p2, p3, p4, x, y, z))] for COMMAND_INT (ArduPlane
        handles these "slew" commands only as COMMAND_INT), frame MAV_FRAME_GLOBAL
        (altitude AMSL, as GLOBAL_POSITION_INT reports it): 43000 airspeed (ArduPlane
        denies SPEED_TYPE groundspeed; with no wind the planner's ground speed is the
        airspeed), 43002 course over ground in [0, 360) with a centripetal-acceleration
        limit (ArduPlane floors 0 to 0.05 m/s², i.e. no turn, so one is always given),
        43001 the altitude reached after `lookahead_s` at the commanded climb rate
        (0 = the fastest rate).
        """
        if self.has_velocity_control:
            return super().guided_commands(v_enu, alt_amsl_m, lookahead_s)
        speed_mps = math.hypot(v_enu.east, v_enu.north)
        course_deg = math.degrees(math.atan2(v_enu.east, v_enu.north)) % 360.0
        if course_deg >= 360.0:  # -0.0 % 360 style rounding
            course_deg = 0.0
        target_alt_m = alt_amsl_m + v_enu.up * lookahead_s
        return [
            (43000, (0.0, speed_mps, 0.0, 0.0, 0, 0, 0.0)),  # SPEED_TYPE 0 = airspeed
            (43002, (0.0, course_deg, turn_accel_mps2, 0.0, 0, 0, 0.0)),  # 0 = course
            (43001, (0.0, 0.0, abs(v_enu.up), 0.0, 0, 0, target_alt_m)),
        ]


def dialect_for(autopilot: str, vehicle: str = "copter") -> Dialect:
    """'px4' | 'ardupilot' (+ vehicle 'copter'/'plane') -> a Dialect."""
    if autopilot == "px4":
        return Px4Dialect()
    if autopilot == "ardupilot":
        return ArduPilotDialect(vehicle=vehicle)
    raise DialectError(f"unknown autopilot {autopilot!r}: expected 'px4' or 'ardupilot'")


def dialect_from_heartbeat(autopilot_id: int, mav_type: int) -> Dialect:
    """Pick the dialect a HEARTBEAT announces (MAV_TYPE_FIXED_WING = 1 -> Plane)."""
    if autopilot_id == MAV_AUTOPILOT_PX4:
        return Px4Dialect()
    if autopilot_id == MAV_AUTOPILOT_ARDUPILOTMEGA:
        return ArduPilotDialect(vehicle="plane" if mav_type == 1 else "copter")
    raise DialectError(f"heartbeat autopilot {autopilot_id} is neither PX4 (12) nor "
                       "ArduPilot (3)")
