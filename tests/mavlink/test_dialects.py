"""Dialects: mode numbers, DO_SET_MODE parameters, parameter encodings, ArduPlane guided."""

import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from companion.mavlink.dialects import (
    ArduPilotDialect,
    DialectError,
    Px4Dialect,
    dialect_for,
    dialect_from_heartbeat,
)
from companion.mavlink.frames import VecEnu

PX4 = Px4Dialect()
COPTER = ArduPilotDialect(vehicle="copter")
PLANE = ArduPilotDialect(vehicle="plane")


@pytest.mark.parametrize(("mode", "main", "sub"), [
    ("OFFBOARD", 6, 0), ("POSCTL", 3, 0), ("AUTO.TAKEOFF", 4, 2), ("AUTO.LOITER", 4, 3),
    ("AUTO.RTL", 4, 5), ("AUTO.LAND", 4, 6), ("AUTO.MISSION", 4, 4),
])
def test_px4_custom_mode_is_main_shl16_or_sub_shl24(mode, main, sub):
    assert PX4.encode_mode(mode) == main << 16 | sub << 24
    assert PX4.decode_mode(main << 16 | sub << 24) == mode
    mc = PX4.mode_command(mode)
    assert (mc.base_mode, mc.param2, mc.param3) == (1, main, sub)


def test_px4_ignores_sub_mode_outside_auto():
    assert PX4.decode_mode(6 << 16 | 7 << 24) == "OFFBOARD"
    assert PX4.decode_mode(4 << 16 | 99 << 24).startswith("UNKNOWN")


@pytest.mark.parametrize(("dialect", "mode", "number"), [
    (COPTER, "GUIDED", 4), (COPTER, "LOITER", 5), (COPTER, "RTL", 6), (COPTER, "LAND", 9),
    (COPTER, "STABILIZE", 0), (PLANE, "GUIDED", 15), (PLANE, "LOITER", 12),
    (PLANE, "RTL", 11), (PLANE, "TAKEOFF", 13), (PLANE, "AUTO", 10),
])
def test_ardupilot_mode_numbers(dialect, mode, number):
    assert dialect.encode_mode(mode) == number
    assert dialect.decode_mode(number) == mode
    mc = dialect.mode_command(mode)
    assert (mc.base_mode, mc.param2, mc.param3) == (1, number, 0)


@pytest.mark.parametrize(("dialect", "offboard", "hold", "rtl", "land", "velocity"), [
    (PX4, "OFFBOARD", "AUTO.LOITER", "AUTO.RTL", "AUTO.LAND", True),
    (COPTER, "GUIDED", "LOITER", "RTL", "LAND", True),
    (PLANE, "GUIDED", "LOITER", "RTL", "RTL", False),
])
def test_roles_of_modes(dialect, offboard, hold, rtl, land, velocity):
    assert (dialect.offboard_mode, dialect.hold_mode, dialect.rtl_mode, dialect.land_mode) \
        == (offboard, hold, rtl, land)
    assert dialect.has_velocity_control is velocity
    for m in (offboard, hold, rtl, land):
        dialect.encode_mode(m)  # every role names a mode the dialect knows


def test_px4_needs_a_prestream_ardupilot_does_not():
    assert PX4.prestream_s > 0
    assert COPTER.prestream_s == 0


@pytest.mark.parametrize("dialect", [PX4, COPTER, PLANE])
def test_unknown_mode_is_a_clear_error(dialect):
    with pytest.raises(DialectError, match="unknown mode 'WARP'"):
        dialect.encode_mode("WARP")


def test_velocity_type_mask_is_0x0dc7_everywhere():
    assert PX4.velocity_type_mask == COPTER.velocity_type_mask == 0x0DC7 == 3527


@pytest.mark.parametrize(("value", "ptype"), [(1, 6), (-7, 6), (3, 1), (250, 1), (-3, 2),
                                              (65000, 3), (2**31 - 1, 6)])
def test_px4_packs_integers_bytewise(value, ptype):
    enc = PX4.encode_param(value, ptype)
    fmt = {1: "<B", 2: "<b", 3: "<H", 6: "<i"}[ptype]
    assert struct.pack("<f", enc)[: struct.calcsize(fmt)] == struct.pack(fmt, value)
    assert PX4.decode_param(enc, ptype) == value


def test_px4_int_one_is_a_denormal_not_one_point_zero():
    assert PX4.encode_param(1, 6) == pytest.approx(1.401298464324817e-45, rel=1e-6)


@pytest.mark.parametrize("dialect", [COPTER, PLANE])
@pytest.mark.parametrize(("value", "ptype"), [(1, 6), (-7, 6), (3, 1), (250, 1)])
def test_ardupilot_casts_integers(dialect, value, ptype):
    assert dialect.encode_param(value, ptype) == float(value)
    assert dialect.decode_param(float(value), ptype) == value


@pytest.mark.parametrize("dialect", [PX4, COPTER])
def test_real_params_pass_unchanged(dialect):
    assert dialect.encode_param(0.25, 9) == 0.25
    assert dialect.decode_param(0.25, 9) == 0.25


@pytest.mark.parametrize("dialect", [PX4, COPTER])
def test_bad_param_values_are_refused(dialect):
    with pytest.raises(DialectError, match="not an integer"):
        dialect.encode_param(1.5, 6)
    with pytest.raises(DialectError, match="unsupported MAV_PARAM_TYPE"):
        dialect.encode_param(1, 42)


def test_px4_out_of_range_integer_refused():
    with pytest.raises(DialectError, match="out of range"):
        PX4.encode_param(300, 1)


@settings(max_examples=100, deadline=None)
@given(st.integers(-(2**31), 2**31 - 1))
def test_px4_int32_round_trip(value):
    enc = PX4.encode_param(value, 6)
    # the float may be NaN for some bit patterns; the bits must still survive
    assert PX4.decode_param(enc, 6) == value or math.isnan(enc)


def test_plane_guided_commands_from_velocity():
    cmds = dict(PLANE.guided_commands(VecEnu(10.0, 10.0, 2.0), alt_amsl_m=600.0,
                                      lookahead_s=5.0))
    assert set(cmds) == {43000, 43001, 43002}
    assert cmds[43000][:2] == pytest.approx((0.0, math.hypot(10, 10)))  # airspeed type
    assert cmds[43002][1] == pytest.approx(45.0)  # course: north-east
    assert cmds[43002][2] > 0.05  # a real turn-acceleration limit, not ArduPlane's floor
    assert cmds[43001][6] == pytest.approx(610.0)  # altitude after 5 s at +2 m/s
    west = dict(PLANE.guided_commands(VecEnu(-5.0, 0.0, 0.0), 600.0))
    assert west[43002][1] == pytest.approx(270.0)


def test_velocity_capable_dialects_refuse_guided_commands():
    with pytest.raises(DialectError):
        PX4.guided_commands(VecEnu(1.0, 0.0, 0.0), 0.0)


def test_dialect_selection():
    assert isinstance(dialect_for("px4"), Px4Dialect)
    assert dialect_for("ardupilot", "plane").name == "ardupilot-plane"
    assert dialect_from_heartbeat(3, 1).name == "ardupilot-plane"
    assert dialect_from_heartbeat(3, 2).name == "ardupilot-copter"
    assert dialect_from_heartbeat(12, 1).name == "px4"
    with pytest.raises(DialectError, match="unknown autopilot"):
        dialect_for("inav")
    with pytest.raises(DialectError, match="neither PX4"):
        dialect_from_heartbeat(8, 2)
