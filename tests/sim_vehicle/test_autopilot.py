"""Unit tests of the autopilot state machine: lockstep mission time, no sockets, no sleeps."""

import math
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from sim_vehicle.autopilot import Autopilot
from sim_vehicle.config import Limits, StartState, VehicleConfig
from sim_vehicle.personality import Mode, decode_mode, encode_mode
from sim_vehicle.telemetry import build_by_name

DT = 0.02
CLIENT = mavlink.MAVLink(None, 245, 191)
PARSER = mavlink.MAVLink(None, 0, 0)
VEL_MASK = 0x0DC7


def wire(msg):
    """The message as the vehicle would receive it (packed by a client, parsed back)."""
    return PARSER.parse_buffer(msg.pack(CLIENT))[0]


class Sim:
    def __init__(self, autopilot="px4", airframe="multirotor", start=None, limits=None):
        cfg = VehicleConfig(index=0, autopilot=autopilot, airframe=airframe,
                            start=start or StartState((0.0, 0.0, 0.0)),
                            limits=limits or Limits())
        self.ap = Autopilot(cfg)
        self.t = 0.0

    def send(self, msg):
        return self.ap.handle(wire(msg), self.t)

    def command(self, command, *params):
        p = list(params) + [0.0] * (7 - len(params))
        replies = self.send(CLIENT.command_long_encode(1, 1, command, 0, *p))
        ack = replies[0]
        assert ack[0] == "command_ack" and ack[1]["command"] == command
        return ack[1]["result"], replies[1:]

    def setpoint(self, n, e, d, mask=VEL_MASK, frame=1):
        return self.send(CLIENT.set_position_target_local_ned_encode(
            0, 1, 1, frame, mask, 0, 0, 0, n, e, d, 0, 0, 0, 0, 0))

    def run(self, seconds, setpoint_ned=None, setpoint_every_s=0.05):
        next_sp = self.t
        for _ in range(int(round(seconds / DT))):
            if setpoint_ned is not None and self.t >= next_sp - 1e-9:
                self.setpoint(*setpoint_ned)
                next_sp += setpoint_every_s
            self.t += DT
            self.ap.update(self.t, DT)

    def takeoff(self, alt=5.0):
        assert self.command(400, 1)[0] == mavlink.MAV_RESULT_ACCEPTED
        if not self.ap.is_px4:
            assert self.command(176, 1, 4)[0] == mavlink.MAV_RESULT_ACCEPTED
        assert self.command(22, 0, 0, 0, math.nan, math.nan, math.nan,
                            alt + 488.0 if self.ap.is_px4 else alt)[0] == 0
        self.run(10.0)

    def offboard(self):
        self.setpoint(0, 0, 0)
        mode = (1, 6, 0) if self.ap.is_px4 else (1, 4)
        assert self.command(176, *mode)[0] == mavlink.MAV_RESULT_ACCEPTED


@pytest.mark.parametrize(("autopilot", "airframe", "mode", "wire_mode"), [
    ("px4", "multirotor", Mode.OFFBOARD, 6 << 16),
    ("px4", "multirotor", Mode.HOLD, 4 << 16 | 3 << 24),
    ("px4", "fixed-wing", Mode.TAKEOFF, 4 << 16 | 2 << 24),
    ("px4", "multirotor", Mode.RTL, 4 << 16 | 5 << 24),
    ("px4", "multirotor", Mode.LAND, 4 << 16 | 6 << 24),
    ("px4", "multirotor", Mode.POSCTL, 3 << 16),
    ("ardupilot", "multirotor", Mode.OFFBOARD, 4),
    ("ardupilot", "fixed-wing", Mode.OFFBOARD, 15),
    ("ardupilot", "multirotor", Mode.HOLD, 5),
    ("ardupilot", "multirotor", Mode.RTL, 6),
])
def test_mode_encoding_round_trips(autopilot, airframe, mode, wire_mode):
    assert encode_mode(autopilot, airframe, mode) == wire_mode
    assert decode_mode(autopilot, airframe, wire_mode) == mode


def test_heartbeat_reports_type_autopilot_armed_and_mode():
    sim = Sim("px4", "multirotor")
    hb = build_by_name(sim.ap, "HEARTBEAT")[1]
    assert hb["type"] == mavlink.MAV_TYPE_QUADROTOR and hb["autopilot"] == mavlink.MAV_AUTOPILOT_PX4
    assert not hb["base_mode"] & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    sim.command(400, 1)
    assert any(e[0] == "heartbeat_event" for e in sim.ap.events)  # immediately on arming
    hb = build_by_name(sim.ap, "HEARTBEAT")[1]
    assert hb["base_mode"] & mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb["base_mode"] & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    apm = build_by_name(Sim("ardupilot", "fixed-wing").ap, "HEARTBEAT")[1]
    assert apm["autopilot"] == mavlink.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert apm["type"] == mavlink.MAV_TYPE_FIXED_WING


def test_prearm_failure_denies_arming_and_shows_in_sys_status():
    sim = Sim()
    sim.ap.faults.add("gps")
    health = build_by_name(sim.ap, "SYS_STATUS")[1]["onboard_control_sensors_health"]
    assert not health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert sim.command(400, 1)[0] == mavlink.MAV_RESULT_DENIED and not sim.ap.armed
    assert any(b"Preflight Fail" in e[1]["text"] for e in sim.ap.events if e[0] == "statustext")
    sim.ap.faults.clear()
    health = build_by_name(sim.ap, "SYS_STATUS")[1]["onboard_control_sensors_health"]
    assert health & mavlink.MAV_SYS_STATUS_PREARM_CHECK
    assert sim.command(400, 1)[0] == mavlink.MAV_RESULT_ACCEPTED and sim.ap.armed


def test_px4_takeoff_climbs_to_altitude_then_holds():
    sim = Sim()
    sim.takeoff(5.0)
    assert sim.ap.mode == Mode.HOLD and abs(sim.ap.state.z_m - 5.0) < 0.5
    z = sim.ap.state.z_m
    sim.run(5.0)
    assert abs(sim.ap.state.z_m - z) < 0.5 and abs(sim.ap.state.x_m) < 0.1


def test_disarm_in_air_denied_unless_forced():
    sim = Sim()
    sim.takeoff()
    assert sim.command(400, 0)[0] == mavlink.MAV_RESULT_DENIED and sim.ap.armed
    assert sim.command(400, 0, 21196)[0] == mavlink.MAV_RESULT_ACCEPTED and not sim.ap.armed


def test_px4_offboard_needs_setpoints_then_follows_velocity():
    sim = Sim()
    sim.takeoff()
    assert sim.command(176, 1, 6, 0)[0] == mavlink.MAV_RESULT_DENIED
    sim.offboard()
    sim.run(5.0, setpoint_ned=(2.0, -1.0, 0.0))
    e, n, u = sim.ap.state.velocity_enu_mps
    assert (n, e, -u) == pytest.approx((2.0, -1.0, 0.0), abs=0.05)


@pytest.mark.parametrize("loss_s", [1.0, 0.5])
def test_px4_offboard_loss_holds_after_com_of_loss_t(loss_s):
    sim = Sim()
    sim.takeoff()
    sim.send(CLIENT.param_set_encode(1, 1, b"COM_OF_LOSS_T", loss_s, mavlink.MAV_PARAM_TYPE_REAL32))
    sim.offboard()
    sim.run(2.0, setpoint_ned=(1.0, 0.0, 0.0))
    last_sp = sim.ap.setpoint_s
    while sim.ap.mode == Mode.OFFBOARD and sim.t < last_sp + 5:
        sim.run(DT)
    assert sim.ap.mode == Mode.HOLD
    assert loss_s < sim.ap.mode_changed_s - last_sp <= loss_s + DT + 1e-9


def test_ardupilot_guided_stops_after_guid_timeout_and_stays_guided():
    sim = Sim("ardupilot")
    sim.takeoff()
    assert sim.ap.mode == Mode.OFFBOARD  # ArduCopter hovers in GUIDED after takeoff
    sim.run(3.0, setpoint_ned=(3.0, 0.0, 0.0))
    last_sp = sim.ap.setpoint_s
    sim.run(2.9)
    assert sim.ap.state.v_mps > 2.5  # still flying the last command before GUID_TIMEOUT
    sim.run(3.0)
    assert sim.ap.mode == Mode.OFFBOARD and sim.ap.guided_stopped
    assert sim.ap.state.v_mps < 0.1 and sim.t - last_sp > 3.0
    assert sim.ap.custom_mode == 4


def test_ardupilot_takeoff_needs_guided():
    sim = Sim("ardupilot")
    sim.command(400, 1)
    assert sim.command(22, 0, 0, 0, 0, 0, 0, 5)[0] == mavlink.MAV_RESULT_FAILED


def test_every_command_is_acked_unknown_as_unsupported():
    sim = Sim()
    assert sim.command(31337)[0] == mavlink.MAV_RESULT_UNSUPPORTED
    assert sim.command(178, 0, 4.0, -1)[0] == mavlink.MAV_RESULT_ACCEPTED
    result, extra = sim.command(512, mavlink.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert result == 0 and extra[0][0] == "autopilot_version"
    caps = extra[0][1]["capabilities"]
    for bit in (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2,
                mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT,
                mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED):
        assert caps & bit
    result, extra = sim.command(512, mavlink.MAVLINK_MSG_ID_HOME_POSITION)
    assert extra[0][0] == "home_position"
    assert sim.command(520, 1)[1][0][0] == "autopilot_version"


def test_set_message_interval_changes_and_disables_a_stream():
    sim = Sim()
    assert sim.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, 50_000)[0] == 0
    assert sim.ap.streams.interval_s["ATTITUDE"] == pytest.approx(0.05)
    assert sim.command(511, mavlink.MAVLINK_MSG_ID_ATTITUDE, -1)[0] == 0
    assert "ATTITUDE" not in sim.ap.streams.interval_s
    assert sim.command(511, 9999, 1000)[0] == mavlink.MAV_RESULT_DENIED


def test_px4_int_params_are_bit_packed_ardupilot_cast():
    px4 = Sim("px4")
    out = px4.send(CLIENT.param_request_read_encode(1, 1, b"MAV_SYS_ID", -1))[0][1]
    assert out["param_type"] == mavlink.MAV_PARAM_TYPE_INT32
    assert struct.unpack("<i", struct.pack("<f", out["param_value"]))[0] == 1
    packed = struct.unpack("<f", struct.pack("<i", 3))[0]
    px4.send(CLIENT.param_set_encode(1, 1, b"COM_OBL_RC_ACT", packed, mavlink.MAV_PARAM_TYPE_INT32))
    assert px4.ap.param("COM_OBL_RC_ACT") == 3
    apm = Sim("ardupilot")
    out = apm.send(CLIENT.param_request_read_encode(1, 1, b"SYSID_THISMAV", -1))[0][1]
    assert out["param_value"] == 1.0
    everything = apm.send(CLIENT.param_request_list_encode(1, 1))
    assert len(everything) == everything[0][1]["param_count"] == len(apm.ap.params)


def test_mission_lists_are_empty_for_every_type():
    sim = Sim()
    for mission_type in (0, 1, 2):
        out = sim.send(CLIENT.mission_request_list_encode(1, 1, mission_type))
        assert out == [("mission_count", {"target_system": 245, "target_component": 191,
                                          "count": 0, "mission_type": mission_type})]


@pytest.mark.parametrize(("v", "mask", "frame"), [
    ((math.nan, 0, 0), VEL_MASK, 1), ((math.inf, 0, 0), VEL_MASK, 1),
    ((0, -math.inf, 0), VEL_MASK, 1), ((5, 0, 0), 0x0000, 1), ((5, 0, 0), 0x0FF8, 1),
    ((5, 0, 0), VEL_MASK, 6),
])
def test_bad_setpoints_are_refused_counted_and_never_flown(v, mask, frame):
    sim = Sim()
    sim.takeoff()
    sim.offboard()
    sim.run(1.0, setpoint_ned=(0, 0, 0))
    before = sim.ap.counters.setpoints_rejected
    x0, y0 = sim.ap.state.x_m, sim.ap.state.y_m
    for _ in range(20):
        sim.setpoint(*v, mask=mask, frame=frame)
        sim.run(0.05)
    assert sim.ap.counters.setpoints_rejected == before + 20
    assert math.hypot(sim.ap.state.x_m - x0, sim.ap.state.y_m - y0) < 0.05


def test_geofence_h_max_breach_switches_to_hold_inside():
    lim = Limits(h_min_m=0.0, h_max_m=20.0, fence=True)
    sim = Sim(limits=lim)
    sim.takeoff(5.0)
    sim.offboard()
    sim.run(15.0, setpoint_ned=(0.0, 0.0, -3.0))
    assert sim.ap.mode == Mode.HOLD and sim.ap.failsafe == "geofence"
    sim.run(10.0)
    assert sim.ap.state.z_m <= 20.5


def test_rtl_returns_home_lands_and_disarms():
    sim = Sim()
    sim.takeoff(5.0)
    sim.offboard()
    sim.run(5.0, setpoint_ned=(3.0, 0.0, 0.0))
    assert sim.ap.state.y_m > 10
    assert sim.command(20)[0] == 0
    sim.run(40.0)
    s = sim.ap.state
    assert s.on_ground and not s.crashed and not sim.ap.armed
    assert math.hypot(s.x_m, s.y_m) < 1.5


def test_fixed_wing_scenario_start_loiters_at_v0():
    sim = Sim("px4", "fixed-wing", start=StartState((0.0, 0.0, 1000.0), 90.0, airborne=True))
    assert sim.ap.armed and sim.ap.mode == Mode.HOLD
    sim.run(60.0)
    s = sim.ap.state
    assert not s.crashed and abs(s.z_m - 1000) < 5 and s.v_mps == pytest.approx(50.0, abs=0.5)
    assert math.hypot(s.x_m, s.y_m) < 300  # circling, not flying away


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_a_parked_start_hangs_where_it_starts_until_its_takeover(autopilot):
    start = StartState((120.0, -40.0, 1000.0), 30.0, airborne=True, parked=True)
    sim = Sim(autopilot, "fixed-wing", start=start)
    sim.run(60.0)  # a minute before the companion takes over: the loiter would carry it away
    s = sim.ap.state
    assert (s.x_m, s.y_m, s.z_m) == (120.0, -40.0, 1000.0) and sim.ap.parked
    assert s.v_mps == pytest.approx(50.0) and math.degrees(s.psi_rad) == pytest.approx(30.0)
    sim.setpoint(43.3, 25.0, 0.0)  # the takeover: the physics runs from the start on
    mode = (1, 6, 0) if autopilot == "px4" else (1, 15)  # OFFBOARD / plane GUIDED
    assert sim.command(176, *mode)[0] == mavlink.MAV_RESULT_ACCEPTED
    sim.run(2.0, setpoint_ned=(43.3, 25.0, 0.0))
    s = sim.ap.state
    assert not sim.ap.parked and sim.ap.mode == Mode.OFFBOARD
    assert 80.0 < math.hypot(s.x_m - 120.0, s.y_m + 40.0) < 101.0  # 2 s at about 50 m/s


def test_an_unparked_start_loiters_before_its_takeover():
    sim = Sim("px4", "fixed-wing", start=StartState((0.0, 0.0, 1000.0), 90.0, airborne=True))
    sim.run(10.0)
    assert not sim.ap.parked and math.hypot(sim.ap.state.x_m, sim.ap.state.y_m) > 100.0


def test_set_mode_message_and_command_int_are_handled():
    sim = Sim()
    sim.takeoff()
    out = sim.send(CLIENT.set_mode_encode(1, 1, 4 << 16 | 5 << 24))
    assert out[0][1]["result"] == 0 and sim.ap.mode == Mode.RTL
    out = sim.send(CLIENT.command_int_encode(1, 1, 5, 192, 0, 0, -1, 0, 0, math.nan,
                                             int(47.3978 * 1e7), int(8.5456 * 1e7), 510.0))
    assert out[0][1]["result"] == 0 and sim.ap.mode == Mode.HOLD
    hx, hy, hz = sim.ap.hold_enu_m
    assert hz == pytest.approx(22.0) and hy == pytest.approx(6.5, abs=0.5)  # AMSL frame
    sim.send(CLIENT.command_int_encode(1, 1, 6, 192, 0, 0, -1, 0, 0, math.nan,
                                       int(47.3978 * 1e7), int(8.5456 * 1e7), 15.0))
    assert sim.ap.hold_enu_m[2] == pytest.approx(15.0)  # relative-altitude frame


def test_infinite_command_parameters_are_denied():
    sim = Sim()
    assert sim.command(400, math.inf)[0] == mavlink.MAV_RESULT_DENIED and not sim.ap.armed


def test_offboard_loss_action_rtl_when_configured():
    sim = Sim()
    sim.takeoff()
    packed = struct.unpack("<f", struct.pack("<i", 3))[0]
    sim.send(CLIENT.param_set_encode(1, 1, b"COM_OBL_RC_ACT", packed, mavlink.MAV_PARAM_TYPE_INT32))
    sim.offboard()
    sim.run(1.0, setpoint_ned=(1.0, 0.0, 0.0))
    sim.run(1.5)
    assert sim.ap.mode == Mode.RTL


def test_unsupported_setpoint_messages_are_counted():
    sim = Sim()
    sim.send(CLIENT.set_position_target_global_int_encode(0, 1, 1, 6, 0, 1, 1, 10, 0, 0, 0,
                                                           0, 0, 0, 0, 0))
    assert sim.ap.counters.setpoints_rejected == 1 and sim.ap.counters.setpoints == 0


def test_ardupilot_request_data_stream_sets_rates():
    sim = Sim("ardupilot")
    sim.send(CLIENT.request_data_stream_encode(1, 1, 6, 25, 1))  # POSITION at 25 Hz
    assert sim.ap.streams.interval_s["GLOBAL_POSITION_INT"] == pytest.approx(0.04)
    sim.send(CLIENT.request_data_stream_encode(1, 1, 10, 0, 0))  # EXTRA1 off
    assert "ATTITUDE" not in sim.ap.streams.interval_s


def test_arduplane_guided_takes_speed_altitude_heading_not_velocity():
    sim = Sim("ardupilot", "fixed-wing", start=StartState((0.0, 0.0, 500.0), 0.0, airborne=True))
    assert sim.command(176, 1, 15)[0] == 0 and sim.ap.custom_mode == 15
    sim.setpoint(0.0, 50.0, 0.0)
    assert sim.ap.counters.setpoints_rejected == 1
    assert sim.command(43000, 0, 40.0)[0] == 0
    assert sim.command(43001, 0, 0, 0, 0, 0, 0, 488.0 + 600.0)[0] == 0  # AMSL
    assert sim.command(43002, 0, 180.0)[0] == 0  # compass 180: fly south
    sim.run(40.0)
    e, n, u = sim.ap.state.velocity_enu_mps
    assert n == pytest.approx(-40.0, abs=0.5) and abs(e) < 0.5
    assert sim.ap.state.z_m == pytest.approx(600.0, abs=2.0)
    assert Sim("px4").command(43000, 0, 40.0)[0] == mavlink.MAV_RESULT_UNSUPPORTED


def test_land_touches_down_gently_then_disarms():
    sim = Sim()
    sim.takeoff(5.0)
    assert sim.command(21)[0] == 0
    sim.run(15.0)
    assert sim.ap.state.on_ground and not sim.ap.state.crashed and not sim.ap.armed


def test_fixed_wing_takeoff_climbs_out_within_gamma_max_then_loiters():
    sim = Sim("px4", "fixed-wing")
    assert sim.command(400, 1)[0] == 0
    assert sim.command(22, 0, 0, 0, math.nan, math.nan, math.nan, 488.0 + 100.0)[0] == 0
    gammas = []
    for _ in range(60 * 50):
        sim.run(DT)
        gammas.append(sim.ap.state.gamma_rad)
    assert max(gammas) <= sim.ap.dyn.gamma_max_rad + 1e-12
    assert sim.ap.mode == Mode.HOLD and not sim.ap.state.crashed
    assert sim.ap.state.z_m == pytest.approx(100.0, abs=5.0)
    assert sim.ap.state.v_mps >= sim.ap.dyn.v_min_mps


def test_timesync_answers_in_mission_time():
    sim = Sim()
    sim.run(2.0)
    out = sim.send(CLIENT.timesync_encode(0, 123))
    assert out == [("timesync", {"tc1": int(sim.t * 1e9), "ts1": 123})]


def test_arduplane_guided_slew_commands_as_command_int_global_frame():
    sim = Sim("ardupilot", "fixed-wing", start=StartState((0.0, 0.0, 500.0), 0.0, airborne=True))
    sim.command(176, 1, 15)
    for cmd, params, z in ((43000, (0, 35.0, 0, 0), 0.0), (43002, (0, 90.0, 10.0, 0), 0.0),
                           (43001, (0, 0, 5.0, 0), 488.0 + 450.0)):
        out = sim.send(CLIENT.command_int_encode(1, 1, 0, cmd, 0, 0, *params, 0, 0, z))
        assert out[0][1]["result"] == mavlink.MAV_RESULT_ACCEPTED
    sim.send(CLIENT.command_int_encode(1, 1, 3, 43001, 0, 0, 0, 0, 0, 0, 0, 0, 420.0))
    assert sim.ap.hold_enu_m[2] == pytest.approx(420.0)  # relative-altitude frame
    sim.run(40.0)
    e, n, _ = sim.ap.state.velocity_enu_mps
    assert e == pytest.approx(35.0, abs=0.5) and abs(n) < 0.5  # course 090: east


def test_arduplane_takeoff_mode_climbs_to_tkoff_alt_then_loiters():
    sim = Sim("ardupilot", "fixed-wing")
    assert sim.command(400, 1)[0] == 0
    assert sim.command(176, 1, 13)[0] == 0
    sim.run(90.0)
    assert sim.ap.mode == Mode.HOLD and sim.ap.custom_mode == 12
    assert sim.ap.state.z_m == pytest.approx(50.0, abs=5.0) and not sim.ap.state.crashed


@pytest.mark.parametrize("stream_id", [0, 1, 2, 3, 6, 10, 11, 12, 99])
def test_request_data_stream_any_group_keeps_streaming(stream_id):
    """ArduPilot's REQUEST_DATA_STREAM for a group with messages the emulator does not
    build (RAW_IMU, SERVO_OUTPUT_RAW) must not break the stream (it once raised KeyError
    and the vehicle went silent, e.g. under MAVProxy or Mission Planner)."""
    from sim_vehicle.telemetry import build_by_name

    sim = Sim(autopilot="ardupilot")
    sim.send(CLIENT.request_data_stream_encode(1, 1, stream_id, 5, 1))
    for _ in range(100):  # 2 s of scheduling at 50 Hz
        sim.t += DT
        for name in sim.ap.streams.due(sim.t):
            assert build_by_name(sim.ap, name) is not None
    assert "HEARTBEAT" in sim.ap.streams.interval_s
